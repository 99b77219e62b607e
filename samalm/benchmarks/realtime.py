"""``samalm bench realtime``: in real time, how old is the command each robot executes?

In real time (``runtime.mode = "realtime"``) the simulator does not wait for anyone: every
period P (``sim.dt x runtime.realtime_rate``) it publishes the observations, and at the
period's end it steps with each robot's newest command, or its fallback while it has none. A
decision is given the budget of ``runtime.decision_period`` periods (with ``"auto"``, the
whole ``runtime.step_deadline_s``, the next decision starting at the first tick after the team
answered: samalm.runtime.pacing); between decisions a robot holds its last one (``hold``), and
one still deciding skips the observations that come meanwhile. So in real time an LLM's
latency costs staleness, not step time, and this benchmark measures it, per tick after step 0,
from the simulator's record:

* ``late_ms``: how far each tick slipped past its schedule (the event loop's delay);
* ``age_ticks``: ticks between the observation a robot's command (or the decision it holds)
  answered and the tick that executes it: 0 when the command came within its own period;
* ``delay_ms``: from an observation going out to the command that answers it arriving at the
  simulator (once per command, holds left out);
* ``sources``: what each robot executed at each tick: the leader's decision, a hold, the
  robot's own proposal or fallback, or the simulator's fallback (``sim_fallback``: no
  command at all yet; ``sim_expired``: its command older than ``runtime.command_max_age_s``);
* ``decisions_per_s``: commands that answered an observation (not holds), per robot and second;
  ``decision_ticks``: the ticks whose observation started a team decision;
  ``silent_robot_ticks``: robot-ticks left out of the roster, unheard for longer than a
  decision may take (a frozen robot; the team does not wait for it);
* ``proposals`` and ``llm_share``: of the proposals the decisions were made of, those the
  actor's LLM answered, and those it fell back on, by error: a decision can be on time
  because every actor call was cut at its budget (``timeout``) and fell back.

:func:`tick_rows` and :func:`aggregate` are pure (record in, figures out); :func:`model_ages`
is the timing model the figures are read against.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import msgspec

from samalm.benchmarks.episodes import run_runtime
from samalm.benchmarks.setup import (
    bench_config,
    check_llm_url,
    describe,
    pick_seeds,
    robot_latencies,
)
from samalm.benchmarks.soak import soak_radius
from samalm.benchmarks.stats import machine, summary
from samalm.config import ROBOT_TYPES, load_config
from samalm.errors import ConfigError
from samalm.runtime.command_age import is_hold_source
from samalm.runtime.pacing import decision_budget_s

__all__ = ["TickRow", "aggregate", "model_ages", "run_realtime", "stall_script", "tick_rows"]


class TickRow(msgspec.Struct, frozen=True):
    step: int
    late_s: float
    ages: dict[int, int]  # robot -> ticks since the observation its command answered
    sources: dict[int, str]  # robot -> decision, hold, own, fallback, ... or sim_fallback
    delays_s: dict[int, float]  # robot -> observation out -> this command in (new ones only)
    # This step's own proposals (not the ones executed at it): "llm" when the actor's LLM
    # answered, else the error that made the robot fall back ("timeout": cut at its budget).
    proposals: dict[str, int] = {}
    decide: bool = True  # this tick's observation started a team decision
    silent: tuple[int, ...] = ()  # robots left out of this tick's roster (unheard too long)


def model_ages(delay_s: float, period_s: float,
               decision_period: int | str = 1) -> list[int]:
    """The ages, in ticks, of the commands a robot executes over one decision cycle, when each
    decision comes ``delay_s`` after its observation and fits its budget (pure).

    A command that comes after its tick's end waits for the next tick, so the first tick to
    run it is ``ceil(delay / P) - 1`` after its own; it runs until the next decision, one
    cycle of ``max(decision_period, ceil(delay / P))`` ticks later, arrives in its turn.

    >>> model_ages(0.11, 0.25)            # a 100 ms LLM at 4 Hz: every tick a fresh command
    [0]
    >>> model_ages(0.11, 0.25, 4)         # deciding every 4th step: held 3 ticks
    [0, 1, 2, 3]
    >>> model_ages(1.05, 0.25, 5)         # a 1 s LLM at 4 Hz, deciding every 5th step
    [4, 5, 6, 7, 8]
    >>> model_ages(1.05, 0.25, "auto")    # the same LLM, the next decision once it answered
    [4, 5, 6, 7, 8]
    >>> model_ages(0.4, 0.25, "auto")
    [1, 2]
    """
    if decision_period == "auto":
        decision_period = 1  # never cut: a cycle of ceil(delay / P) ticks
    if period_s <= 0 or delay_s < 0 or not isinstance(decision_period, int) \
            or decision_period < 1:
        raise ValueError("model_ages: period > 0, delay >= 0, decision_period >= 1")
    ticks = max(1, math.ceil(delay_s / period_s - 1e-9))
    first = ticks - 1
    cycle = max(decision_period, ticks)
    return list(range(first, first + cycle))


def stall_script(after: int, count: int | None, calls: int, steps: int) -> list[str]:
    """The fake server's fault queue for one episode: ``calls`` answers per decision for the
    first ``after`` decisions, then ``calls`` hung calls (``slow``) for each of the next
    ``count`` (None: as many as the episode has steps), then answers again (pure).

    >>> stall_script(1, 2, 3, 40)
    ['none', 'none', 'none', 'slow', 'slow', 'slow', 'slow', 'slow', 'slow']
    """
    hung = steps + 1 if count is None else count
    return ["none"] * (after * calls) + ["slow"] * (hung * calls)


def _queue_faults(url: str, faults: list[str]) -> None:
    import httpx

    r = httpx.post(url.rstrip("/") + "/fake/script", json={"faults": faults, "replace": True},
                   timeout=10.0, trust_env=False)  # the fake this benchmark started
    r.raise_for_status()


def tick_rows(record: Any) -> list[TickRow]:
    """One row per real-time tick of ``record`` (the ticks without ``late_s`` left out).

    A held command carries the step it was held at; its age counts from the step of the
    robot's last command that was not a hold (the decision it holds), since that observation
    is what it answered.
    """
    out: list[TickRow] = []
    seen: set[tuple[int, int]] = set()
    answered_by: dict[int, int] = {}  # robot -> the step its last non-hold command answered
    for d in record.decisions:
        sim = d.get("sim") or {}
        if "late_s" not in sim:
            continue
        step = int(d.get("step", -1))
        ages: dict[int, int] = {}
        sources: dict[int, str] = {}
        delays: dict[int, float] = {}
        cmd_s = sim.get("cmd_s") or {}
        for r, c in (d.get("commands") or {}).items():
            rid, src, cstep = int(r), str(c.get("source", "")), int(c.get("step", step))
            kind, hold = src.split("+")[0], is_hold_source(src)
            sources[rid] = kind
            if not hold:
                answered_by[rid] = cstep
            answered = answered_by.get(rid, cstep) if hold else cstep
            ages[rid] = step - answered
            if not hold and (rid, cstep) not in seen and r in cmd_s:
                seen.add((rid, cstep))
                delays[rid] = float(cmd_s[r])
        for r in d.get("sim_fallback") or []:
            sources[int(r)] = "sim_fallback"
        for r in d.get("sim_expired") or {}:
            sources[int(r)] = "sim_expired"
        out.append(TickRow(step=step, late_s=float(sim["late_s"]), ages=ages, sources=sources,
                           delays_s=delays, proposals=_proposal_outcomes(d),
                           decide=bool(sim.get("decide", True)),
                           silent=tuple(int(r) for r in sim.get("silent") or ())))
    return out


def _proposal_outcomes(d: dict[str, Any]) -> dict[str, int]:
    out: Counter[str] = Counter()
    for rd in d.get("rounds") or []:
        for e in (rd.get("entries") or []) if isinstance(rd, dict) else []:
            actor = e.get("actor") if isinstance(e, dict) else None
            if isinstance(actor, dict):
                out["llm" if not actor.get("fallback_used")
                    else str(actor.get("error_kind") or actor["fallback_used"])] += 1
    return dict(out)


def aggregate(rows: list[TickRow], period_s: float, robots: int) -> dict[str, Any]:
    """The figures of the module docstring over ``rows`` (step 0 left out; pure).

    >>> rows = [TickRow(1, 0.001, {0: 0}, {0: "decision"}, {0: 0.11}, {"llm": 1}),
    ...         TickRow(2, 0.002, {0: 1}, {0: "hold"}, {}),
    ...         TickRow(3, 0.001, {}, {0: "sim_fallback"}, {})]
    >>> a = aggregate(rows, 0.25, 1)
    >>> a["age_share"], a["sources"], a["decisions_per_s"], a["llm_share"]
    ({'0': 0.5, '1': 0.5}, {'decision': 1, 'hold': 1, 'sim_fallback': 1}, 1.333, 1.0)
    """
    rows = [r for r in rows if r.step != 0]
    ages = [a for r in rows for a in r.ages.values()]
    counts = Counter(ages)
    sources = Counter(s for r in rows for s in r.sources.values())
    proposals: Counter[str] = Counter()
    for r in rows:
        proposals.update(r.proposals)
    asked = sum(proposals.values())
    delays = [x for r in rows for x in r.delays_s.values()]
    seconds = len(rows) * period_s
    return {
        "ticks": len(rows),
        "late_ms": summary([r.late_s for r in rows], scale=1000.0, digits=2),
        "age_ticks": summary([float(a) for a in ages], digits=2),
        "age_share": {str(a): round(counts[a] / len(ages), 3) for a in sorted(counts)},
        "age_ms_mean": round(1000 * period_s * sum(ages) / len(ages), 1) if ages else None,
        "delay_ms": summary(delays, scale=1000.0, digits=1),
        "sources": dict(sorted(sources.items())),
        "proposals": dict(sorted(proposals.items())),
        "llm_share": round(proposals["llm"] / asked, 3) if asked else None,
        "decisions_per_s": round(len(delays) / (robots * seconds), 3) if seconds else None,
        "decision_ticks": sum(r.decide for r in rows),
        "silent_robot_ticks": sum(len(r.silent) for r in rows),
    }


async def run_realtime(*, robots: int = 3, latency: float = 0.1, steps: int = 40,
                       episodes: int = 1, rate: float = 1.0, decision_period: int | str = 1,
                       rounds: int = 1, method: str = "samalm", preset: str = "default",
                       llm: str = "fake", extra: list[str] | None = None,
                       latencies: list[float] | None = None,
                       stall: tuple[int, int | None] | None = None,
                       slots: int = 0) -> dict[str, Any]:
    """The figures of the module docstring. ``llm``: "fake" (the TEST DOUBLE answering after
    ``latency`` seconds, or robot i after ``latencies[i]``, the last repeating), "embedded"
    (llama.cpp with SmolLM2, on ``samalm up``'s CPU-sized budgets) or the base URL of a
    running server. ``stall = (K, M)``: in each episode the fake answers the calls of the
    first K decisions and hangs on those of the next M (None: all the rest), each call until
    its robot gives up on it (:func:`stall_script`). ``slots``: the fake serves that many
    calls at once and queues the rest, as one server shared by the team (0: no limit)."""
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f"--rate: must be a number > 0, got {rate}")
    if decision_period != "auto" and not (isinstance(decision_period, int)
                                          and decision_period >= 1):
        raise ConfigError(f"--decision-period: an integer >= 1 or 'auto', got {decision_period!r}")
    if latency < 0:
        raise ConfigError(f"--latency: must be >= 0, got {latency}")
    if llm not in ("fake", "embedded") and not llm.startswith(("http://", "https://")):
        raise ConfigError(f"--llm: 'fake', 'embedded' or a base URL, got {llm!r}")
    per = None
    if latencies:
        if llm != "fake" or method not in ("samalm", "ablation"):
            raise ConfigError("--latencies: for the fake LLM and the methods whose robots call "
                              "their own LLM (samalm, ablation)")
        per = robot_latencies(latencies, robots)
        latency = max(per)
    if stall is not None and (llm != "fake" or stall[0] < 0
                              or (stall[1] is not None and stall[1] < 1)):
        raise ConfigError("--stall: K[:M] decisions (K >= 0, M >= 1) of the fake LLM")
    if slots < 0 or (slots and llm != "fake"):
        raise ConfigError(f"--llm-slots: a count >= 0 of the fake LLM's slots, got {slots} "
                          f"with --llm {llm}")
    extra = list(extra or [])
    if llm == "embedded":
        from samalm.llm.embedded import embedded_budgets

        extra = [*embedded_budgets(preset, None, [f"method={method}", *extra]), *extra]
    # Robots start on the circle with their goal opposite and the fake's actor heads for it:
    # a circle they cannot reach the middle of within the episode, so that no collision there
    # cuts it short (the caller's own circle_radius comes later and wins).
    v_max = max(t.v_pref for t in ROBOT_TYPES.values())
    dt = load_config(preset).sim.dt
    over = ["runtime.mode=realtime", f"runtime.realtime_rate={rate!r}",
            f"runtime.decision_period={decision_period}",
            f"sim.circle_radius={soak_radius(2 * steps, dt=dt, v_max=v_max)}", *extra]
    cfg = bench_config(robots=robots, rounds=rounds, steps=steps, method=method, preset=preset,
                       extra=over)
    period = cfg.sim.dt * cfg.runtime.realtime_rate
    await check_llm_url(cfg, llm)
    seeds = pick_seeds(cfg, episodes, steps)  # episodes not cut short by a collision
    script = None
    if stall is not None:
        calls = rounds * (1 if method == "centralized" else robots)
        script = stall_script(stall[0], stall[1], calls, steps)
    runs, fake = await run_runtime(
        cfg, seeds, latency=latency, cpu=False, llm=llm, latencies=per, slots=slots,
        before_episode=None if script is None else (lambda url: _queue_faults(url, script)))
    rows = [t for r in runs for t in r.ticks]
    out: dict[str, Any] = {
        "bench": "realtime", "robots": robots, "llm": llm,
        "latency_s": latency if llm == "fake" else None,
        **({"latencies_s": per} if per is not None else {}), "rounds": rounds,
        **({"stall": list(stall)} if stall is not None else {}),
        **({"llm_slots": slots, "fake_max_waiting": fake.get("max_waiting")} if slots else {}),
        "period_s": round(period, 6), "decision_period": cfg.runtime.decision_period,
        "decision_budget_s": round(decision_budget_s(cfg), 6),
        **describe(cfg), **aggregate(rows, period, robots),
        "fake_requests": fake.get("chat_requests") if llm == "fake" else None,
        "episodes": [{"seed": r.seed, "status": r.status, "ticks": len(r.ticks),
                      "wall_s": round(r.wall_s, 2), **({"error": r.error} if r.error else {})}
                     for r in runs],
        "machine": machine(),
    }
    delay = out["delay_ms"].get("p50")
    out["model_ages"] = (model_ages(delay / 1000.0, period, cfg.runtime.decision_period)
                         if delay is not None else None)
    return out
