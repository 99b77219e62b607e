"""TEST DOUBLE: a fake OpenAI-compatible chat server for tests and benchmarks only.

``samalm llm fake --port P --latency S [--fault KIND] [--dialect D]`` serves ``GET /v1/models``
and ``POST /v1/chat/completions`` over plain asyncio streams (HTTP/1.1, keep-alive, any number
of concurrent requests) with a deterministic answer policy. It is never the default of any
user-facing command; its answers are rules, not a model.

Answer policy (read from the *last* user turn, so few-shot turns do not leak in):

* actor: the first velocity found, in this order, of the local critic's ``try [vx, vy]``
  (re-query feedback), "safer velocity", "goal velocity"; else straight from the ``me`` line's
  ``p(x,y)`` to its ``g(x,y)`` at the parsed "preferred speed"; else (0, 0);
* critic: the Eq. 5 checklist applied to the distances listed in the prompt;
* hybrid reason: a fixed sentence naming the score;
* centralized: the actor policy per ``Robot <id> —`` block.

Faults (``--fault``, or per request with the ``X-Fake-Fault`` header, or a queue set with
``POST /fake/script {"faults": [...]}`` consumed one per chat request; ``"replace": true``
drops what was queued before):

==============  ===================================================================
none            a valid answer
http500         HTTP 500 with an error body
http429         HTTP 429 (rate limited)
ratelimit       HTTP 429 with ``Retry-After`` and ``retry-after-ms`` (``--retry-after-s``,
                default 0.3), as OpenAI's rate limits answer
http401         HTTP 401 (bad key)
badbody         HTTP 200 whose body is not JSON
garbage         content is prose without any JSON
prose           the valid JSON wrapped in prose
truncated       content cut inside the numbers, ``finish_reason="length"``
cutoff          content cut inside the reasoning, ``finish_reason="length"``
nan             ``"vx": NaN``
inf             ``"vx": 1e999``
wrongtype       ``"vx": "fast"``
huge            a valid answer with speeds of 1e6 m/s (to be clamped)
bigbody         a 2 MB answer; as ``--fault``, a 2 MB model list too
slow            sleeps ``--slow-s`` (default 30 s) before answering
drop            closes the connection without answering
cookie          a valid answer that sets a cookie, as a load balancer's sticky session does
==============  ===================================================================

``--dialect json_object`` mimics llama-cpp-python's server: a ``json_schema`` response format
gets HTTP 500 naming ``response_format``. ``--dialect json_schema`` mimics a server that
refuses ``json_object`` (HTTP 400). ``any`` (default) takes both. ``--api-key-env VAR``
answers 401 to chat and model-list requests unless they carry ``Authorization: Bearer $VAR``.
``GET /fake/stats`` returns counters, the last chat request body, its ``Cookie`` header and
its Authorization scheme (with a Basic one's user name, never a password or key).

``POST /lat/<seconds>/v1/chat/completions`` answers after ``<seconds>`` instead of
``--latency`` (0 to 600): a client whose base URL is ``http://HOST:PORT/lat/0.3/v1`` is a robot
with an LLM of its own speed, so one fake serves a team of heterogeneous LLMs
(``samalm bench step --latencies``). Any other ``<seconds>`` is a 404. ``--base-path P``
serves the API at ``P/models`` and ``P/chat/completions`` instead of under ``/v1`` (Gemini's
OpenAI endpoint is at ``/v1beta/openai``), and nothing under ``/v1``.

``--params reasoning`` mimics OpenAI's reasoning models (the o-series, GPT-5): a request with
``max_tokens``, or with a ``temperature`` other than 1, gets HTTP 400 with the error body
OpenAI's API sends (``unsupported_parameter`` / ``unsupported_value``);
``max_completion_tokens`` is the limit it takes. ``--reasoning-tokens N`` makes each answer
spend N reasoning tokens first, counted in ``usage.completion_tokens_details`` as OpenAI
does: a limit of N or less gets no text, ``finish_reason="length"``. ``--params
strict_schema`` refuses a strict ``json_schema`` whose properties carry ``maxLength`` or
``minLength`` (HTTP 400 naming ``response_format``), as a strict mode without them does.

``--slots K`` serves at most K chat requests at once, the rest waiting in arrival order, as
a server with K sequences in its batch does (llama.cpp's ``--parallel``, vLLM's
``--max-num-seqs``): one LLM server shared by a team whose calls then come in waves. A
request's latency counts from the moment it gets a slot. 0 (default): no limit.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import math
import os
import re
import sys
from collections import deque
from typing import Any

import msgspec

__all__ = ["FAULTS", "FakeLLMServer", "answer_for", "main_async"]

FAULTS = (
    "none", "http500", "http429", "http401", "badbody", "garbage", "prose", "truncated",
    "cutoff", "nan", "inf", "wrongtype", "huge", "bigbody", "slow", "drop", "cookie",
    "ratelimit",
)
FAKE_DIALECTS = ("any", "json_schema", "json_object")
FAKE_PARAMS = ("any", "reasoning", "strict_schema")


def _strict_schema_refusal(req: dict[str, Any]) -> dict[str, Any] | None:
    """The HTTP 400 of a strict structured-output mode that refuses length keywords.

    Worded as OpenAI's strict mode words a keyword it does not take (the form that public
    threads quote for ``minLength``/``maxLength``; not checked against the API here).

    >>> _strict_schema_refusal({"response_format": {"type": "json_schema", "json_schema": {
    ...     "name": "a", "strict": True, "schema": {"properties": {"reasoning": {
    ...     "type": "string", "maxLength": 120}}}}}})["error"]["message"].split(": ", 1)
    ["Invalid schema for response_format 'a'", "In context=('properties', 'reasoning'), \
'maxLength' is not permitted."]
    >>> _strict_schema_refusal({"response_format": {"type": "json_object"}}) is None
    True
    """
    rf = req.get("response_format")
    spec = rf.get("json_schema") if isinstance(rf, dict) else None
    if not isinstance(spec, dict) or not spec.get("strict"):
        return None
    props = (spec.get("schema") or {}).get("properties") or {}
    for name, prop in props.items():
        for keyword in ("maxLength", "minLength"):
            if isinstance(prop, dict) and keyword in prop:
                return {"error": {
                    "message": f"Invalid schema for response_format '{spec.get('name')}': In "
                               f"context=('properties', '{name}'), '{keyword}' is not "
                               "permitted.",
                    "type": "invalid_request_error", "param": "response_format",
                    "code": None}}
    return None


def _reasoning_refusal(req: dict[str, Any]) -> dict[str, Any] | None:
    """OpenAI's HTTP 400 body for a reasoning model's call that sends what it refuses.

    >>> _reasoning_refusal({"max_completion_tokens": 96, "temperature": 1}) is None
    True
    >>> _reasoning_refusal({"max_tokens": 96})["error"]["code"]
    'unsupported_parameter'
    """
    if "max_tokens" in req:
        return {"error": {"message": "Unsupported parameter: 'max_tokens' is not supported with "
                          "this model. Use 'max_completion_tokens' instead.",
                          "type": "invalid_request_error", "param": "max_tokens",
                          "code": "unsupported_parameter"}}
    temperature = req.get("temperature", 1)
    if temperature != 1:
        return {"error": {"message": f"Unsupported value: 'temperature' does not support "
                          f"{temperature} with this model. Only the default (1) value is "
                          "supported.", "type": "invalid_request_error",
                          "param": "temperature", "code": "unsupported_value"}}
    return None
MODEL_ID = "samalm-fake"
_MAX_BODY = 4_000_000
_KEEP_FORMATS = 256

_NUM = r"(-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?)"
_PAIR = rf"[\(\[]\s*{_NUM}\s*,\s*{_NUM}\s*[\)\]]"
# Velocity mentions, strongest first: the critics' suggestion for this robot and the local
# critic's "try [vx, vy]" (re-query feedback),
# the world model's "safer velocity", then its "goal velocity" (older wordings accepted).
_HINTS = (r"critics' suggested velocity for you", r"local critic:[^\n]*?\btry",
          r"passing velocity", r"safer velocity",
          r"suggested velocity", r"goal velocity", r"heading velocity")


# --- the answer policy (pure) ---------------------------------------------------------------------


def actor_velocity(text: str) -> tuple[float, float, str]:
    """The fake actor's answer for one observation text: (vx, vy, why)."""
    low = text.lower()
    for hint in _HINTS:
        found = list(re.finditer(hint + r"[^\(\[\n]*" + _PAIR, low))
        if found:  # the last mention wins (feedback comes after the observation)
            m = found[-1]
            name = "critic's suggestion" if "try" in hint or "critics'" in hint else hint
            return float(m.group(1)), float(m.group(2)), f"copied the {name}"
    # faithful world-model text: "me robot-0 mobile p(x,y) v(x,y) g(x,y) ..."
    me_line = re.search(r"\bme robot-[^\n]*", low)
    scope = me_line.group(0) if me_line else low
    pos = re.search(r"\bp" + _PAIR, scope) or re.search(r"position[^\(\[\n]*" + _PAIR, low)
    goal = re.search(r"\bg" + _PAIR, scope) or re.search(r"goal[^\(\[\n\d-]*" + _PAIR, low)
    speed = re.search(r"preferred speed\s*:?\s*" + _NUM, low)
    if pos and goal:
        dx = float(goal.group(1)) - float(pos.group(1))
        dy = float(goal.group(2)) - float(pos.group(2))
        d = math.hypot(dx, dy)
        v = float(speed.group(1)) if speed else 1.0
        if d > 1e-9:
            return round(dx / d * v, 3), round(dy / d * v, 3), "straight to the goal"
    return 0.0, 0.0, "no usable observation"


