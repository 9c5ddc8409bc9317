"""Synchronous and asyncio clients of the lps Steering service."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping, Optional

import grpc
import numpy as np

from lps_client._proto.lps.v1 import lps_pb2 as pb
from lps_client._proto.lps.v1 import lps_pb2_grpc as pb_grpc
from lps_client.convert import Confidence, History, Image, ModelInfo, Timing, Work, observation, plans_tensor, unpack
from lps_client.errors import DeadlineExceeded, Unavailable, from_rpc_error


def _typed(error: grpc.RpcError, started: float, deadline: float):
    """The typed error; a call cut off at its deadline is DeadlineExceeded whatever the code
    (tonic servers answer a deadline that passes while the request is still being read with
    CANCELLED "Timeout expired")."""
    typed = from_rpc_error(error)
    if typed.code == grpc.StatusCode.CANCELLED and time.monotonic() - started >= deadline * 0.9:
        return DeadlineExceeded(grpc.StatusCode.DEADLINE_EXCEEDED, f"deadline of {deadline:.3f} s passed ({typed.message})")
    return typed

#: Plans of 1024 x 16 x 7 float32 are ~460 KB; allow large messages both ways.
CHANNEL_OPTIONS = [("grpc.max_send_message_length", 256 << 20), ("grpc.max_receive_message_length", 256 << 20)]


@dataclass(frozen=True)
class Security:
    """How to reach a server that uses TLS and/or bearer tokens.

    ``root_certificates``: PEM of the CA that signed the server certificate (TLS on when this
    or a client certificate is given). ``client_certificate`` / ``client_key``: PEM, for servers
    that require mutual TLS. ``server_name``: the name to verify when it differs from the
    address's host. ``token``: sent as ``authorization: Bearer <token>`` on every call."""

    root_certificates: Optional[bytes] = None
    client_certificate: Optional[bytes] = None
    client_key: Optional[bytes] = None
    server_name: Optional[str] = None
    token: Optional[str] = None

    @property
    def uses_tls(self) -> bool:
        return self.root_certificates is not None or self.client_certificate is not None

    def options(self):
        extra = [("grpc.ssl_target_name_override", self.server_name)] if self.server_name else []
        return CHANNEL_OPTIONS + extra

    def credentials(self) -> grpc.ChannelCredentials:
        if (self.client_certificate is None) != (self.client_key is None):
            raise ValueError("client_certificate and client_key go together")
        return grpc.ssl_channel_credentials(root_certificates=self.root_certificates, private_key=self.client_key, certificate_chain=self.client_certificate)

    def metadata(self):
        return (("authorization", f"Bearer {self.token}"),) if self.token else None


def _channel(module, address: str, security: Optional[Security]):
    if security is not None and security.uses_tls:
        return module.secure_channel(address, security.credentials(), options=security.options())
    return module.insecure_channel(address, options=CHANNEL_OPTIONS if security is None else security.options())


@dataclass(frozen=True)
class SteerResult:
    """The plan lps chose."""

    best_index: int
    best_plan: np.ndarray
    scores: np.ndarray
    timing: Timing
    confidence: Confidence
    work: Optional[Work] = None
    # The decision's id in the server's decision log (``lps serve --decision-log``), for
    # :meth:`Client.report_outcome`; 0 when the server keeps no log.
    decision_id: int = 0


@dataclass(frozen=True)
class ScoreResult:
    """A score per plan (and per-step values when asked for; NaN for steps a budgeted request
    did not imagine)."""

    scores: np.ndarray
    best_index: int
    step_values: Optional[np.ndarray]
    timing: Timing
    confidence: Confidence
    work: Optional[Work] = None
    decision_id: int = 0


@dataclass(frozen=True)
class ImagineResult:
    """What the world model imagines each plan leads to (``Imagine``): ``frames[(plan, step,
    camera)]`` is the PNG of that camera's decoded imagined view after the plan's ``step + 1``-th
    action (the model's image size; decode with any PNG reader), beside the exact scores and
    the ``[B, H]`` step values."""

    scores: np.ndarray
    step_values: np.ndarray
    frames: dict
    timing: Timing


