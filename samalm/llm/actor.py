"""The LLM actor P_i (Eq. 2): observation text in, a velocity [vx, vy] within v_pref out.

:meth:`LLMActor.propose` never raises an :class:`~samalm.errors.LLMError`: when the call fails
or misses its deadline it returns the configured fallback (:mod:`samalm.llm.fallback`) with
``ok=False``, ``fallback_used`` and ``error_kind`` set, so the round controller can go on and
the trace says what happened. Cancellation propagates (and closes the HTTP request).
"""

from __future__ import annotations

from typing import Any

import msgspec

from samalm.deadline import Deadline
from samalm.errors import LLMError
from samalm.llm.answers import REASONING_MAX, ActorAnswer
from samalm.llm.client import LLMClient
from samalm.llm.fallback import FALLBACKS, clamp_speed, fallback_velocity
from samalm.llm.prompts import PROMPT_VERSION, actor_messages
from samalm.state import Observation, Velocity

__all__ = ["ActorResult", "LLMActor", "result_trace"]


class ActorResult(msgspec.Struct, kw_only=True):
    """One proposal, with everything the episode record keeps about the call.

    ``action`` is what the robot may execute (validated, clamped to v_pref, or the fallback);
    ``raw_action`` is the model's own numbers before clamping (None when it gave none);
    ``how`` is ``json``, ``extracted`` or ``salvaged`` (see :mod:`samalm.llm.parse`).
    """

    action: Velocity
    reasoning: str = ""
    ok: bool = True
    fallback_used: str | None = None
    error_kind: str | None = None
    error: str = ""
    messages: list[dict[str, str]] = []
    answer_text: str = ""
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    raw_action: Velocity | None = None
    clamped: bool = False
    how: str = ""
    prompt_version: str = PROMPT_VERSION
    # The changes the endpoint's refusals made to the call (llm.param_compat), e.g.
    # "no_temperature": the answer was sampled at the server's default, not greedily.
    adapted: list[str] = []


def result_trace(result: ActorResult, *, static_prompt: bool = False) -> dict[str, Any]:
    """A plain dict for ``EpisodeRecord.decisions``.

    With ``static_prompt=False`` the system turn and the few-shot turns (identical in every
    call of one prompt version) are left out and only the final user turn is kept.
    """
    out = msgspec.to_builtins(result)
    if not result.adapted:
        del out["adapted"]  # almost every call: the record keeps its keys as they were
    if not static_prompt and result.messages:
        out["messages"] = [result.messages[-1]]
    return out


class LLMActor:
    """One robot's actor over its :class:`LLMClient`."""

    def __init__(
        self,
        client: LLMClient,
        *,
        few_shot: bool = True,
        fallback: str = "safe_heading",
        max_tokens: int | None = None,
        hints: bool | None = None,
    ) -> None:
        if fallback not in FALLBACKS:
            raise ValueError(f"unknown fallback {fallback!r}; expected one of {FALLBACKS}")
        self.client = client
        self.few_shot = few_shot
        self.fallback = fallback
        self.max_tokens = max_tokens
        # T̄ carries the hint legend when the world model has hints: the enhanced profile, the
        # same switch as few_shot unless told otherwise.
        self.hints = few_shot if hints is None else hints

    async def propose(
        self,
        obs: Observation,
        world_text: str,
        feedback: Any | None,
        deadline: Deadline,
        *,
        last: Velocity | None = None,
    ) -> ActorResult:
        """Ask the LLM for A_i; ``feedback`` (D_i) has ``local_reason`` and ``global_reason``.

        ``last`` is the command to hold for the ``hold`` fallback (default: current velocity).
        """
        messages = actor_messages(obs, world_text, feedback, few_shot=self.few_shot,
                                  hints=self.hints)
        try:
            done = await self.client.complete(
                messages, ActorAnswer, deadline, max_tokens=self.max_tokens
            )
        except LLMError as exc:
            return ActorResult(
                action=fallback_velocity(self.fallback, obs, last),
                ok=False,
                fallback_used=self.fallback,
                error_kind=exc.kind,
                error=str(exc),
                messages=messages,
            )
        answer: ActorAnswer = done.value
        action, clamped = clamp_speed(answer.vx, answer.vy, obs.me.v_pref)
        return ActorResult(
            action=action,
            reasoning=answer.reasoning[:REASONING_MAX],
            messages=messages,
            answer_text=done.text,
            prompt_tokens=done.prompt_tokens,
            completion_tokens=done.completion_tokens,
            latency_s=done.latency_s,
            raw_action=Velocity(answer.vx, answer.vy),
            clamped=clamped,
            how=done.how,
            adapted=list(done.adapted),
        )
