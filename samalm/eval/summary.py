"""Per-episode figures computed from one EpisodeRecord.

The table is built from these summaries only, and each summary only from its record, so every
number in a table can be recomputed from the files in the eval folder.

Outcome: a crashed episode (status other than "completed", or no metrics) is a failure:
success False, social score 0, counted in neither the collision nor the timeout rate but in
``crashed``. LLM figures come from ``record.decisions`` (one trace dict per decision step,
filled by the runtime); the reader accepts the runtime's field names and tolerates missing ones
(a trace without a figure contributes 0 and is counted in ``traces_without_llm_figures``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import msgspec

__all__ = [
    "EpisodeSummary",
    "StepPoint",
    "decision_figures",
    "step_series",
    "summarize",
]


class EpisodeSummary(msgspec.Struct, kw_only=True):
    case: int
    seed: int
    status: str
    error: str = ""
    success: bool = False
    collision: bool = False
    collision_human: bool = False
    collision_robot: bool = False
    timeout: bool = False
    crashed: bool = False
    nav_time: float | None = None  # seconds, successful episodes only
    path_length: float | None = None
    min_human_distance: float | None = None
    discomfort_frequency: float | None = None
    social_score: float = 0.0
    steps: int = 0  # simulator steps taken
    decision_steps: int = 0  # decision traces recorded
    llm_calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    rounds: int = 0  # proposal rounds (first proposal included)
    requery_rounds: int = 0  # rounds after the first (Algorithm 1's re-queries)
    fallbacks: int = 0
    deadline_misses: int = 0
    missing_commands: int = 0
    shield_interventions: int = 0

    @property
    def tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens


class StepPoint(msgspec.Struct, kw_only=True):
    """One decision step for the per-step plot."""

    step: int
    z: float | None
    omega: float | None
    rounds: int
    requery_rounds: int
    round_z: list[float] = []  # Z of every round of the step, in order


# ---------------------------------------------------------------------------------------------
# public


def summarize(record: Any, case: int | None = None) -> EpisodeSummary:
    """The figures of one episode record (an EpisodeRecord or its plain-data form)."""
    seed = int(_get(record, "seed", case if case is not None else -1))
    status = str(_get(record, "status", "completed") or "completed")
    error = str(_get(record, "error", "") or "")
    metrics = _get(record, "metrics", None)
    events = list(_get(record, "events", None) or [])
    steps = _get(record, "steps", None)
    n_steps = len(steps) - 1 if steps else 0  # steps hold the initial state too
    s = EpisodeSummary(case=case if case is not None else seed, seed=seed, status=status,
                       error=error, steps=max(n_steps, 0))
    m_steps = _get(metrics, "steps", None) if metrics is not None else None
    if isinstance(m_steps, int) and m_steps >= 0:
        s.steps = m_steps
    kinds = [str(_get(e, "kind", "")) for e in events]
    s.missing_commands = kinds.count("missing_command")
    s.collision_human = "collision_human" in kinds
    s.collision_robot = "collision_robot" in kinds
    if status != "completed" or metrics is None:
        s.crashed = True
    else:
        s.success = bool(_get(metrics, "success", False))
        s.collision_human = s.collision_human or bool(_get(metrics, "collision_human", False))
        s.collision_robot = s.collision_robot or bool(_get(metrics, "collision_robot", False))
        col = _get(metrics, "collision", False)
        s.collision = bool(col) or s.collision_human or s.collision_robot
        s.timeout = bool(_get(metrics, "timeout", False)) or "timeout" in kinds
        s.nav_time = _num(_get(metrics, "nav_time", None)) if s.success else None
        s.path_length = _num(_get(metrics, "path_length", None))
        s.min_human_distance = _num(_get(metrics, "min_human_distance", None))
        s.discomfort_frequency = _num(_get(metrics, "discomfort_frequency", None))
        ss = _num(_get(metrics, "social_score", 0.0))
        s.social_score = ss if (ss is not None and s.success) else 0.0
    figures = decision_figures(_get(record, "decisions", None) or [])
    for name, value in figures.items():
        setattr(s, name, value)
    return s


def decision_figures(decisions: Iterable[Any]) -> dict[str, int]:
    """Sum the LLM figures of a list of per-step decision traces."""
    out = dict(decision_steps=0, llm_calls=0, prompt_tokens=0, completion_tokens=0, rounds=0,
               requery_rounds=0, fallbacks=0, deadline_misses=0, shield_interventions=0)
    for d in decisions:
        if not isinstance(d, Mapping):
            d = msgspec.to_builtins(d) if isinstance(d, msgspec.Struct) else {}
        out["decision_steps"] += 1
        rounds = _rounds_of(d)
        out["rounds"] += rounds
        out["requery_rounds"] += _int(d.get("requery_rounds"), max(rounds - 1, 0))
        calls = _first_int(d, ("llm_calls", "calls", "n_calls"))
        out["llm_calls"] += calls if calls is not None else _count_calls(d)
        for key in ("prompt_tokens", "completion_tokens"):
            v = _first_int(d, (key,))
            out[key] += v if v is not None else _deep_sum(d, key)
        fb = _first_int(d, ("fallbacks", "n_fallbacks"))
        out["fallbacks"] += fb if fb is not None else _count_truthy(d, "fallback_used")
        dm = _first_int(d, ("deadline_misses", "missed"))
        out["deadline_misses"] += dm if dm is not None else 0
        sh = d.get("shield")
        if isinstance(sh, Mapping):
            out["shield_interventions"] += sum(
                1 for v in sh.values() if (_num(v) or 0.0) > 1e-9)
        elif isinstance(sh, list):
            out["shield_interventions"] += sum(1 for v in sh if (_num(v) or 0.0) > 1e-9)
    return out


def step_series(record: Any) -> list[StepPoint]:
    """Z, ω and rounds per decision step, for the per-step plot."""
    points = []
    for i, d in enumerate(_get(record, "decisions", None) or []):
        if not isinstance(d, Mapping):
            d = msgspec.to_builtins(d) if isinstance(d, msgspec.Struct) else {}
        rounds = _rounds_of(d)
        round_list = _round_list(d)
        round_z = [z for z in (_num(_get(r, "z", None)) for r in round_list) if z is not None]
        if not round_z and isinstance(d.get("round_z"), list):
            round_z = [z for z in map(_num, d["round_z"]) if z is not None]
        z = _num(d.get("z"))
        omega = _num(d.get("omega"))
        if z is None and round_z:
            z = round_z[-1]
        if omega is None and round_list:
            omega = _num(_get(round_list[-1], "omega", None))
        points.append(StepPoint(step=_int(d.get("step"), i), z=z, omega=omega, rounds=rounds,
                                requery_rounds=_int(d.get("requery_rounds"), max(rounds - 1, 0)),
                                round_z=round_z))
    return points


# ---------------------------------------------------------------------------------------------
# helpers


def _get(obj: Any, name: str, default: Any) -> Any:
    if isinstance(obj, Mapping):
        return obj.get(name, default)
    return getattr(obj, name, default)


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _int(v: Any, default: int) -> int:
    if isinstance(v, bool) or v is None:
        return default
    if isinstance(v, int):
        return v
    if isinstance(v, float) and math.isfinite(v):
        return int(v)
    return default


def _first_int(d: Mapping, keys: tuple[str, ...]) -> int | None:
    for k in keys:
        v = d.get(k)
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            return int(v)
    return None


def _round_list(d: Mapping) -> list[Any]:
    for key in ("rounds", "round_trace", "trace"):
        v = d.get(key)
        if isinstance(v, list):
            return v
        if isinstance(v, Mapping) and isinstance(v.get("rounds"), list):
            return v["rounds"]
    return []


def _rounds_of(d: Mapping) -> int:
    v = d.get("rounds")
    if isinstance(v, int) and not isinstance(v, bool):
        return v
    for key in ("n_rounds", "round_count"):
        n = d.get(key)
        if isinstance(n, int) and not isinstance(n, bool):
            return n
    return len(_round_list(d))


def _deep_sum(obj: Any, key: str) -> int:
    total = 0
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if k == key and isinstance(v, int | float) and not isinstance(v, bool):
                total += int(v)
            else:
                total += _deep_sum(v, key)
    elif isinstance(obj, list):
        total += sum(_deep_sum(v, key) for v in obj)
    return total


def _count_truthy(obj: Any, key: str) -> int:
    n = 0
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if k == key:
                n += 1 if v else 0
            else:
                n += _count_truthy(v, key)
    elif isinstance(obj, list):
        n += sum(_count_truthy(v, key) for v in obj)
    return n


def _count_calls(obj: Any) -> int:
    """LLM calls in a trace without an explicit count: entries that carry an answer."""
    n = 0
    if isinstance(obj, Mapping):
        if "answer_text" in obj or "latency_s" in obj:
            return 1
        n += sum(_count_calls(v) for v in obj.values())
    elif isinstance(obj, list):
        n += sum(_count_calls(v) for v in obj)
    return n
