"""One robot's own decision pieces, without any networking: world model, actor, local critic.

:class:`RobotAgent` turns an :class:`~samalm.state.Observation` (and, when re-queried, the
feedback D_i = [R_i, R̄]) into an :class:`~samalm.runtime.messages.Entry`: the proposal, its
local critique and what the episode record keeps about the calls. Methods:

* ``samalm``      LLM actor + local critic (rule / llm / hybrid)
* ``ablation``    LLM actor, no critic (the first proposal is executed)
* ``centralized`` no own actor: the entry carries the observation and world text, the leader
                  asks one LLM for everybody (:class:`LeaderPlanner`)
* ``orca`` / ``goal`` the non-LLM references of ``samalm.sim.policies``

:class:`LeaderPlanner` holds what only the leader uses: the global critic, the centralized
actor. Every robot builds one, since any robot may become the leader.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import msgspec

from samalm.config import Config
from samalm.deadline import Deadline
from samalm.runtime.messages import Entry
from samalm.state import Observation, Velocity

if TYPE_CHECKING:
    from samalm.core.critics import CriticParams

__all__ = ["LLM_METHODS", "LeaderPlanner", "RobotAgent", "entry_to_critic", "penalties_wire"]

LLM_METHODS = ("samalm", "ablation", "centralized")


def penalties_wire(penalties: list[Any]) -> list[Any]:
    return msgspec.to_builtins(penalties) if penalties else []


def entry_to_critic(entry: Entry) -> Any:
    """The entry's local critique as a core ``CriticResult`` (for the round controller)."""
    from samalm.core.critics import CriticResult, Penalty

    try:
        pens = msgspec.convert(entry.penalties, list[Penalty])
    except msgspec.ValidationError:
        pens = []
    return CriticResult(score=float(entry.score if entry.score is not None else 100.0),
                        reason=entry.reason, penalties=pens, suggested=entry.suggested)


class RobotAgent:
    """World model G_i, actor P_i and local critic Q_i of robot ``robot_id``."""

    def __init__(self, cfg: Config, robot_id: int, client: Any | None) -> None:
        self.cfg = cfg
        self.id = robot_id
        self.method = cfg.method
        self.client = client
        self.actor: Any = None
        self.critic: Any = None
        self.policy: Any = None
        self.prev_obs: Observation | None = None
        self.last_command: Velocity | None = None
        self._text_cache: tuple[int, str] | None = None
        from samalm.core.critics import CriticParams

        self.critic_params = CriticParams.from_config(cfg.critic, cfg.sim)
        if self.method == "orca":
            from samalm.sim.policies import OrcaRobotPolicy

            self.policy = OrcaRobotPolicy(cfg.sim)
        if self.method in ("samalm", "ablation"):
            from samalm.llm.actor import LLMActor

            self.actor = LLMActor(client, few_shot=cfg.few_shot, fallback=cfg.runtime.fallback)
        if self.method == "samalm":
            self.critic = _local_critic(cfg, client, self.critic_params)

    def fresh(self) -> RobotAgent:
        """The same robot with no memory of an earlier episode (same LLM client)."""
        return RobotAgent(self.cfg, self.id, self.client)

    def world_text(self, obs: Observation, prev: Observation | None) -> str:
        if self._text_cache is not None and self._text_cache[0] == obs.step:
            return self._text_cache[1]
        from samalm.core.world_model import build_world_model, render_text

        p = self.critic_params  # the hints judge by the critic's numbers (and share its work)
        text = render_text(build_world_model(
            obs, prev, hints=self.cfg.hints, k=p.k, n_th=p.n_th,
            velocity_samples=p.velocity_samples, margin=p.collision_margin))
        self._text_cache = (obs.step, text)
        return text

    async def propose(self, obs: Observation, prev: Observation | None, round_index: int,
                      feedback: Any | None, deadline: Deadline) -> Entry:
        """This robot's entry for one round (never raises for an LLM failure)."""
        t0, started = time.monotonic(), time.time()
        first = round_index == 0
        if self.method == "goal":
            from samalm.sim.policies import goal_policy

            return Entry(robot=self.id, round=round_index, obs=obs if first else None,
                         action=goal_policy(obs), meta={"policy": "goal"})
        if self.method == "orca":
            return Entry(robot=self.id, round=round_index, obs=obs if first else None,
                         action=self.policy.act(obs), meta={"policy": "orca"})
        text = self.world_text(obs, prev)
        if self.method == "centralized":
            return Entry(robot=self.id, round=round_index, obs=obs, text=text)
        from samalm.llm.actor import result_trace

        res = await self.actor.propose(obs, text, feedback, deadline, last=self.last_command)
        meta: dict[str, Any] = {"actor": result_trace(res)}
        score, reason, pens, suggested = None, "", [], None
        if self.critic is not None:
            crit = await self.critic.score(obs, res.action, deadline)
            score, reason = float(crit.score), crit.reason
            pens, suggested = penalties_wire(crit.penalties), crit.suggested
            extra = getattr(self.critic, "last_trace", None)
            if extra:
                meta["critic"] = extra
        meta["wall_s"] = round(time.monotonic() - t0, 4)
        meta["started_wall"] = started  # wall clock, like the chain's hops
        return Entry(robot=self.id, round=round_index, obs=obs if first else None,
                     text=text if first else "", action=res.action, score=score,
                     reason=reason, penalties=pens, suggested=suggested, meta=meta)

    def fallback(self, obs: Observation) -> Velocity:
        from samalm.llm.fallback import fallback_velocity

        return fallback_velocity(self.cfg.runtime.fallback, obs, self.last_command)

    def shielded(self, obs: Observation, action: Velocity) -> tuple[Velocity, float]:
        """The optional ORCA shield (enhanced profile): the command and how far it moved."""
        if self.cfg.shield != "orca":
            return action, 0.0
        from samalm.core.shield import orca_shield

        v, moved = orca_shield(obs, action)
        return v, float(moved)


