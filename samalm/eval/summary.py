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
    "llm_failure_note",
    "step_series",
    "sum_counts",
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
    llm_failures: dict[str, int] = {}  # failed actor calls by error kind (connect, timeout..)
    # answered actor calls whose body the endpoint's refusals changed, by change
    # (llm.param_compat: "no_temperature" means sampled at the server's default, not greedy)
    llm_adapted: dict[str, int] = {}
    deadline_misses: int = 0
    missing_commands: int = 0
    shield_interventions: int = 0
    stop_reasons: dict[str, int] = {}  # why each step's rounds ended (threshold, round_limit..)
    llm_latency_s: float = 0.0  # summed latency of the LLM calls
    step_wall_s: float = 0.0  # summed wall time the simulator waited for commands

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


def decision_figures(decisions: Iterable[Any]) -> dict[str, Any]:
    """Sum the LLM figures of a list of per-step decision traces.

    The runtime's trace of one step (samalm.runtime.leader + sim_node) holds ``rounds`` (a list
    of ``{"round", "requested", "entries": [{"robot", "actor": ActorResult-as-dict,
    "critic": {...}}], "missed"}``), ``central`` (centralized: ``{"actor", "fallbacks"}``),
    ``rounds_trace`` (core's RoundTrace: per-round Z, ω, ``stop_reason``), ``sim_fallback``
    (robots whose command missed the step deadline) and ``commands`` (``source`` tells a shield
    intervention). A trace may instead carry the totals directly (``llm_calls``,
    ``prompt_tokens``, ``completion_tokens``, ``fallbacks`` as numbers); those win.
    """
    out: dict[str, Any] = dict(decision_steps=0, llm_calls=0, prompt_tokens=0,
                               completion_tokens=0, rounds=0, requery_rounds=0, fallbacks=0,
                               deadline_misses=0, shield_interventions=0, llm_latency_s=0.0,
                               step_wall_s=0.0)
    stops: dict[str, int] = {}
    failures: dict[str, int] = {}
    adapted: dict[str, int] = {}
    for d in decisions:
        if not isinstance(d, Mapping):
            d = msgspec.to_builtins(d) if isinstance(d, msgspec.Struct) else {}
        out["decision_steps"] += 1
        rounds = _rounds_of(d)
        out["rounds"] += rounds
        out["requery_rounds"] += _int(d.get("requery_rounds"), max(rounds - 1, 0))
        calls, p_tok, c_tok, fb, missed, latency = _trace_calls(d, failures, adapted)
        out["llm_latency_s"] += latency
        out["step_wall_s"] += _num(_mapping(d.get("sim")).get("wait_s")) or 0.0
        for key, walked in (("llm_calls", calls), ("prompt_tokens", p_tok),
                            ("completion_tokens", c_tok), ("fallbacks", fb)):
            explicit = _first_int(d, (key,))
            out[key] += explicit if explicit is not None else walked
        explicit = _first_int(d, ("deadline_misses",))
        out["deadline_misses"] += explicit if explicit is not None else missed
        out["shield_interventions"] += sum(
            1 for c in _mapping(d.get("commands")).values()
            if "+shield" in str(_mapping(c).get("source", "")))
        stop = _mapping(d.get("rounds_trace")).get("stop_reason")
        if isinstance(stop, str):
            stops[stop] = stops.get(stop, 0) + 1
    out["stop_reasons"] = stops
    out["llm_failures"] = failures
    out["llm_adapted"] = adapted
    return out


def sum_counts(counts: Iterable[Mapping[str, int]]) -> dict[str, int]:
    """Counts by key, added up (the failed calls of a run's episodes, by kind).

    >>> sum_counts([{"connect": 2}, {"connect": 1, "timeout": 4}, {}])
    {'connect': 3, 'timeout': 4}
    """
    total: dict[str, int] = {}
    for one in counts:
        for key, n in one.items():
            total[key] = total.get(key, 0) + n
    return total


def llm_failure_note(calls: int, failures: Mapping[str, int]) -> str | None:
    """One line on a run's failed actor calls, None when none failed.

    A dead endpoint does not stop a run (every robot drives on its fallback velocity), so
    the commands that run one say it at the end instead of leaving it to the records.

    >>> print(llm_failure_note(40, {"timeout": 2, "connect": 30}))  # doctest: +NORMALIZE_WHITESPACE
    32 of the run's 40 LLM calls failed (connect 30, timeout 2); each was the robot's fallback
    velocity
    >>> llm_failure_note(40, {}) is None
    True
    """
    failed = sum(failures.values())
    if failed <= 0:
        return None
    by_count = sorted(failures.items(), key=lambda kv: (-kv[1], kv[0]))
    kinds = ", ".join(f"{k} {n}" for k, n in by_count)
    return (f"{failed} of the run's {max(calls, failed)} LLM calls failed ({kinds}); each was "
            "the robot's fallback velocity")


