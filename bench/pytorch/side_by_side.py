"""The same network as lps, built in PyTorch from a bundle's own safetensors, timed beside lps.

1. Rebuilds the scoring path (per-camera conv encoder, posterior step, B x H prior rollout in
   mode, value head, discounted plan average) from config.json + model.safetensors, written
   from the model code's structure, not from lps's output.
2. Checks it against the real `lps serve` through the Python client: the same observation and
   plans must give the same f32 scores within a tolerance (an independent check of the Rust
   model code).
3. Times the imagination + value part (from the posterior state: B x H prior steps and the
   value head on all states) in eager and torch.compile, f32 and bf16, at 1 and 2 threads.

Usage (bench/pytorch/run.sh sets up the venv and runs lps beside it):
  python side_by_side.py --bundle DIR --lps-bin target/release/lps --batch 400 --horizon 16
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
import torch.nn.functional as F

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))


_DTYPES = {"F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16, "F64": torch.float64}


def load_file(path: str) -> dict[str, torch.Tensor]:
    """Reads a safetensors file (8-byte header length, JSON header, raw little-endian data)
    without the safetensors package, which the GPU machines do not have."""
    raw = pathlib.Path(path).read_bytes()
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + n])
    data = memoryview(raw)[8 + n :]
    out = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        start, end = entry["data_offsets"]
        out[name] = torch.frombuffer(bytearray(data[start:end]), dtype=_DTYPES[entry["dtype"]]).reshape(entry["shape"])
    return out


class Network:
    """The scoring path of an lps bundle, as plain tensor functions over its weights."""

    def __init__(self, bundle: pathlib.Path, dtype: torch.dtype = torch.float32, device: str = "cpu") -> None:
        self.config = json.loads((bundle / "config.json").read_text())
        self.m = self.config["model"]
        self.w = {k: v.to(device=device, dtype=dtype) for k, v in load_file(str(bundle / "model.safetensors")).items()}
        self.dtype, self.device = dtype, device
        self.eps = self.m["layer_norm_eps"]
        self.groups, self.classes = self.m["stoch_groups"], self.m["stoch_classes"]
        norm = self.config["normalization"]
        self.shift = torch.tensor(norm["shift"], dtype=torch.float32, device=device)
        self.scale = torch.tensor(norm["scale"], dtype=torch.float32, device=device)
        self.bins = torch.linspace(-self.m["twohot_range"], self.m["twohot_range"], self.m["twohot_bins"], device=device)

    def lna(self, name: str, x: torch.Tensor) -> torch.Tensor:
        """Linear (no bias) -> LayerNorm -> SiLU."""
        y = x @ self.w[f"{name}.linear.weight"].t()
        return F.silu(F.layer_norm(y, (y.shape[-1],), self.w[f"{name}.norm.weight"], self.w[f"{name}.norm.bias"], self.eps))

    def linear(self, name: str, x: torch.Tensor) -> torch.Tensor:
        return x @ self.w[f"{name}.weight"].t() + self.w[f"{name}.bias"]

    def proprio_keys(self) -> list[str]:
        """The bundle's proprioception keys, in the order the encoder concatenates them."""
        return list((self.config.get("proprio") or {}).get("keys", []))

    def proprio_embed(self, proprio: np.ndarray) -> torch.Tensor:
        """Raw proprioception `[N, P]` -> the encoder's MLP embedding `[N, units]`."""
        norm = self.config["proprio"]["normalization"]
        x = (torch.from_numpy(np.asarray(proprio, np.float32)).to(self.device) - torch.tensor(norm["shift"], device=self.device)) / torch.tensor(norm["scale"], device=self.device)
        x, i = x.to(self.dtype), 0
        while f"encoder.proprio.layer{i}.linear.weight" in self.w:
            x = self.lna(f"encoder.proprio.layer{i}", x)
            i += 1
        return self.linear("encoder.proprio.out", x)

    def encode(self, images: list[torch.Tensor], proprio: np.ndarray | None = None) -> torch.Tensor:
        parts = []
        for c, x in enumerate(images):
            stage = 0
            while f"encoder.cam{c}.stage{stage}.conv.weight" in self.w:
                p = f"encoder.cam{c}.stage{stage}"
                x = F.conv2d(x, self.w[f"{p}.conv.weight"], stride=2, padding=1)
                x = F.layer_norm(x.permute(0, 2, 3, 1), (x.shape[1],), self.w[f"{p}.norm.weight"], self.w[f"{p}.norm.bias"], self.eps).permute(0, 3, 1, 2)
                x = F.silu(x)
                stage += 1
            parts.append(x.flatten(1))
        if self.proprio_keys():
            if proprio is None:
                raise ValueError("this bundle reads proprioception: pass proprio [N, P]")
            parts.append(self.proprio_embed(proprio))
        return torch.cat(parts, 1)

    # How the stochastic state is read from its logits: "mode" (one-hot argmax, what lps
    # serves) or "probs" (the unimix'd class probabilities: an experiment of issue 18's fifth
    # pass, which keeps differences smaller than a class flip).
    stoch = "mode"

    def mode(self, logits: torch.Tensor) -> torch.Tensor:
        logits = logits.reshape(-1, self.groups, self.classes)
        if self.stoch == "probs":
            mix = self.m["unimix"]
            probs = (1.0 - mix) * torch.softmax(logits.float(), -1) + mix / self.classes
            return probs.to(logits.dtype).flatten(1)
        return F.one_hot(logits.argmax(-1), self.classes).to(logits.dtype).flatten(1)

    def gru(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        parts = torch.cat([x, h], -1) @ self.w["rssm.gru.linear.weight"].t()
        parts = F.layer_norm(parts, (parts.shape[-1],), self.w["rssm.gru.norm.weight"], self.w["rssm.gru.norm.bias"], self.eps)
        reset, cand, update = parts.split(h.shape[-1], -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * h

    def img_step(self, deter: torch.Tensor, stoch: torch.Tensor, action: torch.Tensor):
        x = self.lna("rssm.img_in", torch.cat([stoch, action], -1))
        deter = self.gru(x, deter)
        stoch = self.mode(self.linear("rssm.img_logits", self.lna("rssm.img_out", deter)))
        return deter, stoch

    def posterior(self, images: list[torch.Tensor], proprio: np.ndarray | None = None):
        n = images[0].shape[0]
        deter = torch.tanh(self.w["rssm.initial_deter"]).expand(n, -1)
        stoch = self.mode(self.linear("rssm.img_logits", self.lna("rssm.img_out", deter)))
        deter, _ = self.img_step(deter, stoch, torch.zeros(n, self.config["action_dim"], dtype=self.dtype, device=self.device))
        embed = self.encode(images, proprio)
        stoch = self.mode(self.linear("rssm.obs_logits", self.lna("rssm.obs_out", torch.cat([deter, embed], -1))))
        return deter, stoch

    def value(self, feat: torch.Tensor) -> torch.Tensor:
        x, i = feat, 0
        while f"value.layer{i}.linear.weight" in self.w:
            x = self.lna(f"value.layer{i}", x)
            i += 1
        probs = torch.softmax(self.linear("value.out", x).float(), -1)
        y = (probs * self.bins).sum(-1)
        return torch.sign(y) * (torch.exp(torch.abs(y)) - 1.0)

    def imagine(self, deter: torch.Tensor, stoch: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """[B, H] values of the imagined states (the timed part)."""
        feats = []
        for k in range(actions.shape[1]):
            deter, stoch = self.img_step(deter, stoch, actions[:, k])
            feats.append(torch.cat([deter, stoch], -1))
        return self.value(torch.stack(feats, 1))

    def scores(self, images_u8: list[np.ndarray], plans: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            images = [self.image(im) for im in images_u8]
            deter, stoch = self.posterior(images)
            actions = self.actions(plans)
            b, h = plans.shape[:2]
            values = self.imagine(deter.expand(b, -1), stoch.expand(b, -1), actions)
            weights = torch.tensor([self.config["plan_discount"] ** (h - k) for k in range(1, h + 1)], dtype=torch.float32, device=self.device)
            return ((values * weights).sum(-1) / weights.sum()).cpu().numpy()

    def image(self, im: np.ndarray) -> torch.Tensor:
        return (torch.from_numpy(im).to(self.device).permute(2, 0, 1)[None].float() / 255.0 - 0.5).to(self.dtype)

    def actions(self, plans: np.ndarray) -> torch.Tensor:
        return ((torch.from_numpy(plans).to(self.device) - self.shift) / self.scale).to(self.dtype)


@contextlib.contextmanager
def lps_server(lps_bin: str, bundle: pathlib.Path, work: pathlib.Path):
    ready = work / "ready.json"
    proc = subprocess.Popen([lps_bin, "serve", "--model", str(bundle), "--addr", "127.0.0.1:0", "--metrics-addr", "127.0.0.1:0", "--ready-file", str(ready)], stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while not ready.exists():
            if proc.poll() is not None or time.time() > deadline:
                raise RuntimeError("lps serve did not start")
            time.sleep(0.05)
        yield json.loads(ready.read_text())["grpc"]
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def timed(fn, iters: int, warmup: int, device: str) -> tuple[float, float]:
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(iters):
        t = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times)), float(np.percentile(times, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bundle", type=pathlib.Path, required=True)
    parser.add_argument("--lps-bin", default=str(ROOT / "target" / "release" / "lps"))
    parser.add_argument("--batch", type=int, default=400)
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--tolerance", type=float, default=1e-4, help="max |lps - torch| f32 score difference, relative to the score spread")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--check", action=argparse.BooleanOptionalAction, default=True, help="compare f32 scores with a real lps serve (needs grpcio)")
    args = parser.parse_args()

    reference = Network(args.bundle)
    rng = np.random.default_rng(0)
    size = reference.m["image_size"]
    cameras = reference.config["cameras"]
    images = [rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8) for _ in cameras]
    plans = rng.uniform(-1, 1, size=(args.batch, args.horizon, reference.config["action_dim"])).astype(np.float32)

    torch.set_num_threads(1)
    if args.check:
        from lps_client import Client

        torch_scores = reference.scores(images, plans)
        with tempfile.TemporaryDirectory() as work, lps_server(args.lps_bin, args.bundle, pathlib.Path(work)) as address:
            with Client(address, timeout=60.0) as client:
                # The ready file means listening; the model may still be loading (UNAVAILABLE).
                from lps_client.errors import Unavailable

                deadline = time.time() + 120
                while True:
                    try:
                        client.model_info()
                        break
                    except Unavailable:
                        if time.time() > deadline:
                            raise
                        time.sleep(0.2)
                lps_scores = client.score(dict(zip(cameras, images)), plans).scores
        spread = float(lps_scores.max() - lps_scores.min()) or 1.0
        worst = float(np.abs(lps_scores - torch_scores).max())
        same = int(np.argmax(lps_scores)) == int(np.argmax(torch_scores))
        print(f"check: {args.batch} plans, max |lps - torch| = {worst:.3e} ({worst / spread:.2e} of the score spread {spread:.3e}), same argmax: {same}")
        if worst / spread > args.tolerance:
            raise SystemExit(f"the PyTorch rebuild disagrees with lps beyond {args.tolerance} of the spread")

    print(f"\n| variant | threads | p50 ms | p95 ms |  (imagination + value, B = {args.batch}, H = {args.horizon}, torch {torch.__version__}, {args.device})")
    print("|---|---|---|---|")
    for threads in [int(t) for t in args.threads.split(",")]:
        torch.set_num_threads(threads)
        for dtype, name in ((torch.float32, "fp32"), (torch.bfloat16, "bf16")):
            net = Network(args.bundle, dtype, args.device)
            with torch.inference_mode():
                deter, stoch = net.posterior([net.image(im) for im in images])
                deter, stoch = deter.expand(args.batch, -1).contiguous(), stoch.expand(args.batch, -1).contiguous()
                actions = net.actions(plans)
                variants = [("eager", net.imagine)]
                if args.compile:
                    variants.append(("torch.compile", torch.compile(net.imagine, dynamic=False)))
                for label, fn in variants:
                    p50, p95 = timed(lambda: fn(deter, stoch, actions), args.iters, 3, args.device)
                    print(f"| {name} {label} | {threads} | {p50:.1f} | {p95:.1f} |", flush=True)


if __name__ == "__main__":
    main()
