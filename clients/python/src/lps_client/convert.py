"""numpy <-> lps.v1 messages: packed float32 tensors and camera images."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from lps_client._proto.lps.v1 import lps_pb2 as pb

Image = Union[np.ndarray, bytes]
"""An HxWx3 uint8 array, or PNG/JPEG file bytes."""

# Each history step: ({camera: image}, executed action [A]) or, for a bundle with
# proprioception, ({camera: image}, executed action [A], proprioception [P]).
History = Sequence[Tuple]
"""Recent steps, oldest first: ``({camera: image}, executed action [A])`` each."""


def pack(array: np.ndarray) -> pb.Tensor:
    """Any float array -> a float32 little-endian tensor message (converted once)."""
    values = np.ascontiguousarray(array, dtype="<f4")
    return pb.Tensor(shape=list(values.shape), dtype=pb.DTYPE_FLOAT32, data=values.tobytes())


def unpack(tensor: pb.Tensor) -> np.ndarray:
    """A float32 tensor message -> a numpy array of its shape."""
    if tensor.dtype != pb.DTYPE_FLOAT32:
        raise ValueError(f"expected DTYPE_FLOAT32, got {pb.DType.Name(tensor.dtype)}")
    return np.frombuffer(tensor.data, dtype="<f4").reshape(tuple(tensor.shape))


def observation(images: Mapping[str, Image], history: Optional[History] = None, proprio: Optional[np.ndarray] = None) -> pb.Observation:
    """``{camera: image}`` -> an observation message. ``history``: the steps just before it,
    oldest first, each ``({camera: image}, executed action [A])`` in raw action units, or
    ``({camera: image}, action [A], proprio [P])`` for a bundle with proprioception; the
    server then filters the world model's state over them (``ModelInfo.context`` says how many
    the bundle was trained with). ``proprio``: the robot's state now, raw units, the values of
    ``ModelInfo.proprio``'s keys concatenated in order (required by a bundle that lists keys)."""
    out = pb.Observation()
    _add_images(out.images, images)
    out.proprio.extend(_vector(proprio, "proprio"))
    for k, entry in enumerate(history or ()):
        if len(entry) not in (2, 3):
            raise ValueError(f"history[{k}]: expected (images, action) or (images, action, proprio), got {len(entry)} items")
        frames, action = entry[0], entry[1]
        a = np.asarray(action, dtype=np.float32)
        if a.ndim != 1:
            raise ValueError(f"history[{k}]: the action must be one [A] vector, got shape {a.shape}")
        step = out.history.add()
        _add_images(step.images, frames)
        step.action.extend(a.tolist())
        step.proprio.extend(_vector(entry[2] if len(entry) == 3 else None, f"history[{k}].proprio"))
    return out


def _vector(values: Optional[np.ndarray], name: str) -> list:
    """One [P] vector as floats (empty for None)."""
    if values is None:
        return []
    v = np.asarray(values, dtype=np.float32)
    if v.ndim != 1:
        raise ValueError(f"{name}: expected one [P] vector, got shape {v.shape}")
    return v.tolist()


def _add_images(repeated, images: Mapping[str, Image]) -> None:
    """Appends ``{camera: image}`` to a repeated CameraImage field."""
    for camera, image in images.items():
        if isinstance(image, (bytes, bytearray, memoryview)):
            repeated.append(pb.CameraImage(camera=camera, encoded=bytes(image)))
            continue
        array = np.asarray(image)
        if array.ndim != 3 or array.shape[2] != 3:
            raise ValueError(f"camera {camera!r}: expected an HxWx3 image, got shape {array.shape}")
        if array.dtype != np.uint8:
            raise ValueError(f"camera {camera!r}: expected uint8 pixels, got {array.dtype}")
        h, w, _ = array.shape
        repeated.append(pb.CameraImage(camera=camera, raw=pb.RawImage(height=h, width=w, pixels=np.ascontiguousarray(array).tobytes())))


def plans_tensor(plans: np.ndarray) -> pb.Tensor:
    """``[B, H, A]`` plans of any float dtype -> a packed tensor (shape checked here)."""
    array = np.asarray(plans)
    if array.ndim != 3:
        raise ValueError(f"plans must be [B, H, A], got shape {array.shape}")
    return pack(array)