class LeaderPlanner:
    """What the leader runs: the global critic Q̄ and, for ``centralized``, the one LLM."""

    def __init__(self, cfg: Config, client: Any | None) -> None:
        from samalm.core.critics import CriticParams

        self.cfg = cfg
        self.params = CriticParams.from_config(cfg.critic, cfg.sim)
        self.central: Any = None
        if cfg.method == "centralized":
            from samalm.llm.centralized import CentralizedActor

            self.central = CentralizedActor(client, few_shot=cfg.few_shot,
                                            fallback=cfg.runtime.fallback)

    def score_global(self, observations: Mapping[int, Observation],
                     actions: Mapping[int, Velocity], time_s: float) -> Any:
        """Q̄ and R̄ of the joint action, with the suggestions when ``suggest_velocity``."""
        from samalm.core.critics import global_critic

        return global_critic(_joint(observations, actions), time_s, self.params,
                             suggest=self.cfg.suggest_velocity)

    def round_scorers(self, observations: Mapping[int, Observation], time_s: float
                      ) -> tuple[Any, Any]:
        """``run_rounds``'s ``score_global`` and ``suggest_global`` for one step.

        The first skips the suggestions; the second (None when they are off) adds them to
        the first's verdict on the same joint action (``run_rounds`` asks it right after,
        only for a round that re-queries). The suggestions are a velocity-set search per
        robot in a conflict, ~0.3 ms each, between the last bundle and the decision.
        """
        from samalm.core.critics import global_verdict, with_global_suggestions

        last: list[Any] = []  # [actions, verdict, conflicts] of the latest joint action

        async def score(actions: dict[int, Velocity]) -> Any:
            verdict, conflicts = global_verdict(_joint(observations, actions), time_s,
                                                self.params)
            last[:] = [dict(actions), verdict, conflicts]
            return verdict

        async def with_suggestions(actions: dict[int, Velocity]) -> Any:
            if not last or last[0] != actions:
                await score(actions)
            _, verdict, conflicts = last
            if conflicts is None:
                return verdict
            return with_global_suggestions(verdict, conflicts, self.params)

        return score, (with_suggestions if self.cfg.suggest_velocity else None)

    async def propose_all(self, observations: dict[int, Observation], texts: dict[int, str],
                          deadline: Deadline) -> dict[int, Any]:
        return await self.central.propose_all(observations, texts, deadline)


def _joint(observations: Mapping[int, Observation], actions: Mapping[int, Velocity]
           ) -> list[tuple[Observation, Velocity]]:
    """The global critic's entries: each acting robot's observation and action, by id."""
    return [(observations[r], actions[r]) for r in sorted(actions) if r in observations]


def _local_critic(cfg: Config, client: Any | None, params: CriticParams) -> Any:
    from samalm.core.critics import RuleLocalCritic

    if cfg.critic.mode == "rule":
        return RuleLocalCritic(params, cfg.suggest_velocity)
    from samalm.llm.critic import LLMLocalCritic

    return LLMLocalCritic(client, params, mode=cfg.critic.mode, suggest=cfg.suggest_velocity)
