"""One world-model training step of lps's network in PyTorch, timed beside `lps pretrain`.

The network follows lps's model code (src/model): per-camera stride-2 conv stacks with channel
LayerNorm and SiLU, the flow encoder of pretraining, the RSSM with a LayerNorm GRU and 16 x 16
(small) categoricals, per-camera transposed-conv decoders, reward and continue heads; the loss
is lps's (src/train/loss.rs): summed-pixel MSE, two-hot reward, Bernoulli continue, KL balance
with free bits. Sizes come from the same preset table (src/config/mod.rs). Data are random
tensors of the training batch's shapes: the step's cost does not depend on the pixel values.

Prints one JSON line per configuration: steps/s, frames/s, the mean ms per step, the step's
matmul + convolution FLOPs (forward and backward, counted by torch.utils.flop_counter), the
achieved GFLOP/s, and the peak of a 1024^3 matrix product in the same precision and threads.
With --profile, also torch.profiler's top operators by self CPU time.

Usage (bench/pytorch/train.sh runs it beside lps):
  python train_step.py --preset small --batch 16 --seq-len 64 --threads 2 --precision bf16
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

PRESETS = {
    "paper": dict(cnn_depth=32, deter=512, hidden=512, groups=32, classes=32, units=512, layers=2, flow_depth=32),
    "small": dict(cnn_depth=16, deter=128, hidden=128, groups=16, classes=16, units=128, layers=1, flow_depth=16),
}
EPS, BINS, RANGE, UNIMIX = 1e-3, 255, 20.0, 0.01


class ChannelNorm(nn.LayerNorm):
    def forward(self, x):
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


def conv_stack(channels: int, depth: int, size: int) -> tuple[nn.Sequential, int]:
    layers, c, s = [], channels, size
    while s > 4:
        out = depth << (len(layers) // 3)
        layers += [nn.Conv2d(c, out, 4, 2, 1, bias=False), ChannelNorm(out, eps=EPS), nn.SiLU()]
        c, s = out, s // 2
    return nn.Sequential(*layers, nn.Flatten()), c * s * s


def lna(i: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, o, bias=False), nn.LayerNorm(o, eps=EPS), nn.SiLU())


def mlp(i: int, o: int, units: int, layers: int) -> nn.Sequential:
    blocks, w = [], i
    for _ in range(layers):
        blocks.append(lna(w, units))
        w = units
    return nn.Sequential(*blocks, nn.Linear(w, o))


class Decoder(nn.Module):
    def __init__(self, feat: int, depth: int, size: int):
        super().__init__()
        stages = 0
        while size >> stages > 4:
            stages += 1
        self.first = (depth << (stages - 1), 4)
        self.linear = nn.Linear(feat, self.first[0] * 16)
        layers, c = [], self.first[0]
        for stage in reversed(range(stages)):
            out = 3 if stage == 0 else depth << (stage - 1)
            layers.append(nn.ConvTranspose2d(c, out, 4, 2, 1, bias=stage == 0))
            if stage:
                layers += [ChannelNorm(out, eps=EPS), nn.SiLU()]
            c = out
        self.convs = nn.Sequential(*layers)

    def forward(self, feat):
        return self.convs(self.linear(feat).reshape(-1, self.first[0], 4, 4))


class WorldModel(nn.Module):
    def __init__(self, p: dict, cameras: int, action_dim: int, size: int):
        super().__init__()
        self.p, self.stoch = p, p["groups"] * p["classes"]
        encs = [conv_stack(3, p["cnn_depth"], size) for _ in range(cameras)]
        self.encoders = nn.ModuleList(e for e, _ in encs)
        embed = sum(n for _, n in encs)
        self.flow_cnn, flow_out = conv_stack(2 * cameras, p["flow_depth"], size)
        self.flow_out = nn.Linear(flow_out, action_dim)
        self.img_in = lna(self.stoch + action_dim, p["hidden"])
        self.gru = nn.Linear(p["hidden"] + p["deter"], 3 * p["deter"], bias=False)
        self.gru_norm = nn.LayerNorm(3 * p["deter"], eps=EPS)
        self.img_out = lna(p["deter"], p["hidden"])
        self.img_logits = nn.Linear(p["hidden"], self.stoch)
        self.obs_out = lna(p["deter"] + embed, p["hidden"])
        self.obs_logits = nn.Linear(p["hidden"], self.stoch)
        self.initial = nn.Parameter(torch.zeros(p["deter"]))
        feat = p["deter"] + self.stoch
        self.decoders = nn.ModuleList(Decoder(feat, p["cnn_depth"], size) for _ in range(cameras))
        self.reward = mlp(feat, BINS, p["units"], p["layers"])
        self.cont = mlp(feat, 1, p["units"], p["layers"])
        self.register_buffer("bins", torch.linspace(-RANGE, RANGE, BINS))

    def probs(self, logits):
        return torch.softmax(logits.float().reshape(-1, self.p["groups"], self.p["classes"]), -1) * (1 - UNIMIX) + UNIMIX / self.p["classes"]

    def sample(self, logits):
        probs = self.probs(logits)
        index = torch.multinomial(probs.reshape(-1, self.p["classes"]).detach(), 1).squeeze(-1)
        one_hot = F.one_hot(index, self.p["classes"]).float().reshape(probs.shape)
        return (one_hot + probs - probs.detach()).flatten(1)

    def gru_step(self, x, h):
        parts = self.gru_norm(self.gru(torch.cat([x, h.to(x.dtype)], -1))).float()
        reset, cand, update = parts.split(h.shape[-1], -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1 - update) * h

    def loss(self, images, flow):
        b, l = images[0].shape[:2]
        actions = torch.tanh(self.flow_out(self.flow_cnn(flow.flatten(0, 1)))).float().reshape(b, l - 1, -1)
        embed = torch.cat([e(im.flatten(0, 1)) for e, im in zip(self.encoders, images)], 1).float().reshape(b, l, -1)
        deter = torch.tanh(self.initial).expand(b, -1)
        stoch = F.one_hot(self.img_logits(self.img_out(deter)).float().reshape(b, -1, self.p["classes"]).argmax(-1), self.p["classes"]).float().flatten(1)
        feats, post_logits, prior_logits = [], [], []
        for t in range(l):
            action = actions[:, t - 1] if t else torch.zeros_like(actions[:, 0])
            deter = self.gru_step(self.img_in(torch.cat([stoch, action], -1)), deter)
            prior = self.img_logits(self.img_out(deter)).float()
            post = self.obs_logits(self.obs_out(torch.cat([deter, embed[:, t]], -1))).float()
            stoch = self.sample(post)
            feats.append(torch.cat([deter, stoch], -1))
            post_logits.append(post)
            prior_logits.append(prior)
        feat = torch.stack(feats, 1).flatten(0, 1)
        rec = sum(((d(feat).float() - im.flatten(0, 1)) ** 2).sum((1, 2, 3)).mean() for d, im in zip(self.decoders, images))
        target = torch.zeros(feat.shape[0])
        y = (torch.sign(target) * torch.log1p(target.abs())).clamp(-RANGE, RANGE)
        pos = ((y + RANGE) / (2 * RANGE / (BINS - 1))).clamp(0, BINS - 1)
        below = pos.floor().clamp(0, BINS - 2)
        w = (pos - below).unsqueeze(-1)
        twohot = F.one_hot(below.long(), BINS) * (1 - w) + F.one_hot(below.long() + 1, BINS) * w
        reward = -(twohot * torch.log_softmax(self.reward(feat).float(), -1)).sum(-1).mean()
        cont = F.binary_cross_entropy_with_logits(self.cont(feat).float().squeeze(-1), torch.ones(feat.shape[0]))
        post = self.probs(torch.stack(post_logits, 1))
        prior = self.probs(torch.stack(prior_logits, 1))

        def kl(p, q):
            return (p * (p.log() - q.log())).sum((-1, -2))

        dyn = kl(post.detach(), prior).clamp_min(1.0).mean()
        rep = kl(post, prior.detach()).clamp_min(1.0).mean()
        return rec + reward + cont + 0.5 * dyn + 0.1 * rep


def matmul_peak(dtype: torch.dtype, n: int = 1024, reps: int = 10) -> float:
    """GFLOP/s of an n^3 matrix product in `dtype` on this machine and thread count: the
    peak a step's convolutions and matmuls could reach."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    start = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - start) / 1e9


