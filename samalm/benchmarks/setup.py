"""Benchmark configurations: team size, episode length, and forced re-query rounds (pure).

Forcing r rounds. The runtime has no switch for "always re-query"; ``critic.z_th`` is capped at
100 and ``Z`` reaches 100 whenever no critic finds a penalty, and with equal local scores
``omega = 1`` so the global score never lowers ``Z``. These overrides make every step after
step 0 re-query until the round limit with the real rule critics, through the real runtime:

* ``critic.round_limit = r - 1``  (round 0 plus r - 1 re-query rounds);
* ``critic.kappa = 1e-9``         entropy ~0, so ``omega ~ 0`` and ``Z ~ Q̄``;
* ``critic.time_penalty_after = -1`` and ``critic.t_m = 0`` for every type: the global time
  penalty ``1.25 * t`` holds from the first step on, so ``Q̄ < 100 = z_th`` whenever t > 0,
  and it names every navigating robot, so every robot is re-queried each round.

At step 0 (t = 0) the time penalty is 0, so step 0 may commit after one round; the benchmarks
read the rounds each step really ran from its trace and leave step 0 out anyway (cold start).

>>> forced_rounds_overrides(1)
['critic.round_limit=0']
>>> len(forced_rounds_overrides(3))
5
>>> arena_radius(3, 5), arena_radius(50, 5)
(4.0, 22.0)
"""

from __future__ import annotations

import sys
from typing import Any

from samalm.config import ROBOT_TYPES, Config, load_config
from samalm.errors import ConfigError

__all__ = ["arena_radius", "bench_config", "calls_per_round", "forced_rounds_overrides",
           "pick_seeds", "robot_latencies", "with_robot_latencies"]


def forced_rounds_overrides(rounds: int) -> list[str]:
    """``--set`` items that make every step (t > 0) run exactly ``rounds`` rounds."""
    if rounds < 1:
        raise ConfigError(f"--rounds: must be >= 1, got {rounds}")
    out = [f"critic.round_limit={rounds - 1}"]
    if rounds > 1:
        t_m = ", ".join(f"{t} = 0.0" for t in ROBOT_TYPES)
        out += ["critic.z_th=100.0", "critic.kappa=1e-9", "critic.time_penalty_after=-1.0",
                f"critic.t_m={{ {t_m} }}"]
    return out


def arena_radius(robots: int, humans: int) -> float:
    """A circle-crossing radius that gives every agent about 2.5 m of the circle (>= 4 m).

    Placement alone needs less (55 agents fit on 6 m), but a robot placed 0.8 m from a human
    collides within a step or two and a collision ends the episode; at 0.4 m per agent most
    seeds of 10-50 robots run 10+ steps.
    """
    return round(max(4.0, 0.4 * (robots + humans)), 2)


def pick_seeds(cfg: Config, count: int, steps: int, *, tries: int = 200) -> list[int]:
    """The first ``count`` seeds whose episode lasts ``steps`` steps with the goal policy.

    A collision or every robot arriving ends an episode early; the fake LLM's actor mostly
    copies the world model's goal (or safer) velocity, so the goal policy is a cheap in-process
    predictor of which seeds give full-length benchmark episodes. Falls back to the seeds that
    last longest.
    """
    from samalm.sim.env import CrowdEnv
    from samalm.sim.policies import goal_policy

    lasted: list[tuple[int, int]] = []
    for seed in range(tries):
        env = CrowdEnv(cfg.sim)
        obs = env.reset(seed)
        k = 0
        while k < steps and not env.done:
            obs, _, _ = env.step({r: goal_policy(o) for r, o in obs.items()})
            k += 1
        lasted.append((seed, k))
        full = [s for s, n in lasted if n >= steps]
        if len(full) >= count:
            return full[:count]
    return [s for s, _ in sorted(lasted, key=lambda x: (-x[1], x[0]))[:count]]


def calls_per_round(cfg: Config) -> int:
    """LLM calls on the longest chain of dependent calls in one round of ``cfg.method``.

    samalm: actor then (llm/hybrid) critic of the same robot, one after the other; the robots'
    chains run side by side. ablation: the actor only. centralized: one call for the team.
    """
    if cfg.method == "samalm":
        return 2 if cfg.critic.mode in ("llm", "hybrid") else 1
    if cfg.method in ("ablation", "centralized"):
        return 1
    return 0


