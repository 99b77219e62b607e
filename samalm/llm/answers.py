"""The answers an LLM must give, as msgspec Structs, and their JSON schemas.

Field order is part of the contract: the numbers come first and the free text last, so that an
answer cut off by ``max_tokens`` still holds the velocity (the client salvages it, see
:func:`samalm.llm.parse.salvage_truncated`). The paper's Auto-CoT is kept as a *short* reasoning
after the numbers: a 135M model gains nothing from a long chain of thought before the numbers,
and a long one before them is what a length cut-off destroys first.

>>> sorted(answer_schema(ActorAnswer)["properties"])
['reasoning', 'vx', 'vy']
>>> answer_schema(ActorAnswer)["required"]
['vx', 'vy', 'reasoning']
"""

from __future__ import annotations

import copy
import functools
from typing import Annotated, Any

import msgspec

__all__ = [
    "REASONING_MAX",
    "ActorAnswer",
    "CentralAnswer",
    "CriticAnswer",
    "ReasonAnswer",
    "RobotCommand",
    "answer_schema",
    "schema_name",
]

REASONING_MAX = 120  # characters; asked for in the schema, truncated locally (never an error)

# The length limit is advertised to the server (grammar-constrained decoding keeps the answer
# short) but not enforced on decode: an over-long reason is truncated, not a failed call.
_Reason = Annotated[str, msgspec.Meta(extra_json_schema={"maxLength": REASONING_MAX})]


class ActorAnswer(msgspec.Struct, forbid_unknown_fields=True):
    """An actor's control signal [vx, vy] (Eq. 2) and a brief Auto-CoT reason."""

    vx: float
    vy: float
    reasoning: _Reason = ""


class CriticAnswer(msgspec.Struct, forbid_unknown_fields=True):
    """An LLM critic's grade (Eq. 5 checklist): score <= 100 and the reason."""

    score: float
    reason: _Reason = ""


class ReasonAnswer(msgspec.Struct, forbid_unknown_fields=True):
    """The "hybrid" critic: the exact rule score is kept, the LLM only writes the reason."""

    reason: _Reason


class RobotCommand(msgspec.Struct, forbid_unknown_fields=True):
    """One robot's velocity in the centralized baseline's answer."""

    id: int
    vx: float
    vy: float


class CentralAnswer(msgspec.Struct, forbid_unknown_fields=True):
    """The centralized baseline: every robot's velocity, then one short reason."""

    actions: list[RobotCommand]
    reasoning: _Reason = ""


def schema_name(answer_type: type) -> str:
    """The ``json_schema.name`` sent to the server (letters, digits, ``_``)."""
    return answer_type.__name__.lower()


@functools.cache
def _schema(answer_type: type) -> dict[str, Any]:
    raw = msgspec.json.schema(answer_type)
    defs = raw.get("$defs", {})
    out = _inline(raw, defs)
    out.pop("$defs", None)
    return _strict(out)


def answer_schema(answer_type: type) -> dict[str, Any]:
    """The JSON schema of ``answer_type``, self-contained and in OpenAI "strict" form.

    msgspec emits ``{"$ref": "#/$defs/X", "$defs": ...}``; references are inlined because some
    servers' grammar converters handle ``$ref`` badly. Every property is listed in
    ``required`` and ``additionalProperties`` is false, as OpenAI's strict mode demands; the
    decoder still accepts a missing ``reasoning``.
    """
    return copy.deepcopy(_schema(answer_type))


# --- private helpers ---------------------------------------------------------------------------


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            return _inline(defs[ref.rsplit("/", 1)[1]], defs)
        return {k: _inline(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def _strict(node: Any) -> Any:
    if isinstance(node, dict):
        node = {k: _strict(v) for k, v in node.items()}
        node.pop("default", None)  # OpenAI's strict mode rejects "default"
        if node.get("type") == "object" and "properties" in node:
            node["required"] = list(node["properties"])
            node["additionalProperties"] = False
            node.pop("title", None)
        return node
    if isinstance(node, list):
        return [_strict(v) for v in node]
    return node