def critic_score(text: str) -> tuple[float, str]:
    """The Eq. 5 checklist over the distances the critic prompt lists."""
    low = text.lower()
    n_th_m = re.search(r"n_th = (\d+)", low)
    n_th = int(n_th_m.group(1)) if n_th_m else 3
    pen = 0.0
    n_k = 0
    for m in re.finditer(
        rf"distance now {_NUM} m, at t\+1 {_NUM} m, at t\+k {_NUM} m; dis_s {_NUM} m, "
        rf"dis_c \+ 0\.1 = {_NUM} m", low
    ):
        d0, d1, dk, s, c = (float(g) for g in m.groups())
        pen += 5.0 * (d0 < s) + 5.0 * (d1 < s) + 10.0 * (d0 < c) + 10.0 * (d1 < c)
        n_k += dk < s
    pen += 5.0 * max(0, n_k - n_th)
    return 100.0 - pen, f"fake checklist: penalty {pen:g}"


def answer_for(kind: str, messages: list[dict[str, Any]]) -> dict[str, Any]:
    """The deterministic answer object of ``kind`` (actor, critic, reason, central)."""
    users = [m for m in messages if isinstance(m, dict) and m.get("role") == "user"]
    last = str(users[-1].get("content", "")) if users else ""
    if kind == "critic":
        score, reason = critic_score(last)
        return {"score": score, "reason": reason}
    if kind == "reason":
        score = re.search(r"score is " + _NUM, last)
        return {"reason": f"fake reason for score {score.group(1) if score else '?'}"}
    if kind == "central":
        actions = []
        for m in re.finditer(r"(?ms)^Robot (\d+) — (.*?)(?=^Robot \d+ — |\Z)", last):
            vx, vy, _ = actor_velocity(m.group(2))
            actions.append({"id": int(m.group(1)), "vx": vx, "vy": vy})
        return {"actions": actions, "reasoning": "fake: each robot follows its hint"}
    vx, vy, why = actor_velocity(last)
    return {"vx": vx, "vy": vy, "reasoning": f"fake: {why}"}


