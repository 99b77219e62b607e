"""The OpenAI chat completions API as samalm speaks it (pure; no HTTP here).

Where a route of a base URL is, the ``response_format`` field of each structured-output
dialect, and the shapes of the responses samalm reads (decoded with msgspec, which ignores
every field it does not name). :mod:`samalm.llm.client` sends and reads them; the endpoint
check uses :func:`endpoint_url` without importing httpx.
"""

from __future__ import annotations

import functools
from typing import Any, Literal
from urllib.parse import urlsplit, urlunsplit

import msgspec

from samalm.llm.answers import answer_schema, schema_name

__all__ = [
    "ChatResponse",
    "ConcreteDialect",
    "ModelList",
    "Usage",
    "encoded_response_format",
    "endpoint_url",
    "response_format",
]

ConcreteDialect = Literal["json_schema", "json_object", "none"]


def endpoint_url(base_url: str, route: str = "chat/completions") -> str:
    """The URL of ``route`` (``chat/completions``, ``models``) of an OpenAI-compatible base URL.

    As in the OpenAI SDK, the route goes after the base URL's path, whatever that path is
    (``.../v1``; Gemini's ``.../v1beta/openai``). A URL with no path gets ``/v1`` first, the
    convention of llama.cpp, vLLM and Ollama, so that ``http://gpu-box:8000`` works too. A
    query string (``?api-version=``) stays at the end.

    >>> endpoint_url("http://127.0.0.1:8080")
    'http://127.0.0.1:8080/v1/chat/completions'
    >>> endpoint_url("https://api.example.com/v1/", "models")
    'https://api.example.com/v1/models'
    >>> endpoint_url("https://generativelanguage.googleapis.com/v1beta/openai/")
    'https://generativelanguage.googleapis.com/v1beta/openai/chat/completions'
    >>> endpoint_url("https://r.openai.azure.com/openai/v1?api-version=preview")
    'https://r.openai.azure.com/openai/v1/chat/completions?api-version=preview'
    """
    parts = urlsplit(base_url)
    path = parts.path.rstrip("/") or "/v1"
    return urlunsplit((parts.scheme, parts.netloc, f"{path}/{route}", parts.query, ""))


def response_format(dialect: ConcreteDialect, answer_type: type,
                    lengths: bool = True) -> dict[str, Any] | None:
    """The ``response_format`` request field of ``dialect`` for ``answer_type``; without the
    schema's length limits where ``lengths`` is false (a strict mode that refuses them)."""
    if dialect == "none":
        return None
    schema = answer_schema(answer_type)
    if not lengths:
        schema = _without_lengths(schema)
    if dialect == "json_object":
        return {"type": "json_object", "schema": schema}
    return {
        "type": "json_schema",
        "json_schema": {"name": schema_name(answer_type), "schema": schema, "strict": True},
    }


def _without_lengths(node: Any) -> Any:
    """A copy of a JSON schema without ``maxLength``/``minLength`` anywhere (pure).

    >>> _without_lengths({"properties": {"r": {"type": "string", "maxLength": 9}}})
    {'properties': {'r': {'type': 'string'}}}
    """
    if isinstance(node, dict):
        return {k: _without_lengths(v) for k, v in node.items()
                if k not in ("maxLength", "minLength")}
    if isinstance(node, list):
        return [_without_lengths(v) for v in node]
    return node


@functools.lru_cache(maxsize=64)
def encoded_response_format(dialect: ConcreteDialect, answer_type: type,
                             lengths: bool = True) -> msgspec.Raw | None:
    # The schema is the same in every call; building and encoding it each time was ~10 % of
    # the client's CPU per call (copying the schema dict, then encoding it).
    rf = response_format(dialect, answer_type, lengths)
    return None if rf is None else msgspec.Raw(msgspec.json.encode(rf))


class Message(msgspec.Struct):
    content: str | None = None
    role: str = "assistant"


class Choice(msgspec.Struct):
    message: Message
    finish_reason: str | None = None


class Details(msgspec.Struct):
    reasoning_tokens: int = 0


class Usage(msgspec.Struct):
    prompt_tokens: int = 0
    completion_tokens: int = 0
    completion_tokens_details: Details | None = None


class ChatResponse(msgspec.Struct):
    choices: list[Choice]
    usage: Usage | None = None


class Model(msgspec.Struct):
    id: str


class ModelList(msgspec.Struct):
    data: list[Model]
