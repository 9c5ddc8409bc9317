"""Calls a running lps server's Steer and Score RPCs with grpcio, as a Python policy server would.

Usage: steer_client.py ADDR OUTDIR. Stubs are generated from proto/ into a temp dir with the
pinned grpcio-tools. The request (numpy images and plans, seeded) is written to OUTDIR so the
Rust test can send the identical request and compare scores.
"""
import json
import pathlib
import sys
import tempfile

import grpc
import numpy as np
from grpc_tools import protoc

ROOT = pathlib.Path(__file__).resolve().parents[2]


def load_stubs():
    out = tempfile.mkdtemp()
    code = protoc.main(["protoc", f"-I{ROOT / 'proto'}", f"--python_out={out}", f"--grpc_python_out={out}", "lps/v1/lps.proto"])
    if code != 0:
        raise SystemExit(f"protoc failed with {code}")
    sys.path.insert(0, out)
    from lps.v1 import lps_pb2, lps_pb2_grpc  # noqa: E402

    return lps_pb2, lps_pb2_grpc


def main():
    addr, outdir = sys.argv[1], pathlib.Path(sys.argv[2])
    pb, pb_grpc = load_stubs()
    channel = grpc.insecure_channel(addr)
    stub = pb_grpc.SteeringStub(channel)
    info = stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=10)
    rng = np.random.default_rng(0)
    images = {cam: rng.integers(0, 256, size=(20, 20, 3), dtype=np.uint8) for cam in info.cameras}
    plans = rng.uniform(-1, 1, size=(32, info.horizon, info.action_dim)).astype(np.float64)
    packed = pb.Tensor(shape=list(plans.shape), dtype=pb.DTYPE_FLOAT32, data=plans.astype("<f4").tobytes())
    observation = pb.Observation(
        images=[pb.CameraImage(camera=cam, raw=pb.RawImage(height=20, width=20, pixels=img.tobytes())) for cam, img in images.items()]
    )
    reply = stub.Steer(pb.SteerRequest(observation=observation, plans=packed), timeout=30)
    best_plan = np.frombuffer(reply.best_plan.data, dtype="<f4").reshape(tuple(reply.best_plan.shape))
    assert np.array_equal(best_plan, plans[reply.best_index].astype(np.float32)), "best_plan is the chosen plan"
    try:
        stub.Score(pb.ScoreRequest(observation=observation, plans=pb.Tensor(shape=[1, 2, 3], dtype=pb.DTYPE_FLOAT32, data=b"\0" * 24)), timeout=10)
        raise SystemExit("a wrong action dim must be refused")
    except grpc.RpcError as err:
        assert err.code() == grpc.StatusCode.INVALID_ARGUMENT, err
        invalid_message = err.details()
    outdir.mkdir(parents=True, exist_ok=True)
    for cam, img in images.items():
        (outdir / f"{cam}.u8").write_bytes(img.tobytes())
    (outdir / "plans.f32").write_bytes(plans.astype("<f4").tobytes())
    (outdir / "result.json").write_text(json.dumps({
        "best_index": reply.best_index,
        "scores": list(reply.scores),
        "shape": list(plans.shape),
        "batch_plans": reply.timing.batch_plans,
        "invalid_message": invalid_message,
    }))


if __name__ == "__main__":
    main()
