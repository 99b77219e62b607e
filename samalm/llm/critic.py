"""LLM local critics Q_i implementing ``samalm.core.critics.LocalCritic``.

``mode="llm"``
    the paper's LLM critic: the Eq. 5 checklist E_c is in the prompt with the exact distances
    (now, t+1, t+k) it needs, and the model answers ``{score, reason}``. A score that is not a
    finite number <= 100, or a failed call, falls back to the rule score (counted in
    :attr:`LLMLocalCritic.stats`).
``mode="hybrid"``
    the exact rule score and penalties, with a reason the LLM writes from the rule findings
    (the rule reason when the call fails).

In both modes the rule critic runs first (it is cheap and exact): it is the fallback, and with
``suggest`` its "nearest passing velocity" is kept in ``suggested`` and named in the reason.
"""

from __future__ import annotations

from typing import Any

import msgspec

from samalm.core.critics import CriticResult, local_critic, validate_score
from samalm.deadline import Deadline
from samalm.errors import LLMError
from samalm.llm.answers import REASONING_MAX, CriticAnswer, ReasonAnswer
from samalm.llm.client import LLMClient
from samalm.llm.prompts import critic_messages, hybrid_reason_messages
from samalm.state import Observation, Velocity

__all__ = ["CriticStats", "LLMLocalCritic"]


class CriticStats(msgspec.Struct):
    calls: int = 0
    llm_used: int = 0  # the answer (score in llm mode, reason in hybrid mode) came from the LLM
    rule_fallbacks: int = 0
    invalid_scores: int = 0
    failures: dict[str, int] = msgspec.field(default_factory=dict)


class LLMLocalCritic:
    """Q_i over an LLM. ``params`` is a ``samalm.core.critics.CriticParams``."""

    def __init__(self, client: LLMClient, params: Any, *, mode: str = "llm",
                 suggest: bool = True) -> None:
        if mode not in ("llm", "hybrid"):
            raise ValueError(f"LLMLocalCritic mode must be 'llm' or 'hybrid', got {mode!r}")
        self.client = client
        self.params = params
        self.mode = mode
        self.suggest = suggest
        self.stats = CriticStats()
        self.last_trace: dict[str, Any] = {}  # the latest call, for the decision record

    async def score(self, obs: Observation, action: Velocity, deadline: Deadline
                    ) -> CriticResult:

        self.stats.calls += 1
        rule = local_critic(obs, action, self.params, suggest=self.suggest)
        act = (float(action.vx), float(action.vy))
        if self.mode == "llm":
            msgs = critic_messages(obs, act, k=int(getattr(self.params, "k", 4)),
                                   n_th=int(getattr(self.params, "n_th", 3)))
            answer_type: type = CriticAnswer
        else:
            msgs = hybrid_reason_messages(obs, act, rule.score, rule.reason)
            answer_type = ReasonAnswer
        self.last_trace = {"mode": self.mode, "messages": msgs, "rule_score": rule.score}
        try:
            done = await self.client.complete(msgs, answer_type, deadline)
        except LLMError as exc:
            self.stats.failures[exc.kind] = self.stats.failures.get(exc.kind, 0) + 1
            return self._fallback(rule, f"llm {exc.kind}")
        self.last_trace["answer_text"] = done.text
        if self.mode == "llm":
            ans: CriticAnswer = done.value
            try:
                score = validate_score(ans.score)  # finite and <= 100
            except ValueError as exc:
                self.stats.invalid_scores += 1
                return self._fallback(rule, f"invalid llm score: {exc}")
            self.stats.llm_used += 1
            self.last_trace["source"] = "llm"
            return CriticResult(score=score, reason=self._reason(ans.reason, rule),
                                penalties=[], suggested=rule.suggested)
        reason: ReasonAnswer = done.value
        self.stats.llm_used += 1
        self.last_trace["source"] = "llm"
        return CriticResult(score=rule.score, reason=self._reason(reason.reason, rule),
                            penalties=list(rule.penalties), suggested=rule.suggested)

    # --- private ---------------------------------------------------------------------------

    def _fallback(self, rule: CriticResult, why: str) -> CriticResult:
        self.stats.rule_fallbacks += 1
        self.last_trace["source"] = "rule"
        self.last_trace["fallback"] = why
        return rule

    def _reason(self, text: str, rule: CriticResult) -> str:
        text = " ".join(text.split())[:REASONING_MAX]
        s = rule.suggested
        if self.suggest and s is not None and "try [" not in text:
            # The rule critic's wording, which the actor prompt's examples and hints share.
            text = f"{text.rstrip('.')}; try [{s.vx:.2f}, {s.vy:.2f}]".lstrip("; ")
        return text
