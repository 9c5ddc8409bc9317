"""openpi's wire format: msgpack with numpy arrays as ``{b"__ndarray__": True, b"data", b"dtype",
b"shape"}`` maps and numpy scalars as ``{b"__npgeneric__": True, b"data", b"dtype"}`` (the
layout of openpi-client's ``msgpack_numpy``; this is our own implementation of it)."""

from __future__ import annotations

import msgpack
import numpy as np


def _encode(obj):
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in ("V", "O", "c"):
            raise ValueError(f"unsupported dtype {obj.dtype}")
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str, b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _decode(obj):
    if b"__ndarray__" in obj:
        return np.frombuffer(obj[b"data"], dtype=np.dtype(obj[b"dtype"])).reshape(obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj) -> bytes:
    """Encodes ``obj`` (dicts, lists, numpy arrays...) the way openpi does."""
    return msgpack.packb(obj, default=_encode)


def unpackb(data: bytes):
    """Decodes an openpi message."""
    return msgpack.unpackb(data, object_hook=_decode)
