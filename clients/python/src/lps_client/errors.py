"""Typed exceptions built from the server's gRPC status; each carries the server's message."""

from __future__ import annotations

import grpc


class LpsError(Exception):
    """Any failed lps call. ``code`` is the gRPC status code, ``message`` the server's text."""

    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message


class InvalidRequest(LpsError):
    """INVALID_ARGUMENT: the request broke a rule; the message names the field and the bound,
    ``rule`` names the rule (``shape``, ``action_dim``, ``horizon``, ``not_finite``, ``camera``,
    ``image``... as the server's ``lps-rule`` metadata says; None from older servers)."""

    rule: str | None = None


class Overloaded(LpsError):
    """RESOURCE_EXHAUSTED: the server's queue is full (or the message too large); retry later."""


class DeadlineExceeded(LpsError):
    """DEADLINE_EXCEEDED: the call's deadline passed before the server answered."""


class Unavailable(LpsError):
    """UNAVAILABLE: the server is unreachable, warming up or draining."""


class Unauthenticated(LpsError):
    """UNAUTHENTICATED: the server requires a bearer token and got none or a wrong one."""


class ServerError(LpsError):
    """INTERNAL or any other code: the model failed; the server keeps serving."""


_BY_CODE = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidRequest,
    grpc.StatusCode.RESOURCE_EXHAUSTED: Overloaded,
    grpc.StatusCode.DEADLINE_EXCEEDED: DeadlineExceeded,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
}


def from_rpc_error(error: grpc.RpcError) -> LpsError:
    """The typed exception for a grpc error (``grpc.RpcError`` from sync or aio calls)."""
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = error.details() if hasattr(error, "details") else str(error)
    typed = _BY_CODE.get(code, ServerError)(code, details or "")
    if isinstance(typed, InvalidRequest):
        typed.rule = _rule_of(error)
    return typed


def _rule_of(error: grpc.RpcError) -> str | None:
    """The ``lps-rule`` trailing metadata of an INVALID_ARGUMENT (sync calls return a sequence,
    aio calls an awaitable's result already gathered into ``trailing_metadata()``)."""
    try:
        metadata = error.trailing_metadata() if hasattr(error, "trailing_metadata") else None
    except Exception:  # an aio error whose call is gone
        return None
    for key, value in metadata or ():
        if key == "lps-rule":
            return value
    return None