def answer_kind(body: dict[str, Any]) -> str:
    """Which answer the request wants, from its schema (or its system prompt without one)."""
    rf = body.get("response_format") or {}
    schema = rf.get("schema") or (rf.get("json_schema") or {}).get("schema") or {}
    props = set((schema.get("properties") or {}).keys())
    if not props:
        system = " ".join(str(m.get("content", "")) for m in body.get("messages", [])
                          if isinstance(m, dict) and m.get("role") == "system")
        if '"actions"' in system:
            return "central"
        if '"score"' in system:
            return "critic"
        if '{"reason"' in system:
            return "reason"
        return "actor"
    if "actions" in props:
        return "central"
    if "score" in props:
        return "critic"
    if props == {"reason"}:
        return "reason"
    return "actor"


def faulty_content(fault: str, answer: dict[str, Any]) -> tuple[str, str]:
    """(content, finish_reason) for a content-level fault."""
    good = msgspec.json.encode(answer).decode()
    if fault == "garbage":
        return "I think the robot should probably move forward carefully.", "stop"
    if fault == "prose":
        return f"Sure! Here is the velocity: {good} Hope this helps.", "stop"
    if fault == "truncated":
        return good[: good.index(",") - 1] if "," in good else good[:3], "length"
    if fault == "cutoff":
        full = msgspec.json.encode({**answer, "reasoning": "the nearest human is close so "
                                    "I keep going carefully and slowly"}).decode()
        return full[: full.index("reasoning") + 30], "length"
    if fault == "nan":
        return re.sub(r'"(vx|score)":\s*[^,}]+', r'"\1": NaN', good, count=1), "stop"
    if fault == "inf":
        return re.sub(r'"(vx|score)":\s*[^,}]+', r'"\1": 1e999', good, count=1), "stop"
    if fault == "wrongtype":
        return re.sub(r'"(vx|score)":\s*[^,}]+', r'"\1": "fast"', good, count=1), "stop"
    if fault == "huge":
        big = dict(answer)
        if "vx" in big:
            big["vx"], big["vy"] = 1.0e6, -1.0e6
        if "score" in big:
            big["score"] = 1.0e6
        return msgspec.json.encode(big).decode(), "stop"
    if fault == "bigbody":
        return "x" * 2_000_000, "stop"
    return good, "stop"


