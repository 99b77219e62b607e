"""Internal test utility: episode records produced in-process (no runtime, no LLM).

Only the tests use this, to write records with known outcomes quickly; ``samalm eval`` always
runs episodes through the distributed runtime.
"""

from __future__ import annotations

from typing import Any

import msgspec

from samalm.config import Config


def run_inprocess(cfg: Config, seed: int, *, policy: str = "goal",
                  decisions: bool = False) -> Any:
    """One episode of ``cfg.sim`` with seed ``seed``; robots driven by ``policy``.

    ``policy``: "goal" (straight to goal), "stop" (never moves: a timeout), "orca".
    With ``decisions`` every step gets a synthetic trace with known LLM figures
    (3 calls, 100 + 20 tokens, 1 re-query round and Z/ω) so per-step ratios can be checked.
    """
    from samalm.sim.env import CrowdEnv
    from samalm.sim.policies import OrcaRobotPolicy, goal_policy

    env = CrowdEnv(cfg.sim)
    obs = env.reset(seed=seed)
    orca = OrcaRobotPolicy(cfg.sim) if policy == "orca" else None
    traces: list[dict[str, Any]] = []
    done = False
    while not done:
        if policy == "goal":
            actions = {i: goal_policy(o) for i, o in obs.items()}
        elif policy == "orca":
            actions = {i: orca.act(o) for i, o in obs.items()}
        else:
            actions = {i: (0.0, 0.0) for i in obs}
        if decisions:
            traces.append({"step": env.step_index, "llm_calls": 3, "prompt_tokens": 100,
                           "completion_tokens": 20, "rounds": 2, "fallbacks": 0,
                           "z": 80.0 + env.step_index % 10, "omega": 0.9,
                           "round_z": [70.0, 80.0 + env.step_index % 10]})
        obs, _events, done = env.step(actions)
    return env.record(decisions=traces, status="completed")


def with_status(record: Any, status: str, error: str = "") -> Any:
    return msgspec.structs.replace(record, status=status, error=error)
