"""Expose a Python policy as the ``lps.v1.PolicySampler`` gRPC service, so ``lps train-value
--policy ADDR`` can query it live."""

from __future__ import annotations

from concurrent import futures
from typing import Callable, Mapping

import grpc
import numpy as np

from lps_client._proto.lps.v1 import lps_pb2 as pb
from lps_client._proto.lps.v1 import lps_pb2_grpc as pb_grpc
from lps_client.convert import pack


def _images(observation: pb.Observation) -> dict:
    out = {}
    for image in observation.images:
        if image.HasField("raw"):
            out[image.camera] = np.frombuffer(image.raw.pixels, dtype=np.uint8).reshape(image.raw.height, image.raw.width, 3)
        else:
            out[image.camera] = image.encoded
    return out


class _Sampler(pb_grpc.PolicySamplerServicer):
    def __init__(self, sample_fn: Callable[[Mapping[str, np.ndarray], int, int], np.ndarray]) -> None:
        self.sample_fn = sample_fn

    def Sample(self, request, context):
        plans = np.asarray(self.sample_fn(_images(request.observation), request.num_plans, request.horizon), dtype=np.float32)
        if plans.ndim != 3 or plans.shape[0] < 1 or plans.shape[1] != request.horizon:
            context.abort(grpc.StatusCode.INTERNAL, f"sample_fn returned shape {plans.shape}, expected [{request.num_plans}, {request.horizon}, A]")
        return pb.SampleResponse(plans=pack(plans))


def serve_policy(sample_fn: Callable[[Mapping[str, np.ndarray], int, int], np.ndarray], address: str = "127.0.0.1:0") -> tuple[grpc.Server, int]:
    """Starts a PolicySampler server; ``sample_fn(images, K, h) -> [K, h, A]``. Returns the
    server (call ``.stop(grace)``) and the bound port."""
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    pb_grpc.add_PolicySamplerServicer_to_server(_Sampler(sample_fn), server)
    port = server.add_insecure_port(address)
    server.start()
    return server, port