# --- the server ---------------------------------------------------------------------------------


def path_latency(path: str, chat: str = "/v1/chat/completions") -> float | None:
    """The answer latency a ``/lat/<seconds>/v1/chat/completions`` path asks for (pure).

    >>> path_latency("/lat/0.25/v1/chat/completions")
    0.25
    >>> [path_latency(p) for p in ("/lat/-1/v1/chat/completions", "/lat/nan/v1/chat/completions",
    ...                            "/lat/1e9/v1/chat/completions", "/lat//v1/chat/completions")]
    [None, None, None, None]
    """
    text = path.removeprefix("/lat/").removesuffix(chat)
    try:
        seconds = float(text)
    except ValueError:
        return None
    return seconds if 0.0 <= seconds <= 600.0 else None  # NaN fails both comparisons


class FakeStats(msgspec.Struct):
    requests: int = 0
    chat_requests: int = 0
    aborted: int = 0  # clients that went away while their answer was pending
    in_flight: int = 0  # answers being waited for, in slots
    max_in_flight: int = 0
    waiting: int = 0  # requests waiting for a slot (--slots)
    max_waiting: int = 0
    faults: dict[str, int] = msgspec.field(default_factory=dict)
    # The response_format types of at least the last _KEEP_FORMATS chat requests, oldest
    # first; bounded, since a benchmark sends ~10^5 requests to one server and every
    # /fake/stats answer carries the list.
    response_formats: list[str] = msgspec.field(default_factory=list)
    last_request: dict[str, Any] | None = None
    last_cookie: str | None = None  # the Cookie header of the last chat request
    last_auth_scheme: str | None = None  # "Basic" or "Bearer" of its Authorization header
    last_basic_user: str | None = None  # the user name of a Basic one (never the password)
    param_refusals: int = 0  # HTTP 400s of --params reasoning / strict_schema


class _Script(msgspec.Struct, forbid_unknown_fields=True):
    faults: list[str]
    replace: bool = False


