"""The naive design, in one process: the robots' decision code called one after another.

The runtime has no "sequential" switch, so this is a benchmark-local variant built from the
runtime's own network-free pieces: :class:`samalm.runtime.agent.RobotAgent` (world model, LLM
actor, local critic), :class:`~samalm.runtime.agent.LeaderPlanner` (global critic) and
``samalm.core.rounds.run_rounds`` (Algorithm 1), against the same fake LLM server and the same
configuration (forced rounds included). ``concurrent=True`` runs the same loop with the robots
of a round side by side (``asyncio.gather``): the in-process floor, without Zenoh or processes,
which tells how much of a runtime step is messaging.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from samalm.config import Config
from samalm.deadline import Deadline

__all__ = ["run_inprocess"]


async def run_inprocess(cfg: Config, seed: int, url: str, *, steps: int,
                        concurrent: bool = False) -> list[tuple[float, int]]:
    """``(wall_s, rounds)`` of each step (step 0 included; callers drop it)."""
    import msgspec

    from samalm.core.rounds import ScoredProposal, run_rounds
    from samalm.llm.client import LLMClient
    from samalm.runtime.agent import LeaderPlanner, RobotAgent, entry_to_critic
    from samalm.sim.env import CrowdEnv

    cfg = msgspec.structs.replace(cfg, llm=msgspec.structs.replace(cfg.llm, base_url=url))
    env = CrowdEnv(cfg.sim)
    obs = env.reset(seed)
    ids = sorted(obs)
    clients = {r: LLMClient(cfg.llm_for(r), name=f"bench-{r}") for r in ids}
    agents = {r: RobotAgent(cfg, r, clients[r]) for r in ids}
    planner = LeaderPlanner(cfg, clients[ids[0]])
    prev: dict[int, Any] = {}
    out: list[tuple[float, int]] = []
    try:
        for _ in range(steps):
            if env.done:
                break
            t0 = time.monotonic()
            now = dict(obs)
            deadline = Deadline.after(cfg.runtime.step_deadline_s)

            async def one(r: int, index: int, fb: Any, now: dict[int, Any] = now,
                          before: dict[int, Any] = prev, deadline: Deadline = deadline
                          ) -> tuple[int, Any]:
                return r, await agents[r].propose(now[r], before.get(r), index, fb, deadline)

            async def propose_round(index: int, requests: dict[int, Any],
                                    now: dict[int, Any] = now) -> dict[int, ScoredProposal]:
                asked = [r for r in sorted(requests) if r in now]
                if concurrent:
                    entries = await asyncio.gather(*(one(r, index, requests[r]) for r in asked))
                else:
                    entries = [await one(r, index, requests[r]) for r in asked]
                return {r: ScoredProposal(action=e.action, local=entry_to_critic(e))
                        for r, e in entries if e.action is not None}

            score_global, suggest_global = planner.round_scorers(now, env.time)
            decision = await run_rounds(sorted(now), propose_round, score_global,
                                        z_th=cfg.critic.z_th, round_limit=cfg.critic.round_limit,
                                        deadline=deadline, kappa=cfg.critic.kappa,
                                        global_floor=cfg.critic.global_floor,
                                        suggest_global=suggest_global,
                                        bound_commit=cfg.critic.bound_commit)
            actions = {r: decision.actions.get(r) or agents[r].fallback(now[r]) for r in now}
            for r, a in actions.items():
                agents[r].last_command = a
            prev = now
            obs, _, _ = env.step(actions)
            out.append((time.monotonic() - t0, len(decision.trace.rounds)))
    finally:
        for c in clients.values():
            await c.aclose()
    return out
