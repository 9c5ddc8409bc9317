"""Hostile load against a real `lps serve` (issue 22), through the real Python client.

`bombs`: well-behaved clients alone, then beside many clients that send 4096 x 4096 PNG bombs
(a few KB each that decode to 48 MiB per camera). Prints one JSON line: the well-behaved
clients' p50/p99 unloaded and loaded and their ratio, the server's peak RSS (VmHWM) against its
memory budget, the health checks answered and their worst latency, and the bombs' outcomes.

`soak`: mixed load for `--minutes`: steady clients, bursts, client churn (a new channel per
request), cancellations, deadline expiries, PNG bombs, oversized and malformed messages. Every
`--sample-s` it records the server's RSS, open fds and threads and the outcome counts per kind;
writes them as JSON lines (`--out`) and draws them as one PNG (`--png`, matplotlib). The
summary line says whether every outcome was an intended one and how RSS, fds and threads moved
over the last 20 minutes (or the last two thirds of a shorter run).

Both read the server's pid from LPS_SERVER_PID and its address from LPS_CLIENT_ADDR, which
scripts/with-server.sh sets:
  scripts/with-server.sh BUNDLE -- python bench/serve/hostile.py bombs
  scripts/with-server.sh BUNDLE -- python bench/serve/hostile.py soak --minutes 30 --png soak.png
"""

from __future__ import annotations

import argparse
import collections
import io
import json
import os
import pathlib
import subprocess
import sys
import threading
import time
import zlib

import grpc
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
from lps_client import Client, errors  # noqa: E402
from lps_client._proto.lps.v1 import lps_pb2 as pb  # noqa: E402