class FakeLLMServer:
    """The TEST DOUBLE server; ``await start()`` then ``port``; ``close()`` to stop."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = 0, latency: float = 0.0,
                 fault: str = "none", dialect: str = "any", slow_s: float = 30.0,
                 api_key: str | None = None, slots: int = 0, params: str = "any",
                 reasoning_tokens: int = 0, retry_after_s: float = 0.3,
                 base_path: str = "/v1") -> None:
        if not base_path.startswith("/"):
            raise ValueError(f"base_path: must start with '/', got {base_path!r}")
        # Gemini's OpenAI endpoint lives at /v1beta/openai: a test can serve there too.
        self.base_path = base_path.rstrip("/")
        self._chat_path = f"{self.base_path}/chat/completions"
        if params not in FAKE_PARAMS:
            raise ValueError(f"unknown params {params!r}; expected one of {FAKE_PARAMS}")
        if reasoning_tokens < 0:
            raise ValueError(f"reasoning_tokens: must be >= 0, got {reasoning_tokens}")
        self.params, self.reasoning_tokens = params, reasoning_tokens
        self.retry_after_s = retry_after_s
        if slots < 0:
            raise ValueError(f"slots: must be >= 0 (0: no limit), got {slots}")
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; expected one of {', '.join(FAULTS)}")
        if dialect not in FAKE_DIALECTS:
            raise ValueError(f"unknown dialect {dialect!r}; expected one of {FAKE_DIALECTS}")
        self.host, self.port = host, port
        self.latency, self.fault, self.dialect, self.slow_s = latency, fault, dialect, slow_s
        self._api_key = api_key
        self.slots = slots
        # asyncio.Semaphore wakes its waiters in the order they came: a FIFO queue.
        self._slots = asyncio.Semaphore(slots) if slots else None
        self.stats = FakeStats()
        self.script: deque[str] = deque()
        self._server: asyncio.Server | None = None

    async def start(self) -> int:
        self._server = await asyncio.start_server(self._handle, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await self._server.wait_closed()

    # --- connection handling ---------------------------------------------------------------

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                req = await _read_request(reader)
                if req is None:
                    return
                method, path, headers, body = req
                self.stats.requests += 1
                keep = await self._dispatch(method, path, headers, body, reader, writer)
                if not keep:
                    return
        except (ConnectionError, asyncio.IncompleteReadError, ValueError):
            return
        except asyncio.CancelledError:
            # The server is closing with this keep-alive connection idle: end quietly.
            # (Re-raised, asyncio's stream callback prints a traceback per connection.)
            return
        finally:
            with contextlib.suppress(Exception):
                writer.close()

    async def _dispatch(self, method: str, path: str, headers: dict[str, str], body: bytes,
                        reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> bool:
        path = path.split("?", 1)[0].rstrip("/")
        if method == "GET" and path == f"{self.base_path}/models":
            if not self._authorized(headers):  # as OpenAI's: the model list needs the key too
                return await _respond(writer, 401, {"error": {"message": "invalid api key"}})
            data = {"object": "list", "data": [
                {"id": MODEL_ID, "object": "model", "owned_by": "samalm-fake"}]}
            if self.fault == "bigbody":  # a valid model list of 2 MB: the client's cap decides
                data["data"] += [{"id": f"pad-{i:06d}", "object": "model", "owned_by": "x" * 40}
                                 for i in range(25_000)]
            return await _respond(writer, 200, data)
        if method == "GET" and path == "/fake/stats":
            return await _respond(writer, 200, {**msgspec.to_builtins(self.stats),
                                                "queued": len(self.script)})
        if method == "POST" and path == "/fake/script":
            try:
                script = msgspec.json.decode(body, type=_Script)
            except msgspec.MsgspecError:
                return await _respond(writer, 400, {"error": {
                    "message": "expected {faults: [...], replace: bool}"}})
            bad = [f for f in script.faults if f not in FAULTS]
            if bad:
                return await _respond(writer, 400, {"error": {"message": f"unknown {bad}"}})
            if script.replace:
                self.script.clear()
            self.script.extend(script.faults)
            return await _respond(writer, 200, {"queued": len(self.script)})
        if method == "POST" and path == self._chat_path:
            return await self._chat(headers, body, reader, writer, self.latency)
        if method == "POST" and path.startswith("/lat/") and path.endswith(self._chat_path):
            latency = path_latency(path, self._chat_path)
            if latency is not None:
                return await self._chat(headers, body, reader, writer, latency)
        return await _respond(writer, 404, {"error": {"message": f"no route {method} {path}"}})

    def _note_auth(self, value: str | None) -> None:
        scheme, _, token = (value or "").partition(" ")
        self.stats.last_auth_scheme = scheme or None
        self.stats.last_basic_user = None
        if scheme == "Basic":
            with contextlib.suppress(ValueError):
                self.stats.last_basic_user = base64.b64decode(token).decode().partition(":")[0]

    def _authorized(self, headers: dict[str, str]) -> bool:
        return self._api_key is None or headers.get("authorization") == f"Bearer {self._api_key}"

    async def _chat(self, headers: dict[str, str], body: bytes, reader: asyncio.StreamReader,
                    writer: asyncio.StreamWriter, latency: float) -> bool:
        self.stats.chat_requests += 1
        if not self._authorized(headers):
            return await _respond(writer, 401, {"error": {"message": "invalid api key"}})
        try:
            req = msgspec.json.decode(body)
            if not isinstance(req, dict) or not isinstance(req.get("messages"), list):
                raise ValueError
        except (msgspec.MsgspecError, ValueError):
            return await _respond(writer, 400, {"error": {"message": "body is not a chat request"}})
        self.stats.last_request = req
        self.stats.last_cookie = headers.get("cookie")
        self._note_auth(headers.get("authorization"))
        rf = req.get("response_format")
        rf_type = rf.get("type", "?") if isinstance(rf, dict) else "none"
        self.stats.response_formats.append(rf_type)
        if len(self.stats.response_formats) > 2 * _KEEP_FORMATS:
            del self.stats.response_formats[:-_KEEP_FORMATS]
        if self.dialect == "json_object" and rf_type == "json_schema":
            # llama-cpp-python's pydantic error, abridged.
            return await _respond(writer, 500, {"error": {"message": (
                "1 validation error: ('body', 'response_format', 'type') Input should be "
                "'text' or 'json_object'"), "type": "internal_server_error"}})
        if self.dialect == "json_schema" and rf_type == "json_object":
            return await _respond(writer, 400, {"error": {"message": (
                "Invalid value for 'response_format.type': use 'json_schema'")}})
        refusal = (_reasoning_refusal(req) if self.params == "reasoning" else
                   _strict_schema_refusal(req) if self.params == "strict_schema" else None)
        if refusal is not None:
            self.stats.param_refusals += 1
            return await _respond(writer, 400, refusal)
        fault = headers.get("x-fake-fault") or (self.script.popleft() if self.script
                                                  else self.fault)
        if fault not in FAULTS:
            fault = "none"
        self.stats.faults[fault] = self.stats.faults.get(fault, 0) + 1
        wait = self.slow_s if fault == "slow" else latency
        if self._slots is None:
            if not await self._answer_wait(reader, wait):
                return False
        else:
            # Counted only when it must wait: an acquire with a slot free returns at once.
            queued = self._slots.locked()
            if queued:
                self.stats.waiting += 1
                self.stats.max_waiting = max(self.stats.max_waiting, self.stats.waiting)
            try:
                await self._slots.acquire()
            finally:
                if queued:
                    self.stats.waiting -= 1
            try:
                if not await self._answer_wait(reader, wait):
                    return False
            finally:
                self._slots.release()
        if fault == "drop":
            return False
        if fault in ("http500", "http429", "http401"):
            code = int(fault[4:])
            return await _respond(writer, code, {"error": {"message": f"fake {fault}"}})
        if fault == "ratelimit":
            wait = self.retry_after_s
            return await _respond(writer, 429, {"error": {
                "message": "Rate limit reached for requests (fake)", "type": "requests",
                "code": "rate_limit_exceeded"}},
                f"Retry-After: {max(1, round(wait))}\r\nretry-after-ms: {round(wait * 1000)}\r\n")
        if fault == "badbody":
            return await _respond_raw(writer, 200, b"<html>fake bad gateway</html>", "text/html")
        answer = answer_for(answer_kind(req), req["messages"])
        content, finish = faulty_content(fault, answer)
        extra = "Set-Cookie: samalm-fake-replica=r1; Path=/\r\n" if fault == "cookie" else ""
        prompt_chars = sum(len(str(m.get("content", ""))) for m in req["messages"]
                           if isinstance(m, dict))
        completion = max(1, len(content) // 4)
        usage: dict[str, Any] = {"prompt_tokens": max(1, prompt_chars // 4)}
        if self.reasoning_tokens:
            limit = req.get("max_completion_tokens", req.get("max_tokens"))
            spent = self.reasoning_tokens
            if isinstance(limit, int) and limit <= spent:  # the limit ran out while reasoning
                content, finish, completion, spent = "", "length", 0, limit
            usage["completion_tokens_details"] = {"reasoning_tokens": spent}
            completion += spent
        usage["completion_tokens"] = completion
        usage["total_tokens"] = usage["prompt_tokens"] + completion
        return await _respond(writer, 200, {
            "id": f"fake-{self.stats.chat_requests}", "object": "chat.completion",
            "model": str(req.get("model", MODEL_ID)),
            "choices": [{"index": 0, "message": {"role": "assistant", "content": content},
                         "finish_reason": finish}],
            "usage": usage,
        }, extra)


    async def _answer_wait(self, reader: asyncio.StreamReader, wait: float) -> bool:
        """The answer's latency, counted in flight; False if the client went away."""
        self.stats.in_flight += 1
        self.stats.max_in_flight = max(self.stats.max_in_flight, self.stats.in_flight)
        try:
            if wait > 0 and not await _sleep_unless_gone(reader, wait):
                self.stats.aborted += 1
                return False
        finally:
            self.stats.in_flight -= 1
        return True