def run(args, precision: str) -> dict:
    torch.manual_seed(0)
    model = WorldModel(PRESETS[args.preset], 2, 7, args.image_size)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, eps=1e-8)
    b, l, s = args.batch, args.seq_len, args.image_size
    images = [torch.rand(b, l, 3, s, s) - 0.5 for _ in range(2)]
    flow = torch.randn(b, l - 1, 4, s, s)
    cast = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()

    def step():
        with cast:
            loss = model.loss(images, flow)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1000.0)
        opt.step()

    step()  # warm-up: oneDNN primitive creation
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:  # matmul/conv FLOPs of forward + backward
        step()
    start = time.perf_counter()
    for _ in range(args.steps):
        step()
    per_step = (time.perf_counter() - start) / args.steps
    row = {
        "impl": "pytorch-eager",
        "preset": args.preset,
        "precision": precision,
        "batch": b,
        "seq_len": l,
        "threads": args.threads,
        "steps_per_second": 1 / per_step,
        "frames_per_second": b * l / per_step,
        "ms_per_step": per_step * 1e3,
        "parameters": sum(p.numel() for p in model.parameters()),
        "gflops_per_step": counter.get_total_flops() / 1e9,
        "gflops_per_second": counter.get_total_flops() / 1e9 / per_step,
        "matmul_peak_gflops": matmul_peak(torch.bfloat16 if precision == "bf16" else torch.float32),
    }
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            step()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.profile))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="small")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seq-len", type=int, default=64)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--precision", choices=["f32", "bf16"], action="append")
    parser.add_argument("--profile", type=int, default=0, help="print this many top operators")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for precision in args.precision or ["f32", "bf16"]:
        print(json.dumps(run(args, precision)), flush=True)


if __name__ == "__main__":
    main()