def calls_on_path(cfg: Config, slots: int = 0) -> int:
    """LLM answers a round waits for one after another, on a server that serves ``slots``
    calls at once (0: any number; pure).

    With K slots the team's ``robots x calls_per_round`` calls come in waves of K, so a
    round takes at least ``ceil(robots x calls_per_round / K)`` answers, and never fewer than
    one robot's chain of dependent calls.

    >>> from samalm.config import load_config
    >>> cfg = load_config("default", overrides=["sim.robots=10"])
    >>> calls_on_path(cfg), calls_on_path(cfg, 10), calls_on_path(cfg, 3), calls_on_path(cfg, 1)
    (1, 1, 4, 10)
    >>> calls_on_path(load_config("default", overrides=["sim.robots=10", "critic.mode=llm"]), 5)
    4
    """
    cpr = calls_per_round(cfg)
    if slots <= 0 or cpr == 0:
        return cpr
    team = cfg.sim.robots * cpr if cfg.method in ("samalm", "ablation") else cpr
    return max(cpr, -(-team // slots))


def bench_config(*, robots: int, rounds: int = 1, steps: int = 20, method: str = "samalm",
                 critic: str = "rule", preset: str = "default", humans: int | None = None,
                 extra: list[str] | None = None) -> Config:
    """The configuration of one benchmark episode (``steps`` simulator steps at most)."""
    if robots < 1:
        raise ConfigError(f"--robots: must be >= 1, got {robots}")
    if steps < 2:
        raise ConfigError(f"--steps: must be >= 2, got {steps}")
    base = load_config(preset)
    h = base.sim.humans if humans is None else humans
    over: list[str] = [
        f"method={method}", f"critic.mode={critic}", f"sim.robots={robots}", f"sim.humans={h}",
        f"sim.circle_radius={max(base.sim.circle_radius, arena_radius(robots, h))}",
        # The episode ends by timeout after `steps` steps unless every robot arrives first.
        f"sim.time_limit={steps * base.sim.dt - base.sim.dt / 2}",
        "name=bench",
    ]
    if method == "samalm":
        over += forced_rounds_overrides(rounds)
    over += list(extra or [])
    return load_config(preset, None, over)


def describe(cfg: Config) -> dict[str, Any]:
    """The configuration facts a benchmark JSON line carries."""
    return {"method": cfg.method, "critic": cfg.critic.mode, "profile": cfg.profile,
            "humans": cfg.sim.humans, "robots": cfg.sim.robots}


def robot_latencies(latencies: list[float], robots: int) -> list[float]:
    """Each robot's LLM latency: robot i takes ``latencies[i]``, the last value repeats (pure).

    >>> robot_latencies([0.3, 0.1], 4)
    [0.3, 0.1, 0.1, 0.1]
    >>> robot_latencies([0.1, 0.1, 0.5], 2)
    Traceback (most recent call last):
    ...
    samalm.errors.ConfigError: --latencies: 3 values for 2 robots
    """
    if not latencies:
        raise ConfigError("--latencies: give at least one value")
    if len(latencies) > robots:
        raise ConfigError(f"--latencies: {len(latencies)} values for {robots} robots")
    bad = [x for x in latencies if not 0.0 <= x <= 600.0]  # NaN fails too
    if bad:
        raise ConfigError(f"--latencies: each must be in [0, 600] s, got {bad[0]}")
    return [latencies[min(i, len(latencies) - 1)] for i in range(robots)]


def with_robot_latencies(cfg: Config, url: str, latencies: list[float]) -> Config:
    """``cfg`` with robot i's LLM at the fake server's ``/lat/<latencies[i]>/v1`` route (pure):
    one fake server (TEST DOUBLE) plays a team of LLMs of different speeds."""
    import msgspec

    per = robot_latencies(latencies, cfg.sim.robots)
    llms = {r: msgspec.structs.replace(cfg.llm_for(r), base_url=f"{url.rstrip('/')}/lat/{x:g}/v1")
            for r, x in enumerate(per)}
    return msgspec.structs.replace(cfg, robot_llm=llms)


async def check_llm_url(cfg: Config, llm: str) -> None:
    """With ``--llm URL``: the endpoint check of ``samalm up`` (samalm.llm.endpoint_check), so
    that a wrong URL is one line rather than a benchmark of fallbacks."""
    if not llm.startswith(("http://", "https://")):
        return
    from samalm.llm.endpoint_check import check_endpoints_async, endpoints_of

    for line in await check_endpoints_async(endpoints_of(cfg, [llm]), skip_flag=None):
        print(f"samalm bench: warning: {line}", file=sys.stderr)