async def _read_request(reader: asyncio.StreamReader
                        ) -> tuple[str, str, dict[str, str], bytes] | None:
    try:
        head = await reader.readuntil(b"\r\n\r\n")
    except asyncio.IncompleteReadError:
        return None
    except asyncio.LimitOverrunError:
        raise ValueError("header too large") from None
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) < 2:
        raise ValueError("bad request line")
    headers: dict[str, str] = {}
    for line in lines[1:]:
        if ":" in line:
            k, v = line.split(":", 1)
            headers[k.strip().lower()] = v.strip()
    n = int(headers.get("content-length", "0") or 0)
    if n < 0 or n > _MAX_BODY:
        raise ValueError("bad content-length")
    body = await reader.readexactly(n) if n else b""
    return parts[0].upper(), parts[1], headers, body


async def _sleep_unless_gone(reader: asyncio.StreamReader, seconds: float) -> bool:
    """Sleep; False as soon as the client closes its side (a cancelled request).

    The read itself is the sleep, bounded by a timeout. The earlier form (a task for the
    read, ``asyncio.wait`` on it, then cancelling and awaiting the task) cost 25-50 us more
    CPU per request, ~15 % of the fake's work for a chat call (``bench/fake_server_cpu.py``),
    and the fake shares the cores with the framework in every benchmark figure.
    """
    try:
        async with asyncio.timeout(seconds):
            data = await reader.read(1)
    except TimeoutError:
        return True
    return data != b""


