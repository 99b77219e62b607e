"""The centralized baseline: one LLM call sees every robot and answers every robot's velocity.

A robot missing from the answer, a duplicated id's later entries, and ids nobody asked for are
handled per robot: the missing robot gets the fallback (``error_kind="missing"``), the extras
are ignored. A failed call gives every robot the fallback. The call's token counts are split
evenly over the robots (the remainder goes to the lowest id) so that sums over robots are the
call's totals; ``latency_s`` is the call's latency for every robot.
"""

from __future__ import annotations

from collections.abc import Mapping

from samalm.deadline import Deadline
from samalm.errors import LLMError
from samalm.llm.actor import ActorResult
from samalm.llm.answers import REASONING_MAX, CentralAnswer
from samalm.llm.client import LLMClient
from samalm.llm.fallback import FALLBACKS, clamp_speed, fallback_velocity
from samalm.llm.prompts import central_messages
from samalm.state import Observation, Velocity

__all__ = ["CentralizedActor"]


class CentralizedActor:
    def __init__(self, client: LLMClient, *, few_shot: bool = True,
                 fallback: str = "safe_heading", max_tokens: int | None = None,
                 hints: bool | None = None) -> None:
        if fallback not in FALLBACKS:
            raise ValueError(f"unknown fallback {fallback!r}; expected one of {FALLBACKS}")
        self.client = client
        self.few_shot = few_shot
        self.fallback = fallback
        self.max_tokens = max_tokens
        self.hints = few_shot if hints is None else hints

    def _max_tokens(self, n: int) -> int:
        # ~20 tokens per {"id", "vx", "vy"} entry plus the reason.
        return self.max_tokens or max(self.client.cfg.max_tokens, 40 + 24 * n)

    async def propose_all(
        self,
        observations: Mapping[int, Observation],
        texts: Mapping[int, str],
        deadline: Deadline,
    ) -> dict[int, ActorResult]:
        ids = sorted(observations)
        messages = central_messages(observations, texts, few_shot=self.few_shot,
                                    hints=self.hints)
        try:
            done = await self.client.complete(messages, CentralAnswer, deadline,
                                              max_tokens=self._max_tokens(len(ids)))
        except LLMError as exc:
            return {
                rid: ActorResult(
                    action=fallback_velocity(self.fallback, observations[rid]), ok=False,
                    fallback_used=self.fallback, error_kind=exc.kind, error=str(exc),
                    messages=messages,
                )
                for rid in ids
            }
        answer: CentralAnswer = done.value
        by_id: dict[int, Velocity] = {}
        for cmd in answer.actions:
            by_id.setdefault(cmd.id, Velocity(cmd.vx, cmd.vy))
        n = max(1, len(ids))
        out: dict[int, ActorResult] = {}
        for i, rid in enumerate(ids):
            obs = observations[rid]
            share_p = done.prompt_tokens // n + (done.prompt_tokens % n if i == 0 else 0)
            share_c = done.completion_tokens // n + (done.completion_tokens % n if i == 0 else 0)
            common = dict(messages=messages, answer_text=done.text, prompt_tokens=share_p,
                          completion_tokens=share_c, latency_s=done.latency_s, how=done.how,
                          adapted=list(done.adapted))
            raw = by_id.get(rid)
            if raw is None:
                out[rid] = ActorResult(
                    action=fallback_velocity(self.fallback, obs), ok=False,
                    fallback_used=self.fallback, error_kind="missing",
                    error=f"robot {rid} missing from the answer", **common,
                )
                continue
            action, clamped = clamp_speed(raw.vx, raw.vy, obs.me.v_pref)
            out[rid] = ActorResult(action=action, reasoning=answer.reasoning[:REASONING_MAX],
                                   raw_action=raw, clamped=clamped, **common)
        return out