@dataclass(frozen=True)
class Timing:
    """Where the server's time went."""

    queue_seconds: float
    model_seconds: float
    total_seconds: float
    batch_plans: int
    batch_requests: int

    @staticmethod
    def of(message: pb.Timing) -> "Timing":
        return Timing(message.queue_seconds, message.model_seconds, message.total_seconds, message.batch_plans, message.batch_requests)


@dataclass(frozen=True)
class Confidence:
    """How clearly the scores single out the chosen plan: ``margin`` (best minus median
    score), ``relative_margin`` (margin over best minus worst, in [0, 1]) and ``fallback``
    (relative margin below the server's ``--fallback-below``: the model cannot tell the plans
    apart, or every plan's similarity to the data below ``--fallback-similarity-below``).
    ``data_similarity``: with a bundle data bank (``lps data-bank``) and an exact answer, the
    chosen plan's imagined end state's largest cosine with the data's imagined states, in
    [-1, 1]; None otherwise. ``action_distance``: with the action prior on (``lps serve
    --action-prior-weight``, or the bundle's recorded weight), the chosen plan's mean squared
    difference per normalized action value from the nearest recorded action chunk (0: it repeats
    one); None otherwise."""

    margin: float
    relative_margin: float
    fallback: bool
    data_similarity: Optional[float] = None
    action_distance: Optional[float] = None

    @staticmethod
    def of(message: pb.Confidence) -> "Confidence":
        similarity = message.data_similarity if message.HasField("data_similarity") else None
        distance = message.action_distance if message.HasField("action_distance") else None
        return Confidence(message.margin, message.relative_margin, message.fallback, similarity, distance)


@dataclass(frozen=True)
class Work:
    """What a request with a compute budget (``work_fraction``) imagined: ``fraction`` of the
    exact rollout's plan-steps, and per plan the horizon steps imagined (``H`` for the plans that
    reached the end, the chosen one among them; a dropped plan's score is its weighted value over
    its steps). With ``budget_ms``, ``predicted_ms`` is the model time the server predicted for
    that work (else None)."""

    fraction: float
    steps_imagined: np.ndarray
    predicted_ms: Optional[float] = None

    @staticmethod
    def of(message: pb.Work) -> "Work":
        predicted = message.predicted_ms if message.predicted_ms > 0 else None
        return Work(message.fraction, np.asarray(message.steps_imagined, dtype=np.int64), predicted)


@dataclass(frozen=True)
class ModelInfo:
    """What the served bundle accepts and how it was made (``GetModelInfo``), as plain Python:
    cameras in encoder order, the action dim, the horizons, the action normalization
    (``normalized = (raw - shift) / scale``), the history steps a request may carry
    (``context - 1``), the request bounds (plans, message bytes, pixels over all images, the
    server's memory budget), and the bundle's identity."""

    action_dim: int
    horizon: int
    max_horizon: int
    cameras: tuple
    image_size: int
    max_plans_per_request: int
    normalization_method: str
    normalization_shift: np.ndarray
    normalization_scale: np.ndarray
    preset: str
    parameter_count: int
    bundle_format_version: int
    trained: bool
    training: str
    plan_discount: float
    precision: str
    device: str
    max_message_bytes: int
    context: int
    max_request_pixels: int
    memory_budget_bytes: int
    # ((key, dim), ...): the proprioception Observation.proprio concatenates, in order (empty:
    # cameras alone).
    proprio: tuple = ()
    # "mode" or "probs": how the server's imagination reads the stochastic state.
    imagination: str = "mode"

    @staticmethod
    def of(message: pb.ModelInfo) -> "ModelInfo":
        n = message.normalization
        return ModelInfo(
            message.action_dim, message.horizon, message.max_horizon, tuple(message.cameras), message.image_size,
            message.max_plans_per_request, n.method, np.asarray(n.shift, dtype=np.float32), np.asarray(n.scale, dtype=np.float32),
            message.preset, message.parameter_count, message.bundle_format_version, message.trained, message.training,
            message.plan_discount, message.precision, message.device, message.max_message_bytes, message.context,
            message.max_request_pixels, message.memory_budget_bytes,
            tuple((p.key, p.dim) for p in message.proprio), message.imagination or "mode",
        )
