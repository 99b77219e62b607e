"""Which sampling parameters an endpoint refuses, read from its HTTP 400, and the request
body without them (pure).

A strict structured-output mode may also refuse the length limit (``maxLength``) that the
answer schemas put on a reason; the schema is then sent without it.

OpenAI's reasoning models (the o-series, GPT-5 and later) refuse two of the parameters every
chat call sends. ``max_tokens`` is "not supported with this model. Use 'max_completion_tokens'
instead", and a ``temperature`` other than 1 is an "Unsupported value". Azure's deployments
of them answer the same. Without this, every call of a run on such a model fails and each
robot drives on its fallback velocity.

So the client does what it does for the structured-output dialect. It reads the refusal,
changes the body once (``max_completion_tokens`` for ``max_tokens``, no ``temperature``, no
``seed``), sends it again at once (not a retry), and remembers the change for that endpoint
and model. Dropping ``temperature`` leaves it to the server's default (1 on those models), so
the answers are no longer greedy. The client logs a warning that says so, once per process.
"""

from __future__ import annotations

from typing import Any

import msgspec

__all__ = ["ADAPTATIONS", "adapted_body", "rejected_param", "why"]

# What a body can be changed by, in the order a body may need them.
ADAPTATIONS = ("max_completion_tokens", "no_temperature", "no_seed", "no_length_limits")

_WHY = {
    "max_completion_tokens": "the endpoint takes max_completion_tokens instead of max_tokens "
                             "(a reasoning model spends them on its reasoning too: raise "
                             "llm.max_tokens if answers come back empty)",
    "no_temperature": "the endpoint refuses llm.temperature; it samples at its own default "
                      "now, so the answers are no longer greedy or repeatable",
    "no_seed": "the endpoint refuses llm.seed; calls are sent without it",
    "no_length_limits": "the endpoint's strict structured outputs refuse the reasons' length "
                        "limit (maxLength); the schema is sent without it, and the prompt "
                        "still asks for a short reason",
}


class _Error(msgspec.Struct):
    message: str = ""
    param: str | None = None
    code: str | None = None


class _ErrorBody(msgspec.Struct):
    error: _Error | str | None = None


def rejected_param(status: int, body: bytes) -> str | None:
    """The adaptation that a refusal asks for, or None (not such a refusal).

    The bodies are OpenAI's, as its API answers a reasoning model's call:

    >>> rejected_param(400, b'{"error": {"message": "Unsupported parameter: \\'max_tokens\\' is '
    ...     b'not supported with this model. Use \\'max_completion_tokens\\' instead.", "type": '
    ...     b'"invalid_request_error", "param": "max_tokens", "code": "unsupported_parameter"}}')
    'max_completion_tokens'
    >>> rejected_param(400, b'{"error": {"message": "Unsupported value: \\'temperature\\' does '
    ...     b'not support 0 with this model. Only the default (1) value is supported.", "param": '
    ...     b'"temperature", "code": "unsupported_value"}}')
    'no_temperature'
    >>> rejected_param(400, b"Unsupported parameter: 'seed' is not supported with this model.")
    'no_seed'
    >>> rejected_param(400, b'{"error": {"message": "Invalid schema for response_format \\'a\\': '
    ...     b'In context=(\\'properties\\', \\'reasoning\\'), \\'maxLength\\' is not permitted.", '
    ...     b'"param": "response_format"}}')
    'no_length_limits'
    >>> rejected_param(400, b'{"error": {"message": "messages: field required"}}') is None
    True
    >>> rejected_param(500, b"Unsupported parameter: 'max_tokens'") is None  # not a refusal
    True
    """
    if status not in (400, 422):
        return None
    text = body[:2000].decode("utf-8", "replace")
    param = None
    try:
        error = msgspec.json.decode(body, type=_ErrorBody).error
    except msgspec.MsgspecError:
        error = None
    if isinstance(error, _Error):
        text, param = error.message, error.param
    elif isinstance(error, str):
        text = error
    lowered = text.lower()
    unsupported = "unsupported" in lowered or "not supported" in lowered
    if "max_completion_tokens" in text and (param == "max_tokens" or "'max_tokens'" in text):
        return "max_completion_tokens"
    if unsupported and (param == "temperature" or "'temperature'" in text):
        return "no_temperature"
    if unsupported and (param == "seed" or "'seed'" in text):
        return "no_seed"
    refused = unsupported or "not permitted" in lowered or "not allowed" in lowered
    if refused and ("maxlength" in lowered or "minlength" in lowered):
        return "no_length_limits"  # a strict schema mode's; checked before the dialect's
    return None


def adapted_body(body: dict[str, Any], adapted: frozenset[str]) -> dict[str, Any]:
    """``body`` changed by each adaptation in ``adapted`` (a new dict; pure).

    >>> adapted_body({"max_tokens": 96, "temperature": 0.0, "seed": 0, "stream": False},
    ...              frozenset({"max_completion_tokens", "no_temperature"}))
    {'seed': 0, 'stream': False, 'max_completion_tokens': 96}
    """
    out = dict(body)
    if "max_completion_tokens" in adapted and "max_tokens" in out:
        out["max_completion_tokens"] = out.pop("max_tokens")
    if "no_temperature" in adapted:
        out.pop("temperature", None)
    if "no_seed" in adapted:
        out.pop("seed", None)
    return out


def why(adaptation: str) -> str:
    """What an adaptation changes, for the warning that reports it."""
    return _WHY[adaptation]
