"""Wall-clock stamps of an observation's way through the simulator and the robots.

Imported by every Python process that has this folder on ``PYTHONPATH`` (``site`` loads a
``sitecustomize`` module at start-up); it does nothing unless ``SAMALM_TIMELINE_DIR`` is set,
and then only in ``samalm sim`` and ``samalm robot`` processes, where it wraps a few methods to
note ``time.time()`` and writes the notes to ``$SAMALM_TIMELINE_DIR/<role>-<pid>.json`` at exit.
Used by ``bench/obs_timeline.py``; nothing in samalm imports it.

Stamps: ``publish`` (the simulator puts one robot's observation), ``rx`` (the observation's
sample reached the robot's zenoh callback thread), ``loop`` (the robot's event loop runs its
observation handler), ``world_text`` (the world model and its text are done), ``http_sent``
(the LLM request is handed to the HTTP client) and ``http_answered`` (its answer is read).
"""

from __future__ import annotations

import os
import sys

_DIR = os.environ.get("SAMALM_TIMELINE_DIR")
_ROLE = next((r for r in ("robot", "sim") if r in sys.argv[1:3]), None) if _DIR else None

if _ROLE is not None:
    import atexit
    import functools
    import json
    import time

    _notes: list[tuple[str, float]] = []

    def _note(what: str) -> None:
        _notes.append((what, time.time()))

    def _dump() -> None:
        path = os.path.join(_DIR, f"{_ROLE}-{os.getpid()}.json")
        with open(path + ".tmp", "w") as f:
            json.dump(_notes, f)
        os.replace(path + ".tmp", path)

    atexit.register(_dump)

    import samalm.runtime.transport as _transport

    _publish = _transport.Transport.publish
    _enqueue = _transport.Transport._enqueue

    def publish(self, key, payload):  # type: ignore[no-untyped-def]
        if "/sim/obs/" in key:
            _note("publish")
        return _publish(self, key, payload)

    def _enqueue_noted(self, fn, args):  # type: ignore[no-untyped-def]
        if getattr(fn, "__name__", "") == "_on_obs":
            _note("rx")
        return _enqueue(self, fn, args)

    _transport.Transport.publish = publish
    _transport.Transport._enqueue = _enqueue_noted

    if _ROLE == "robot":
        import samalm.llm.client as _client
        import samalm.runtime.agent as _agent
        import samalm.runtime.robot_node as _robot

        _on_obs = _robot.RobotNode._on_obs
        _world_text = _agent.RobotAgent.world_text
        _send_chat = _client.LLMClient._send_chat

        @functools.wraps(_on_obs)  # keeps the name that the rx stamp looks for
        def on_obs(self, key, payload):  # type: ignore[no-untyped-def]
            _note("loop")
            return _on_obs(self, key, payload)

        def world_text(self, obs, prev):  # type: ignore[no-untyped-def]
            out = _world_text(self, obs, prev)
            _note("world_text")
            return out

        async def send_chat(self, content, timeout):  # type: ignore[no-untyped-def]
            _note("http_sent")
            out = await _send_chat(self, content, timeout)
            _note("http_answered")
            return out

        _robot.RobotNode._on_obs = on_obs
        _agent.RobotAgent.world_text = world_text
        _client.LLMClient._send_chat = send_chat
