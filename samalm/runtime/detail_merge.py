"""Heavy entry details: split off at the proposing robot, merged back at the simulator.

An :class:`~samalm.runtime.messages.Entry` travels up the chain and every hop re-sends all
entries below it, so its size is paid about N times per round (N^2 per round in all). The
leader reads only the proposal, the critique and small figures; the prompt and the answer
text of the LLM calls are for the episode record. So a robot sends its own entry *light* up
the chain and the heavy parts once, straight to the simulator (a ``DetailMsg``), which puts
them back into the decision trace. The record looks as before to its readers.

* :func:`split_entry` (robot): the light entry and the detail (None when nothing is heavy);
  outside ``centralized`` also the observation without the navigating teammates (each of
  them sends its own state), :func:`leader_obs`.
  The light entry's meta gets ``detail_seq``, the number the detail carries too, so the
  simulator matches a detail to exactly one proposal even when one robot proposed twice for
  the same round (a new leader re-opened the rounds).
* :func:`merge_trace` (simulator): a copy of one step's trace with every detail merged into
  the entries it belongs to (also in ``other_traces``); the details that matched no entry (a
  proposal that missed its deadline) come back so the caller keeps them.

>>> from samalm.runtime.messages import Entry
>>> e = Entry(robot=2, round=0, text="T_2", meta={"actor": {"messages": [{"role": "user",
...     "content": "long prompt"}], "answer_text": "{...}", "prompt_tokens": 9}})
>>> light, detail = split_entry(e, keep_text=False, seq=5)
>>> light.meta, light.text
({'actor': {'prompt_tokens': 9}, 'detail_seq': 5}, '')
>>> sorted(detail["actor"])
['answer_text', 'messages']
>>> trace = {"rounds": [{"round": 0, "entries": [{"robot": 2, "round": 0, **light.meta}]}]}
>>> merged, late = merge_trace(trace, [(2, 0, 5, detail)])
>>> merged["rounds"][0]["entries"][0]["actor"]["answer_text"], late
('{...}', [])
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import msgspec

from samalm.runtime.messages import Entry
from samalm.state import Observation

__all__ = ["HEAVY_KEYS", "HEAVY_SECTIONS", "SEQ_KEY", "DetailKey", "expected_details",
           "leader_obs", "merge_trace", "split_entry", "valid_detail"]

HEAVY_SECTIONS = ("actor", "critic")  # the parts of Entry.meta that describe an LLM call
HEAVY_KEYS = ("messages", "answer_text")  # what of them only the record needs
_HEAVY_TYPES: dict[str, type] = {"messages": list, "answer_text": str}
SEQ_KEY = "detail_seq"  # in a light entry's meta: the seq of its detail (stripped on merge)
MISSING_KEY = "detail_missing"  # set in the record on an entry whose detail never came

DetailKey = tuple[int, int, int]  # (robot, round, seq)


def split_entry(entry: Entry, keep_text: bool, seq: int = 0, *, trim_obs: bool = False
                ) -> tuple[Entry, dict[str, Any] | None]:
    """``entry`` without its heavy parts, and those parts (None if it had none).

    ``text`` (the world-model text T_i) is kept only when ``keep_text``: the centralized
    leader prompts with it; everyone else's prompt already holds it. Empty heavy values stay
    in the light entry (nothing to save, and the record keeps its keys even then).
    ``trim_obs``: the observation keeps only what the global critic reads
    (:func:`leader_obs`); the record does not hold entries' observations.
    """
    if trim_obs and entry.obs is not None:
        entry = msgspec.structs.replace(entry, obs=leader_obs(entry.obs))
    meta = dict(entry.meta)
    detail: dict[str, Any] = {}
    for section in HEAVY_SECTIONS:
        part = meta.get(section)
        if not isinstance(part, Mapping):
            continue
        heavy = {k: part[k] for k in HEAVY_KEYS if part.get(k)}
        if heavy:
            detail[section] = heavy
            meta[section] = {k: v for k, v in part.items() if k not in heavy}
    if detail:
        meta[SEQ_KEY] = seq
    light = msgspec.structs.replace(entry, meta=meta, text=entry.text if keep_text else "")
    return light, (detail or None)


def leader_obs(obs: Observation) -> Observation:
    """``obs`` without the navigating teammates: what the leader's global critic reads.

    Every navigating robot's own state reaches the leader in its own entry, so the N - 1
    teammates in each of N observations are the chain's largest redundancy (O(N) per entry,
    O(N^2) entries per round). Arrived and failed teammates stay: they are not in the chain,
    and the critic treats them as parked obstacles (``samalm.core.critics._parked``).
    """
    if all(r.arrived or r.failed for r in obs.robots):
        return obs
    return msgspec.structs.replace(
        obs, robots=tuple(r for r in obs.robots if r.arrived or r.failed))


def valid_detail(detail: Mapping[str, Any]) -> bool:
    """Only the heavy keys of the heavy sections, of their types: a detail may not overwrite
    anything else in the record (a score, a fallback) nor change what a reader finds there."""
    return bool(detail) and all(
        section in HEAVY_SECTIONS and isinstance(part, Mapping) and part
        and all(isinstance(v, _HEAVY_TYPES.get(k, ())) for k, v in part.items())
        for section, part in detail.items())


def _entries(trace: Mapping[str, Any]) -> Iterable[Mapping[str, Any]]:
    """Every entry dict of one trace and of the traces of other leaders kept with it."""
    for t in [trace, *_list(trace.get("other_traces"))]:
        if not isinstance(t, Mapping):
            continue
        for rd in _list(t.get("rounds")):
            if isinstance(rd, Mapping):
                yield from (e for e in _list(rd.get("entries")) if isinstance(e, Mapping))


def _key(entry: Mapping[str, Any]) -> DetailKey | None:
    seq = entry.get(SEQ_KEY)
    robot, rnd = entry.get("robot"), entry.get("round")
    if not all(isinstance(x, int) and not isinstance(x, bool) for x in (seq, robot, rnd)):
        return None
    return (robot, rnd, seq)  # type: ignore[return-value]


def expected_details(trace: Mapping[str, Any]) -> set[DetailKey]:
    """The details the entries of ``trace`` announce (by their ``detail_seq``)."""
    return {k for k in map(_key, _entries(trace)) if k is not None}


def merge_trace(trace: Mapping[str, Any], details: Iterable[tuple[int, int, int, Mapping]]
                ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A copy of ``trace`` with each ``(robot, round, seq, detail)`` merged into its entries.

    ``trace`` is not changed (the copy shares only the values it does not touch). Every
    ``detail_seq`` is removed, so the record has the format it had before details were split
    off; an entry whose detail never came says ``detail_missing``. Returns the copy and the
    details that matched no entry, each as ``{"robot", "round", **detail}``.
    """
    by_key = {(r, n, s): d for r, n, s, d in details}
    used: set[DetailKey] = set()
    merged = _copy_trace(trace, by_key, used)
    late = [{"robot": r, "round": n, **d} for (r, n, s), d in sorted(by_key.items())
            if (r, n, s) not in used]
    return merged, late