def _imagine_result(reply: pb.ImagineResponse) -> ImagineResult:
    frames = {(f.plan, f.step, f.camera): f.png for f in reply.frames}
    return ImagineResult(np.asarray(reply.scores, dtype=np.float32), unpack(reply.step_values), frames, Timing.of(reply.timing))


def _work(reply) -> Optional[Work]:
    return Work.of(reply.work) if reply.HasField("work") else None


def _steer_result(reply: pb.SteerResponse) -> SteerResult:
    return SteerResult(reply.best_index, unpack(reply.best_plan), np.asarray(reply.scores, dtype=np.float32), Timing.of(reply.timing), Confidence.of(reply.confidence), _work(reply), reply.decision_id)


def _score_result(reply: pb.ScoreResponse) -> ScoreResult:
    steps = unpack(reply.step_values) if reply.HasField("step_values") else None
    return ScoreResult(np.asarray(reply.scores, dtype=np.float32), reply.best_index, steps, Timing.of(reply.timing), Confidence.of(reply.confidence), _work(reply), reply.decision_id)


def _outcome(decision_id: int, reward: float, executed_index: Optional[int]) -> pb.OutcomeReport:
    report = pb.OutcomeReport(decision_id=decision_id, reward=reward)
    if executed_index is not None:
        report.executed_index = executed_index
    return report


