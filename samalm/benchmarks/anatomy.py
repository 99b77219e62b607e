"""Where a step's time goes, read off an episode record (pure).

Every point is milliseconds after the simulator published the step's observations: the
simulator's ``published_wall`` and ``cmd_s`` in ``decisions[i]["sim"]``, each round-0 entry's
``started_wall`` and ``wall_s`` (the robot's proposal: world model, LLM call, local critic), the
chain's bundle hops and the leader's first decision hop. Wall clocks of different processes:
exact on one host, skewed by the hosts' clock offsets across hosts (as the hops are).

* ``first_start``, ``last_start``: the first and the last robot began its proposal. The
  spread between them is the robots' own work before their LLM calls, queued on shared cores;
* ``llm``: the median LLM call (the actors' ``latency_s``);
* ``last_proposal``: the last robot's round-0 entry was ready;
* ``last_bundle``: the last bundle of round 0 was sent to the leader (on the chain, the
  cascade from the tail up ends here);
* ``decision``: the leader sent the step's decision (after every round);
* ``last_command``: the simulator held the last command;
* ``step``: the simulator's wait (``wait_s``).

>>> rec = type("R", (), {"decisions": [{"step": 1, "leader": 0,
...     "sim": {"published_wall": 100.0, "wait_s": 0.125, "cmd_s": {"0": 0.12, "1": 0.124}},
...     "rounds": [{"entries": [
...         {"robot": 0, "started_wall": 100.001, "wall_s": 0.103, "actor": {"latency_s": 0.1}},
...         {"robot": 1, "started_wall": 100.004, "wall_s": 0.104, "actor": {"latency_s": 0.1}}],
...         "hops": [["bundle", 0, 1, 0, 100.1085]]}],
...     "decision_hop0": [["decision", 0, 0, 1, 100.1105]]}]})()
>>> a = step_anatomy(rec)[0]
>>> a.last_start_ms, a.last_proposal_ms, a.last_bundle_ms, a.decision_ms, a.last_command_ms
(4.0, 108.0, 108.5, 110.5, 124.0)
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping
from typing import Any

import msgspec

__all__ = ["FIELDS", "StepAnatomy", "anatomy_medians", "step_anatomy"]


class StepAnatomy(msgspec.Struct, frozen=True):
    step: int
    first_start_ms: float
    last_start_ms: float
    llm_ms: float | None
    last_proposal_ms: float
    last_bundle_ms: float | None  # None: a team of one (no bundles)
    decision_ms: float | None
    last_command_ms: float | None
    step_ms: float


FIELDS = ("first_start_ms", "last_start_ms", "llm_ms", "last_proposal_ms", "last_bundle_ms",
          "decision_ms", "last_command_ms", "step_ms")


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else None


def _ms(t: float, t0: float) -> float:
    return round((t - t0) * 1000.0, 2)


def step_anatomy(record: Any) -> list[StepAnatomy]:
    """One row per step that has the simulator's publish time and round-0 entries."""
    out: list[StepAnatomy] = []
    for d in record.decisions:
        sim = d.get("sim") if isinstance(d.get("sim"), Mapping) else {}
        t0, wait = _num(sim.get("published_wall")), _num(sim.get("wait_s"))
        rounds = d.get("rounds") or []
        if t0 is None or wait is None or not rounds or not isinstance(rounds[0], Mapping):
            continue
        starts, ends, llm = [], [], []
        for e in rounds[0].get("entries") or []:
            s, w = _num(e.get("started_wall")), _num(e.get("wall_s"))
            if s is None or w is None:
                continue
            starts.append(s)
            ends.append(s + w)
            lat = _num((e.get("actor") or {}).get("latency_s"))
            if lat is not None:
                llm.append(lat)
        if not starts:
            continue
        leader = d.get("leader")
        into_leader = [h[4] for h in rounds[0].get("hops") or []
                       if isinstance(h, list | tuple) and len(h) >= 5 and h[0] == "bundle"
                       and h[3] == leader and _num(h[4]) is not None]
        decided = [h[4] for h in d.get("decision_hop0") or []
                   if isinstance(h, list | tuple) and len(h) >= 5 and _num(h[4]) is not None]
        cmds = [v for v in (_num(x) for x in (sim.get("cmd_s") or {}).values()) if v is not None]
        out.append(StepAnatomy(
            step=int(d.get("step", -1)),
            first_start_ms=_ms(min(starts), t0), last_start_ms=_ms(max(starts), t0),
            llm_ms=round(statistics.median(llm) * 1000.0, 2) if llm else None,
            last_proposal_ms=_ms(max(ends), t0),
            last_bundle_ms=_ms(max(into_leader), t0) if into_leader else None,
            decision_ms=_ms(min(decided), t0) if decided else None,
            last_command_ms=round(max(cmds) * 1000.0, 2) if cmds else None,
            step_ms=round(wait * 1000.0, 2)))
    return out


def anatomy_medians(rows: list[StepAnatomy]) -> dict[str, float | None]:
    """The median of each point over ``rows`` (None where no row has it).

    >>> anatomy_medians([])["step_ms"] is None
    True
    """
    out: dict[str, float | None] = {}
    for f in FIELDS:
        xs = [v for v in (getattr(r, f) for r in rows) if v is not None]
        out[f] = round(statistics.median(xs), 2) if xs else None
    return out