def _copy_trace(trace: Mapping[str, Any], by_key: Mapping[DetailKey, Mapping],
                used: set[DetailKey]) -> dict[str, Any]:
    out = dict(trace)
    if isinstance(trace.get("rounds"), list):
        out["rounds"] = [_copy_round(rd, by_key, used) for rd in trace["rounds"]]
    if isinstance(trace.get("other_traces"), list):
        out["other_traces"] = [_copy_trace(t, by_key, used) if isinstance(t, Mapping) else t
                               for t in trace["other_traces"]]
    return out


def _copy_round(rd: Any, by_key: Mapping[DetailKey, Mapping], used: set[DetailKey]) -> Any:
    if not isinstance(rd, Mapping) or not isinstance(rd.get("entries"), list):
        return rd
    return {**rd, "entries": [_merge_entry(e, by_key, used) if isinstance(e, Mapping) else e
                              for e in rd["entries"]]}


def _merge_entry(entry: Mapping[str, Any], by_key: Mapping[DetailKey, Mapping],
                 used: set[DetailKey]) -> dict[str, Any]:
    key = _key(entry)
    out = {k: v for k, v in entry.items() if k != SEQ_KEY}
    if key is None:
        return out
    detail = by_key.get(key)
    if detail is None:
        out[MISSING_KEY] = True
        return out
    used.add(key)
    for section, part in detail.items():
        old = out.get(section)
        # Update the nested dict (a copy): the small fields stay, the heavy ones come back.
        out[section] = {**old, **part} if isinstance(old, Mapping) else dict(part)
    return out


def _list(v: Any) -> list[Any]:
    return v if isinstance(v, list) else []