async def _respond(writer: asyncio.StreamWriter, status: int, obj: Any, extra: str = "") -> bool:
    return await _respond_raw(writer, status, msgspec.json.encode(obj), "application/json", extra)


_REASONS = {200: "OK", 400: "Bad Request", 401: "Unauthorized", 404: "Not Found",
            429: "Too Many Requests", 500: "Internal Server Error"}


async def _respond_raw(writer: asyncio.StreamWriter, status: int, payload: bytes,
                       ctype: str, extra: str = "") -> bool:
    head = (f"HTTP/1.1 {status} {_REASONS.get(status, 'Status')}\r\n"
            f"Content-Type: {ctype}\r\nContent-Length: {len(payload)}\r\n{extra}"
            "Server: samalm-fake-llm\r\nConnection: keep-alive\r\n\r\n").encode()
    writer.write(head + payload)
    await writer.drain()
    return True


async def main_async(*, host: str, port: int, latency: float, fault: str, dialect: str,
                     slow_s: float, api_key_env: str | None, slots: int = 0,
                     params: str = "any", reasoning_tokens: int = 0,
                     retry_after_s: float = 0.3, base_path: str = "/v1") -> int:
    from samalm.runtime.procs import install_stop_signals

    api_key = os.environ.get(api_key_env, "") if api_key_env else None
    server = FakeLLMServer(host=host, port=port, latency=latency, fault=fault, dialect=dialect,
                           slow_s=slow_s, api_key=api_key, slots=slots, params=params,
                           reasoning_tokens=reasoning_tokens, retry_after_s=retry_after_s,
                           base_path=base_path)
    bound = await server.start()
    # The test helper reads this line to learn the port (the server may bind port 0).
    print(f"samalm-fake-llm (TEST DOUBLE) listening on http://{host}:{bound}", flush=True)
    stop = asyncio.Event()
    install_stop_signals(asyncio.get_running_loop(), stop)
    try:
        await stop.wait()
    finally:
        await server.close()
    print("samalm-fake-llm stopped", file=sys.stderr, flush=True)
    return 0
