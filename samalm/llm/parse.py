"""Turn an LLM's answer text into a validated answer Struct, or raise :class:`LLMParseError`.

Pure functions, no I/O. The rules, in order:

1. the whole text must decode as JSON of the answer type (msgspec, strict types: ``"0.5"`` is not
   a number, ``true`` is not a float, unknown fields are rejected);
2. otherwise the first balanced ``{...}`` object inside prose is tried (counted as
   ``extracted`` by the caller: a server without structured output wraps JSON in prose);
3. otherwise, when the server cut the answer at ``max_tokens`` (``finish_reason == "length"``),
   the leading numeric fields are salvaged from the truncated prefix, but only when every
   required number is complete (``salvaged``);
4. otherwise the answer is a parse failure.

Every float in the result must be finite (msgspec already rejects ``NaN`` tokens and out-of-range
literals such as ``1e999``).

>>> from samalm.llm.answers import ActorAnswer
>>> parse_answer('{"vx": 0.5, "vy": -1, "reasoning": "go"}', ActorAnswer).value
ActorAnswer(vx=0.5, vy=-1.0, reasoning='go')
>>> parse_answer('Sure! {"vx": 1, "vy": 2} hope it helps', ActorAnswer).how
'extracted'
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal

import msgspec

from samalm.errors import LLMParseError

__all__ = ["Parsed", "first_json_object", "parse_answer", "salvage_truncated"]

MAX_ANSWER_CHARS = 64_000  # longer answers are refused before any decoding
# Characters that first_json_object may examine over all its tries. Each '{' that never closes
# costs a scan to the end of the text, so a degenerate answer ("{{{{..." from a small model's
# repetition loop) would cost len**2: 9 s at 8 000 characters, ~10 minutes at the cap, all of
# it on the robot's event loop. Four whole scans of the longest answer cover any real one.
SCAN_BUDGET = 4 * MAX_ANSWER_CHARS

How = Literal["json", "extracted", "salvaged"]


class Parsed(msgspec.Struct, frozen=True):
    value: Any
    how: How


def parse_answer(text: str, answer_type: type, *, truncated: bool = False) -> Parsed:
    """Decode ``text`` into ``answer_type``; see the module docstring for the rules."""
    if len(text) > MAX_ANSWER_CHARS:
        raise LLMParseError(f"answer too long ({len(text)} characters)")
    first_error: str | None = None
    try:
        return Parsed(_decode(text.strip(), answer_type), "json")
    except LLMParseError as exc:
        first_error = str(exc)
    obj = first_json_object(text)
    if obj is not None and obj != text.strip():
        try:
            return Parsed(_decode(obj, answer_type), "extracted")
        except LLMParseError as exc:
            first_error = str(exc)
    if truncated:
        value = salvage_truncated(text, answer_type)
        if value is not None:
            return Parsed(value, "salvaged")
    raise LLMParseError(first_error or "no JSON object in the answer")


def first_json_object(text: str, budget: int = SCAN_BUDGET) -> str | None:
    """The first balanced ``{...}`` in ``text`` (braces inside JSON strings are skipped).

    ``None`` when there is none, or when the braces that never close have cost ``budget``
    characters of scanning before it (see :data:`SCAN_BUDGET`).
    """
    start = text.find("{")
    while start != -1:
        depth = 0
        in_str = False
        escape = False
        if budget <= 0:
            return None
        for i in range(start, len(text)):
            ch = text[i]
            if in_str:
                if escape:
                    escape = False
                elif ch == "\\":
                    escape = True
                elif ch == '"':
                    in_str = False
            elif ch == '"':
                in_str = True
            elif ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
                if depth == 0:
                    return text[start : i + 1]
        budget -= len(text) - start  # this '{' never closed: its scan ran to the end
        start = text.find("{", start + 1)
    return None


_NUM = r"-?(?:0|[1-9]\d*)(?:\.\d+)?(?:[eE][-+]?\d+)?"


def salvage_truncated(text: str, answer_type: type) -> Any | None:
    """Rebuild an answer from a prefix cut off by ``max_tokens``, or ``None``.

    Only a flat answer whose numeric fields come first qualifies, and each number must be
    followed by a ``,`` or ``}`` (so ``"vy": 0.4`` cut inside ``0.45`` is not taken). String
    fields keep their default.

    >>> from samalm.llm.answers import ActorAnswer
    >>> salvage_truncated('{"vx": 0.5, "vy": 0.25, "reasoning": "the human is clo', ActorAnswer)
    ActorAnswer(vx=0.5, vy=0.25, reasoning='')
    >>> salvage_truncated('{"vx": 0.5, "vy": 0.2', ActorAnswer) is None
    True
    """
    fields = getattr(answer_type, "__struct_fields__", ())
    defaults = getattr(answer_type, "__struct_defaults__", ())
    required = fields[: len(fields) - len(defaults)]
    found: dict[str, float] = {}
    for name in required:
        m = re.search(rf'"{re.escape(name)}"\s*:\s*({_NUM})\s*[,}}]', text)
        if m is None:
            return None
        found[name] = float(m.group(1))
    try:
        value = msgspec.convert(found, answer_type)
    except msgspec.ValidationError:
        return None
    try:
        _check_finite(value)
    except LLMParseError:
        return None
    return value


# --- private helpers ---------------------------------------------------------------------------


def _decode(text: str, answer_type: type) -> Any:
    try:
        value = msgspec.json.decode(text, type=answer_type)
    except msgspec.ValidationError as exc:
        raise LLMParseError(f"answer does not match the schema: {_short(exc)}") from None
    except msgspec.DecodeError as exc:
        raise LLMParseError(f"answer is not valid JSON: {_short(exc)}") from None
    _check_finite(value)
    return value


def _check_finite(value: Any) -> None:
    for x in _floats(value):
        if not math.isfinite(x):
            raise LLMParseError("answer holds a non-finite number")


def _floats(value: Any):
    if isinstance(value, float):
        yield value
    elif isinstance(value, msgspec.Struct):
        for f in value.__struct_fields__:
            yield from _floats(getattr(value, f))
    elif isinstance(value, list | tuple):
        for v in value:
            yield from _floats(v)


def _short(exc: Exception) -> str:
    return " ".join(str(exc).split())[:160]