class Client:
    """A blocking client. ``timeout`` is the default per-call deadline in seconds; calls that
    fail with UNAVAILABLE (server starting, draining, unreachable) are retried ``retries``
    times with exponential backoff; nothing else is retried. ``security``: TLS and token
    (:class:`Security`); plaintext without."""

    def __init__(self, address: str, timeout: float = 10.0, retries: int = 3, backoff: float = 0.1, security: Optional[Security] = None) -> None:
        self.channel = _channel(grpc, address, security)
        self.stub = pb_grpc.SteeringStub(self.channel)
        self.timeout, self.retries, self.backoff = timeout, retries, backoff
        self.metadata = security.metadata() if security else None

    def _call(self, method, request, timeout: Optional[float]):
        delay = self.backoff
        deadline = self.timeout if timeout is None else timeout
        for attempt in range(self.retries + 1):
            started = time.monotonic()
            try:
                return method(request, timeout=deadline, metadata=self.metadata)
            except grpc.RpcError as error:
                typed = _typed(error, started, deadline)
                if not isinstance(typed, Unavailable) or attempt == self.retries:
                    raise typed from None
                time.sleep(delay)
                delay *= 2
        raise AssertionError("unreachable")

    def model_info(self, timeout: Optional[float] = None) -> ModelInfo:
        """Everything needed to build a valid request (cameras, action dim, horizons...)."""
        return ModelInfo.of(self._call(self.stub.GetModelInfo, pb.GetModelInfoRequest(), timeout))

    def steer(self, images: Mapping[str, Image], plans: np.ndarray, timeout: Optional[float] = None, history: Optional[History] = None, proprio: Optional[np.ndarray] = None, work_fraction: float = 0.0, budget_ms: float = 0.0) -> SteerResult:
        """The best of ``plans`` ``[B, H, A]`` (raw action units) for this observation;
        ``work_fraction`` in (0, 1) bounds the work to that fraction of exact scoring
        (successive halving over the horizon; the result's ``work`` says what was done);
        ``budget_ms`` instead bounds the model time in milliseconds, which the server turns into
        such a fraction from what its recent exact calls cost (exact when the budget covers it)."""
        request = pb.SteerRequest(observation=observation(images, history, proprio), plans=plans_tensor(plans), work_fraction=work_fraction, compute_budget_ms=budget_ms)
        return _steer_result(self._call(self.stub.Steer, request, timeout))

    def score(self, images: Mapping[str, Image], plans: np.ndarray, step_values: bool = False, timeout: Optional[float] = None, history: Optional[History] = None, proprio: Optional[np.ndarray] = None, work_fraction: float = 0.0, budget_ms: float = 0.0) -> ScoreResult:
        """A score per plan, in order."""
        request = pb.ScoreRequest(observation=observation(images, history, proprio), plans=plans_tensor(plans), return_step_values=step_values, work_fraction=work_fraction, compute_budget_ms=budget_ms)
        return _score_result(self._call(self.stub.Score, request, timeout))

    def imagine(self, images: Mapping[str, Image], plans: np.ndarray, timeout: Optional[float] = None, history: Optional[History] = None, proprio: Optional[np.ndarray] = None) -> ImagineResult:
        """The world model's decoded imagination of each of ``plans`` (at most 16)."""
        request = pb.ImagineRequest(observation=observation(images, history, proprio), plans=plans_tensor(plans))
        return _imagine_result(self._call(self.stub.Imagine, request, timeout))

    def report_outcome(self, decision_id: int, reward: float, executed_index: Optional[int] = None, timeout: Optional[float] = None) -> None:
        """What came of a logged decision: ``reward`` after executing the chunk (e.g. 1.0 for
        success at its end), and ``executed_index`` when the robot ran another of the decision's
        plans than the chosen one (0 after falling back to the policy's own first sample). The
        server keeps it beside the decision for ``lps train-value --decisions``."""
        self._call(self.stub.ReportOutcome, _outcome(decision_id, reward, executed_index), timeout)

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AsyncClient:
    """The asyncio twin of :class:`Client`."""

    def __init__(self, address: str, timeout: float = 10.0, retries: int = 3, backoff: float = 0.1, security: Optional[Security] = None) -> None:
        self.channel = _channel(grpc.aio, address, security)
        self.stub = pb_grpc.SteeringStub(self.channel)
        self.timeout, self.retries, self.backoff = timeout, retries, backoff
        self.metadata = security.metadata() if security else None

    async def _call(self, method, request, timeout: Optional[float]):
        import asyncio

        delay = self.backoff
        deadline = self.timeout if timeout is None else timeout
        for attempt in range(self.retries + 1):
            started = time.monotonic()
            try:
                return await method(request, timeout=deadline, metadata=self.metadata)
            except grpc.RpcError as error:
                typed = _typed(error, started, deadline)
                if not isinstance(typed, Unavailable) or attempt == self.retries:
                    raise typed from None
                await asyncio.sleep(delay)
                delay *= 2
        raise AssertionError("unreachable")

    async def model_info(self, timeout: Optional[float] = None) -> ModelInfo:
        """See :meth:`Client.model_info`."""
        return ModelInfo.of(await self._call(self.stub.GetModelInfo, pb.GetModelInfoRequest(), timeout))

    async def steer(self, images: Mapping[str, Image], plans: np.ndarray, timeout: Optional[float] = None, history: Optional[History] = None, proprio: Optional[np.ndarray] = None, work_fraction: float = 0.0, budget_ms: float = 0.0) -> SteerResult:
        request = pb.SteerRequest(observation=observation(images, history, proprio), plans=plans_tensor(plans), work_fraction=work_fraction, compute_budget_ms=budget_ms)
        return _steer_result(await self._call(self.stub.Steer, request, timeout))

    async def score(self, images: Mapping[str, Image], plans: np.ndarray, step_values: bool = False, timeout: Optional[float] = None, history: Optional[History] = None, proprio: Optional[np.ndarray] = None, work_fraction: float = 0.0, budget_ms: float = 0.0) -> ScoreResult:
        request = pb.ScoreRequest(observation=observation(images, history, proprio), plans=plans_tensor(plans), return_step_values=step_values, work_fraction=work_fraction, compute_budget_ms=budget_ms)
        return _score_result(await self._call(self.stub.Score, request, timeout))

    async def report_outcome(self, decision_id: int, reward: float, executed_index: Optional[int] = None, timeout: Optional[float] = None) -> None:
        """See :meth:`Client.report_outcome`."""
        await self._call(self.stub.ReportOutcome, _outcome(decision_id, reward, executed_index), timeout)

    async def close(self) -> None:
        await self.channel.close()