def llm_adapted_note(calls: int, adapted: Mapping[str, int]) -> str | None:
    """One line when the endpoint's refusals made a run's answers other than configured (None
    otherwise): sampled at the server's temperature, or without the seed.

    >>> print(llm_adapted_note(72, {"no_temperature": 70, "max_completion_tokens": 70}))
    ... # doctest: +NORMALIZE_WHITESPACE
    the endpoint refused llm.temperature, so 70 of the run's 72 LLM calls were sampled at its
    default temperature: not greedy, not repeatable
    >>> llm_adapted_note(72, {"max_completion_tokens": 70}) is None  # the same answers
    True
    """
    parts = []
    n = adapted.get("no_temperature", 0)
    if n > 0:
        parts.append(f"the endpoint refused llm.temperature, so {n} of the run's {max(calls, n)} "
                     "LLM calls were sampled at its default temperature: not greedy, not "
                     "repeatable")
    n = adapted.get("no_seed", 0)
    if n > 0:
        parts.append(f"the endpoint refused llm.seed, so {n} LLM calls were sent without it")
    return "; ".join(parts) or None


def step_series(record: Any) -> list[StepPoint]:
    """Z, ω and rounds per decision step, for the per-step plot."""
    points = []
    for i, d in enumerate(_get(record, "decisions", None) or []):
        if not isinstance(d, Mapping):
            d = msgspec.to_builtins(d) if isinstance(d, msgspec.Struct) else {}
        rounds = _rounds_of(d)
        rt = _mapping(d.get("rounds_trace"))
        fused = [_mapping(r) for r in rt.get("rounds") or []] if rt else _round_list(d)
        round_z = [z for z in (_num(_get(r, "z", None)) for r in fused) if z is not None]
        if not round_z and isinstance(d.get("round_z"), list):
            round_z = [z for z in map(_num, d["round_z"]) if z is not None]
        z = _num(d.get("z"))
        if z is None:
            z = _num(rt.get("z")) if rt else None
        if z is None and round_z:
            z = round_z[-1]
        omega = _num(d.get("omega"))
        if omega is None:
            omegas = [w for w in (_num(_get(r, "omega", None)) for r in fused) if w is not None]
            omega = omegas[-1] if omegas else None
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


def _mapping(v: Any) -> Mapping:
    return v if isinstance(v, Mapping) else {}


def _tokens(call: Mapping) -> tuple[int, int]:
    return (_int(call.get("prompt_tokens"), 0), _int(call.get("completion_tokens"), 0))


def _trace_calls(d: Mapping, failures: dict[str, int], adapted: dict[str, int]
                 ) -> tuple[int, int, int, int, int, float]:
    """(LLM calls, prompt and completion tokens, fallbacks, deadline misses, latency) of a step.

    Each failed actor call is counted into ``failures`` by its error kind, and each changed
    one into ``adapted`` by its changes.
    """
    calls = p_tok = c_tok = fallbacks = missed = 0
    latency = 0.0
    for rd in d.get("rounds") if isinstance(d.get("rounds"), list) else []:
        rd = _mapping(rd)
        missed += len(rd.get("missed") or [])
        for e in rd.get("entries") or []:
            e = _mapping(e)
            actor = _mapping(e.get("actor"))
            if actor:  # one actor call (a failed call is a call too)
                calls += 1
                latency += _num(actor.get("latency_s")) or 0.0
                p, c = _tokens(actor)
                p_tok, c_tok = p_tok + p, c_tok + c
                fallbacks += 1 if actor.get("fallback_used") else 0
                _count_failure(actor, failures)
                _count_adapted(actor, adapted)
            critic = _mapping(e.get("critic"))
            if critic.get("messages"):  # the LLM/hybrid critic asked its model
                calls += 1
                p, c = _tokens(critic)
                p_tok, c_tok = p_tok + p, c_tok + c
    central = _mapping(d.get("central"))
    if central:
        actor = _mapping(central.get("actor"))
        if actor:
            calls += 1
            latency += _num(actor.get("latency_s")) or 0.0
            _count_failure(actor, failures)
            _count_adapted(actor, adapted)
            n = max(1, len(_mapping(central.get("actions"))))
            if "prompt_tokens" in central:  # the call's totals, when the runtime gives them
                p, c = _tokens(central)
            else:  # the first robot's share of the one call, times the robots sharing it
                p, c = _tokens(actor)
                p, c = p * n, c * n
            p_tok, c_tok = p_tok + p, c_tok + c
        fallbacks += len(_mapping(central.get("fallbacks")))
    missed += len(d.get("sim_fallback") or []) if isinstance(d.get("sim_fallback"), list) else 0
    missed += len(_mapping(d.get("sim_expired")))  # real time: too old to execute
    return calls, p_tok, c_tok, fallbacks, missed, latency


def _count_adapted(actor: Mapping, adapted: dict[str, int]) -> None:
    changes = actor.get("adapted")
    for change in changes if isinstance(changes, list) else []:
        if isinstance(change, str):
            adapted[change] = adapted.get(change, 0) + 1


def _count_failure(actor: Mapping, failures: dict[str, int]) -> None:
    # "missing": the centralized call answered, without this robot; not a failed call
    kind = actor.get("error_kind")
    if actor.get("ok") is False and isinstance(kind, str) and kind != "missing":
        failures[kind] = failures.get(kind, 0) + 1