def blank_png(side: int) -> bytes:
    """A real RGB PNG of side x side black pixels (zlib makes it a few KB), written by hand so
    no imaging package is needed."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")
    row = b"\x00" + b"\x00" * (3 * side)
    raw = zlib.compress(row * side, 9)
    ihdr = side.to_bytes(4, "big") * 2 + bytes([8, 2, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


def proc(pid: int) -> dict:
    """RSS, peak RSS (MiB), threads and open fds of `pid` (Linux /proc)."""
    status = pathlib.Path(f"/proc/{pid}/status").read_text()
    field = lambda name: int(next(l.split()[1] for l in status.splitlines() if l.startswith(name + ":")))  # noqa: E731
    return {"rss_mib": field("VmRSS") / 1024, "peak_rss_mib": field("VmHWM") / 1024, "threads": field("Threads"),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def health_check(channel: grpc.Channel, timeout: float) -> bool:
    """grpc.health.v1 Check of the overall server, with hand-encoded messages (empty request;
    the response's field 1 = 1 is SERVING)."""
    call = channel.unary_unary("/grpc.health.v1.Health/Check", request_serializer=None, response_deserializer=None)
    return call(b"", timeout=timeout) == b"\x08\x01"


class Outcomes:
    """Thread-safe outcome counts per (kind, result) and latencies per kind."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.counts: collections.Counter = collections.Counter()
        self.latencies: dict[str, list[float]] = collections.defaultdict(list)

    def add(self, kind: str, result: str, seconds: float | None = None) -> None:
        with self.lock:
            self.counts[(kind, result)] += 1
            if seconds is not None and result == "ok":
                self.latencies[kind].append(seconds)

    def snapshot(self) -> dict:
        with self.lock:
            return {f"{k}:{r}": n for (k, r), n in sorted(self.counts.items())}


def result_of(error: Exception) -> str:
    """The status name of a typed client error (or the exception's class)."""
    for name in ("InvalidRequest", "Overloaded", "DeadlineExceeded", "Unavailable", "Unauthenticated"):
        if isinstance(error, getattr(errors, name, ())):
            return name
    code = getattr(error, "code", None)
    if callable(code):
        return str(code().name)
    return type(error).__name__


class Load:
    """The request shapes of a bundle."""

    def __init__(self, client: Client, plans: int) -> None:
        info = client.model_info()
        self.info = info
        rng = np.random.default_rng(0)
        self.images = {c: rng.integers(0, 256, (info.image_size, info.image_size, 3), dtype=np.uint8) for c in info.cameras}
        lo = info.normalization_shift - info.normalization_scale
        hi = info.normalization_shift + info.normalization_scale
        self.plans = rng.uniform(lo, hi, (plans, info.horizon, info.action_dim)).astype(np.float32)
        bomb = blank_png(4096)
        self.bomb = {c: bomb for c in info.cameras}


def well_behaved(addr: str, load: Load, stop: threading.Event, out: Outcomes, kind: str = "steady") -> None:
    with Client(addr, timeout=10.0, retries=0) as client:
        while not stop.is_set():
            started = time.perf_counter()
            try:
                client.steer(load.images, load.plans)
                out.add(kind, "ok", time.perf_counter() - started)
            except Exception as e:  # noqa: BLE001 - every outcome is counted
                out.add(kind, result_of(e))


def bomber(addr: str, load: Load, stop: threading.Event, out: Outcomes, pause: float = 0.0) -> None:
    with Client(addr, timeout=30.0, retries=0) as client:
        while not stop.is_set():
            try:
                client.steer(load.bomb, load.plans[:4])
                out.add("bomb", "ok")
            except Exception as e:  # noqa: BLE001
                out.add("bomb", result_of(e))
            if pause:
                stop.wait(pause)


def prober(addr: str, stop: threading.Event, record: list, every: float = 0.1) -> None:
    """Health checks every `every` s on their own channel: (latency s, answered SERVING)."""
    with grpc.insecure_channel(addr) as channel:
        while not stop.is_set():
            started = time.perf_counter()
            try:
                ok = health_check(channel, timeout=2.0)
            except grpc.RpcError:
                ok = False
            record.append((time.perf_counter() - started, ok))
            stop.wait(every)


def percentiles(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    v = np.asarray(values) * 1e3
    return {"n": len(v), "p50_ms": round(float(np.percentile(v, 50)), 2), "p99_ms": round(float(np.percentile(v, 99)), 2)}


def bombs(args) -> None:
    addr, pid = os.environ["LPS_CLIENT_ADDR"].removeprefix("http://"), int(os.environ["LPS_SERVER_PID"])
    with Client(addr) as client:
        load = Load(client, args.plans)
    budget_mib = load.info.memory_budget_bytes / 2**20

    def phase(bombers: int) -> tuple[Outcomes, list, float, dict]:
        out, probes, stop = Outcomes(), [], threading.Event()
        threads = [threading.Thread(target=well_behaved, args=(addr, load, stop, out)) for _ in range(args.clients)]
        threads.append(threading.Thread(target=prober, args=(addr, stop, probes)))
        # The bomb clients run in their own process at the lowest CPU priority: on a small
        # machine they would otherwise starve the well-behaved clients of CPU in the load
        # generator itself, and the figure would measure Python, not the server.
        flood = None
        if bombers:
            flood = subprocess.Popen([sys.executable, __file__, "bombers", "--count", str(bombers), "--seconds", str(args.seconds),
                                      "--backoff-s", str(args.backoff_s)], stdout=subprocess.PIPE, text=True,
                                     preexec_fn=lambda: os.nice(args.bomber_nice))
        peak = 0.0
        for t in threads:
            t.start()
        ends = time.monotonic() + args.seconds
        while time.monotonic() < ends:
            peak = max(peak, proc(pid)["rss_mib"])
            time.sleep(0.05)
        stop.set()
        for t in threads:
            t.join()
        bombs_out = json.loads(flood.communicate()[0]) if flood else {}
        return out, probes, peak, bombs_out

    base, base_probes, base_peak, _ = phase(0)
    loaded, probes, peak, bomb_outcomes = phase(args.bombers)
    unloaded_p, loaded_p = percentiles(base.latencies["steady"]), percentiles(loaded.latencies["steady"])
    answered = sum(1 for _, ok in probes if ok)
    line = {
        "kind": "png_bombs", "clients": args.clients, "bombers": args.bombers, "seconds_per_phase": args.seconds, "plans": args.plans,
        "memory_budget_mib": round(budget_mib, 1), "well_behaved_unloaded": unloaded_p, "well_behaved_loaded": loaded_p,
        "p99_ratio": round(loaded_p["p99_ms"] / unloaded_p["p99_ms"], 3) if loaded_p.get("n") and unloaded_p.get("n") else None,
        "rss_sampled_peak_mib": round(peak, 1), "rss_unloaded_peak_mib": round(base_peak, 1), "vm_hwm_mib": round(proc(pid)["peak_rss_mib"], 1),
        "health_checks": len(probes), "health_answered": answered, "health_worst_ms": round(1e3 * max(s for s, _ in probes), 1) if probes else None,
        "bomber_nice": args.bomber_nice, "bomber_backoff_s": args.backoff_s,
        "outcomes": {**loaded.snapshot(), **bomb_outcomes},
    }
    print(json.dumps(line))
    if args.out:
        with open(args.out, "a") as f:
            f.write(json.dumps(line) + "\n")


def bombers(args) -> None:
    """The bomb clients of `bombs`, in their own process: prints their outcome counts."""
    addr = os.environ["LPS_CLIENT_ADDR"].removeprefix("http://")
    with Client(addr) as client:
        load = Load(client, 4)
    out, stop = Outcomes(), threading.Event()
    threads = [threading.Thread(target=bomber, args=(addr, load, stop, out, args.backoff_s)) for _ in range(args.count)]
    for t in threads:
        t.start()
    time.sleep(args.seconds)
    stop.set()
    for t in threads:
        t.join()
    print(json.dumps(out.snapshot()))


# The soak's intended outcomes: anything else is an error. A bomb may also meet its 30 s
# deadline: its decode waits on the background-priority decoding threads, which yield to
# everything else on a saturated machine, and DEADLINE_EXCEEDED is then the right answer.
INTENDED = {
    "steady": {"ok"}, "burst": {"ok", "Overloaded"}, "churn": {"ok"}, "cancel": {"ok", "cancelled"},
    "deadline": {"ok", "DeadlineExceeded"}, "bomb": {"ok", "Overloaded", "DeadlineExceeded"}, "oversized": {"Overloaded"},
    "malformed": {"InvalidRequest"},
}


def soak(args) -> None:
    addr, pid = os.environ["LPS_CLIENT_ADDR"].removeprefix("http://"), int(os.environ["LPS_SERVER_PID"])
    with Client(addr) as client:
        load = Load(client, args.plans)
    out, probes, stop = Outcomes(), [], threading.Event()
    rng_lock, rng = threading.Lock(), np.random.default_rng(1)

    def every(kind: str, pause: float, body) -> threading.Thread:
        def run() -> None:
            while not stop.is_set():
                started = time.perf_counter()
                try:
                    result = body()
                except Exception as e:  # noqa: BLE001 - every outcome is counted
                    result = result_of(e)
                out.add(kind, result, time.perf_counter() - started)
                stop.wait(pause)
        return threading.Thread(target=run, name=kind)

    steady_client = Client(addr, timeout=10.0, retries=0)
    side_client = Client(addr, timeout=10.0, retries=0)

    def churn() -> str:
        with Client(addr, timeout=10.0, retries=0) as c:
            c.steer(load.images, load.plans)
        return "ok"

    def cancel() -> str:
        future = side_client.stub.Steer.future(pb.SteerRequest(observation=_observation(load), plans=_pack(load.plans)), timeout=10.0)
        with rng_lock:
            wait = float(rng.uniform(0.0, 0.05))
        time.sleep(wait)
        return "cancelled" if future.cancel() else ("ok" if future.exception() is None else result_of(future.exception()))

    def deadline() -> str:
        side_client.steer(load.images, load.plans, timeout=0.005)
        return "ok"

    # One 4096 x 4096 raw frame is 48 MiB: over the server's 32 MiB message limit.
    from lps_client.convert import observation as to_observation, pack as to_tensor
    big = pb.SteerRequest(observation=to_observation({c: np.zeros((4096, 4096, 3), np.uint8) for c in load.info.cameras[:1]}),
                          plans=to_tensor(load.plans[:1]))

    def oversized() -> str:
        try:
            side_client.stub.Steer(big, timeout=10.0)
        except grpc.RpcError as e:
            return result_of(errors.from_rpc_error(e))
        return "ok"

    def malformed() -> str:
        side_client.steer(load.images, load.plans[:, :, :-1])  # wrong action dim
        return "ok"

    def burst() -> str:
        results = []
        threads = [threading.Thread(target=lambda: results.append(_try(lambda: side_client.steer(load.images, load.plans)))) for _ in range(args.burst)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for r in results[1:]:
            out.add("burst", r)
        return results[0]

    def steady() -> str:
        steady_client.steer(load.images, load.plans)
        return "ok"

    threads = [every("steady", 0.0, steady) for _ in range(args.clients)]
    threads += [every("churn", 0.2, churn), every("cancel", 0.2, cancel), every("deadline", 0.5, deadline),
                every("oversized", 2.0, oversized), every("malformed", 1.0, malformed), every("burst", 5.0, burst)]
    threads += [threading.Thread(target=bomber, args=(addr, load, stop, out, 0.5)) for _ in range(args.bombers)]
    threads.append(threading.Thread(target=prober, args=(addr, stop, probes, 1.0)))
    started = time.monotonic()
    samples = []
    for t in threads:
        t.start()
    sink = open(args.out, "w") if args.out else None
    try:
        while time.monotonic() - started < args.minutes * 60:
            time.sleep(args.sample_s)
            sample = {"t_s": round(time.monotonic() - started, 1), **proc(pid), "outcomes": out.snapshot(),
                      "health_failed": sum(1 for _, ok in probes if not ok)}
            samples.append(sample)
            if sink:
                sink.write(json.dumps(sample) + "\n")
                sink.flush()
    finally:
        stop.set()
        for t in threads:
            t.join()
        steady_client.close()
        side_client.close()
        if sink:
            sink.close()
    line = {"kind": "soak", "minutes": args.minutes, **soak_summary(samples, out.snapshot()),
            "health_checks": len(probes), "health_failed": sum(1 for _, ok in probes if not ok),
            "steady": percentiles(out.latencies["steady"])}
    print(json.dumps(line))
    if args.png:
        draw(samples, args.png)


def soak_summary(samples: list[dict], final: dict) -> dict:
    """Outcomes outside INTENDED, and how RSS, fds and threads moved over the last 20 minutes
    (the last two thirds of a run under 25 minutes). RSS drift compares the medians of the
    window's first and last quarters: single samples swing with the large requests in flight
    at that instant (a bomb holds ~100 MB while it decodes)."""
    unintended = {k: n for k, n in final.items() if k.split(":")[1] not in INTENDED[k.split(":")[0]]}
    span = samples[-1]["t_s"]
    tail_from = span - 20 * 60 if span >= 25 * 60 else span / 3
    tail = [s for s in samples if s["t_s"] >= tail_from]
    quarter = max(1, len(tail) // 4)
    first, last = (float(np.median([s["rss_mib"] for s in part])) for part in (tail[:quarter], tail[-quarter:]))
    # And the least-squares trend over the window, as a share of its mean RSS.
    t = np.array([s["t_s"] for s in tail])
    rss = np.array([s["rss_mib"] for s in tail])
    slope = float(np.polyfit(t, rss, 1)[0]) if len(tail) > 1 else 0.0
    return {"samples": len(samples), "outcomes": final, "unintended": unintended, "tail_from_s": round(tail_from, 1),
            "rss_trend_pct_over_window": round(100.0 * slope * (t[-1] - t[0]) / float(rss.mean()), 2),
            "rss_median_mib_first_last_quarter": [round(first, 1), round(last, 1)], "rss_drift_pct": round(100.0 * (last - first) / first, 2),
            "rss_tail_min_max_mib": [round(min(s["rss_mib"] for s in tail), 1), round(max(s["rss_mib"] for s in tail), 1)],
            "fds_tail_min_max": [min(s["fds"] for s in tail), max(s["fds"] for s in tail)],
            "threads_tail_min_max": [min(s["threads"] for s in tail), max(s["threads"] for s in tail)]}


def summary(args) -> None:
    """The soak's summary line again, from its samples file (e.g. after INTENDED changed)."""
    samples = [json.loads(l) for l in open(args.samples) if l.strip()]
    print(json.dumps({"kind": "soak_summary", "samples_file": args.samples, **soak_summary(samples, samples[-1]["outcomes"])}))


def _try(fn) -> str:
    try:
        fn()
        return "ok"
    except Exception as e:  # noqa: BLE001
        return result_of(e)


def _observation(load: Load) -> pb.Observation:
    from lps_client.convert import observation
    return observation(load.images)


def _pack(plans: np.ndarray) -> pb.Tensor:
    from lps_client.convert import pack
    return pack(plans)


def draw(samples: list[dict], path: str) -> None:
    """RSS, fds, threads and the outcome rates over time, one PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([s["t_s"] for s in samples]) / 60
    fig, axes = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    axes[0].plot(t, [s["rss_mib"] for s in samples])
    axes[0].set_ylabel("RSS (MiB)")
    axes[1].plot(t, [s["fds"] for s in samples])
    axes[1].set_ylabel("open fds")
    axes[2].plot(t, [s["threads"] for s in samples])
    axes[2].set_ylabel("threads")
    keys = sorted({k for s in samples for k in s["outcomes"]})
    dt = np.diff(np.concatenate([[0.0], t * 60]))
    for k in keys:
        counts = np.array([s["outcomes"].get(k, 0) for s in samples], dtype=float)
        axes[3].plot(t, np.diff(np.concatenate([[0.0], counts])) / np.maximum(dt, 1e-9), label=k)
    axes[3].set_ylabel("outcomes per s")
    axes[3].set_yscale("symlog")
    axes[3].legend(fontsize=6, ncol=3)
    axes[3].set_xlabel("minutes")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bombs")
    b.add_argument("--clients", type=int, default=4)
    b.add_argument("--bombers", type=int, default=64)
    b.add_argument("--seconds", type=float, default=30.0, help="length of each phase")
    b.add_argument("--plans", type=int, default=64)
    b.add_argument("--bomber-nice", type=int, default=19, help="CPU niceness of the bomb clients' process")
    b.add_argument("--backoff-s", type=float, default=0.0, help="bomb clients' pause after each answer")
    b.add_argument("--out")
    bb = sub.add_parser("bombers", help="(internal) the bomb clients of `bombs`")
    bb.add_argument("--count", type=int, required=True)
    bb.add_argument("--seconds", type=float, required=True)
    bb.add_argument("--backoff-s", type=float, default=0.0)
    s = sub.add_parser("soak")
    s.add_argument("--minutes", type=float, default=30.0)
    s.add_argument("--clients", type=int, default=2)
    s.add_argument("--bombers", type=int, default=4)
    s.add_argument("--burst", type=int, default=32)
    s.add_argument("--plans", type=int, default=64)
    s.add_argument("--sample-s", type=float, default=10.0)
    s.add_argument("--out")
    s.add_argument("--png")
    sm = sub.add_parser("summary", help="a soak's summary from its samples file")
    sm.add_argument("samples")
    args = parser.parse_args()
    {"bombs": bombs, "bombers": bombers, "soak": soak, "summary": summary}[args.command](args)


if __name__ == "__main__":
    main()
