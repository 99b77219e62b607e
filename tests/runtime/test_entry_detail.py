"""Light chain entries: the heavy parts go to the simulator apart and come back in the record.

No processes: the pure split/merge helpers, and the simulator's detail handler fed payloads
through its own Codec (the transport is never used by the code under test).
"""

from __future__ import annotations

import asyncio
import doctest
import importlib
import time

import msgspec
import pytest

from samalm.config import load_config
from samalm.core.critics import CriticParams, global_critic
from samalm.core.world_model import build_world_model, render_text
from samalm.llm.actor import ActorResult, result_trace
from samalm.llm.prompts import actor_messages
from samalm.runtime.detail_merge import (
    MISSING_KEY,
    SEQ_KEY,
    expected_details,
    leader_obs,
    merge_trace,
    split_entry,
    valid_detail,
)
from samalm.runtime.leader import entry_trace
from samalm.runtime.messages import Codec, DetailMsg, Entry
from samalm.runtime.sim_node import TRACE_WAIT_S, SimNode
from samalm.sim.env import CrowdEnv
from samalm.state import Velocity

CFG = load_config("fov360_h5_r3", overrides=["method=samalm"])


def _entry(robot: int = 1, rnd: int = 0, *, critic: bool = True) -> Entry:
    """An entry as RobotAgent.propose makes it: real observation, world text and prompt."""
    obs = CrowdEnv(CFG.sim).reset(0)[robot]
    text = render_text(build_world_model(obs, None, hints=True))
    msgs = actor_messages(obs, text)
    res = ActorResult(action=Velocity(0.5, 0.1), reasoning="go", messages=msgs,
                      answer_text='{"vx": 0.5, "vy": 0.1, "reasoning": "go"}',
                      prompt_tokens=900, completion_tokens=30, latency_s=0.01)
    meta: dict = {"actor": result_trace(res), "wall_s": 0.02}
    if critic:
        meta["critic"] = {"mode": "hybrid", "messages": msgs[-1:], "rule_score": 95.0,
                          "answer_text": '{"reason": "fine"}', "source": "llm"}
    return Entry(robot=robot, round=rnd, obs=obs if rnd == 0 else None, text=text,
                 action=Velocity(0.5, 0.1), score=95.0, reason="ok", penalties=[],
                 suggested=Velocity(0.4, 0.1), meta=meta)


@pytest.mark.parametrize("name", ["chain", "detail_merge", "keys", "launcher", "messages"])
def test_docstring_examples(name):
    mod = importlib.import_module(f"samalm.runtime.{name}")
    result = doctest.testmod(mod)
    assert result.attempted > 0 and result.failed == 0


# --- split -----------------------------------------------------------------------------------


def test_split_moves_prompt_and_answers_out_of_the_chain_entry():
    e = _entry()
    light, detail = split_entry(e, keep_text=False, seq=7)
    assert detail is not None
    for section in ("actor", "critic"):
        assert "messages" not in light.meta[section]
        assert "answer_text" not in light.meta[section]
        assert detail[section]["messages"] == e.meta[section]["messages"]
        assert detail[section]["answer_text"] == e.meta[section]["answer_text"]
    # Everything the leader reads is still there.
    assert light.meta["actor"]["prompt_tokens"] == 900
    assert light.meta["actor"]["fallback_used"] is None and light.meta["wall_s"] == 0.02
    assert light.meta["critic"]["rule_score"] == 95.0 and light.meta[SEQ_KEY] == 7
    assert (light.action, light.score, light.reason, light.suggested, light.obs) == (
        e.action, e.score, e.reason, e.suggested, e.obs)
    assert light.text == "" and e.text  # the world text is in the prompt already
    c = Codec()
    full, small = len(msgspec.msgpack.encode(e)), len(msgspec.msgpack.encode(light))
    assert small < full / 2, (small, full)
    # Without the observation (re-query rounds) the entry shrinks to a few hundred bytes.
    lr1, _ = split_entry(_entry(rnd=1), keep_text=False, seq=8)
    assert len(msgspec.msgpack.encode(lr1)) < len(msgspec.msgpack.encode(_entry(rnd=1))) / 5
    # A DetailMsg carrying it fits the codec and round-trips.
    msg = DetailMsg(episode=0, step=3, round=0, robot=1, seq=7, detail=detail)
    assert c.decode(c.encode(msg), (DetailMsg,)) == msg


def test_centralized_keeps_the_text_and_entries_without_calls_give_no_detail():
    e = Entry(robot=0, round=0, text="T_0", meta={})
    light, detail = split_entry(e, keep_text=True, seq=1)
    assert detail is None and light == e  # no detail_seq either: nothing to wait for
    goal = Entry(robot=0, round=0, action=Velocity(1, 0), meta={"policy": "goal"})
    assert split_entry(goal, keep_text=False) == (goal, None)
    # A failed call's empty prompt stays (the record keeps its keys), nothing is sent.
    failed = Entry(robot=0, round=0, meta={"actor": {"messages": [], "answer_text": "",
                                                     "fallback_used": "hold"}})
    assert split_entry(failed, keep_text=False) == (failed, None)


def test_trimmed_observations_give_the_leader_the_same_global_critique():
    cfg = load_config("fov360_h10_r5")
    obs = CrowdEnv(cfg.sim).reset(3)
    # Robot 4 arrived: it leaves the chain but stays an obstacle in its teammates' views.
    obs = {r: msgspec.structs.replace(o, robots=tuple(
        msgspec.structs.replace(t, arrived=True) if t.id == 4 else t for t in o.robots))
        for r, o in obs.items() if r != 4}
    params = CriticParams.from_config(cfg.critic, cfg.sim)
    # Actions that bring robots together, so the pair clauses have something to find.
    acts = {r: Velocity(-o.me.px / 4, -o.me.py / 4) for r, o in obs.items()}
    for t in (1.0, 35.0):  # also past the time clause
        full = global_critic([(obs[r], acts[r]) for r in obs], t, params, suggest=True)
        trim = global_critic([(leader_obs(obs[r]), acts[r]) for r in obs], t, params,
                             suggest=True)
        assert trim == full
    assert full.penalties  # the comparison was not vacuous
    assert [t.id for t in leader_obs(obs[0]).robots] == [4]
    # a failed teammate stays too: it has no entry, and the critic stands it where it stopped
    gone = msgspec.structs.replace(obs[0], robots=tuple(
        msgspec.structs.replace(t, failed=True) if t.id == 2 else t for t in obs[0].robots))
    assert [t.id for t in leader_obs(gone).robots] == [2, 4]
    e = Entry(robot=0, round=0, obs=obs[0], action=acts[0])
    light, detail = split_entry(e, keep_text=False, trim_obs=True)
    assert light.obs == leader_obs(obs[0]) and detail is None
    assert split_entry(e, keep_text=True)[0].obs == obs[0]  # centralized: untouched


def test_valid_detail_accepts_only_the_heavy_keys():
    assert valid_detail({"actor": {"messages": [], "answer_text": "x"}})
    assert valid_detail({"critic": {"answer_text": "x"}})
    assert not valid_detail({})
    assert not valid_detail({"actor": {"fallback_used": "hold"}})  # may not rewrite a figure
    assert not valid_detail({"score": {"messages": []}})
    assert not valid_detail({"actor": "messages"})
    assert not valid_detail({"actor": {}})
    assert not valid_detail({"actor": {"messages": "not a list"}})
    assert not valid_detail({"critic": {"answer_text": 3}})


# --- merge -----------------------------------------------------------------------------------


def _trace(entries: list[Entry]) -> dict:
    """One step's trace as leader.lead_step lays it out."""
    by_round: dict[int, list[Entry]] = {}
    for e in entries:
        by_round.setdefault(e.round, []).append(e)
    return {"step": 4, "leader": 0, "rounds": [
        {"round": r, "requested": [e.robot for e in es],
         "entries": [entry_trace(e) for e in es], "missed": [], "hops": []}
        for r, es in sorted(by_round.items())]}


def test_merge_gives_back_the_record_of_the_unsplit_entries():
    full = [_entry(0), _entry(1), _entry(2, critic=False), _entry(1, rnd=1)]
    split = [split_entry(e, keep_text=False, seq=i) for i, e in enumerate(full)]
    light_trace = _trace([lt for lt, _ in split])
    frozen = msgspec.json.encode(light_trace)
    details = [(e.robot, e.round, i, d) for i, (e, (_, d)) in enumerate(zip(full, split,
                                                                             strict=True))]
    merged, late = merge_trace(light_trace, details)
    assert merged == _trace(full) and late == []  # the record format is unchanged
    assert msgspec.json.encode(light_trace) == frozen  # the input trace was not touched
    entry = merged["rounds"][0]["entries"][1]
    assert entry["actor"]["messages"] and entry["actor"]["answer_text"]


def test_merge_other_traces_late_and_missing_details():
    a, b = _entry(0), _entry(1)
    (la, da), (_, db) = split_entry(a, False, seq=0), split_entry(b, False, seq=1)
    lb2, db2 = split_entry(_entry(1), False, seq=2)  # robot 1 proposed round 0 again
    trace = _trace([la, lb2])
    trace["other_traces"] = [_trace([la])]
    merged, late = merge_trace(trace, [(0, 0, 0, da), (1, 0, 1, db), (1, 0, 2, db2),
                                       (2, 1, 9, da)])
    # Robot 0's detail reached both leaders' traces; robot 1's matched by its seq.
    assert merged["other_traces"][0]["rounds"][0]["entries"][0]["actor"]["messages"]
    assert merged["rounds"][0]["entries"][1] == entry_trace(_entry(1))
    # The first proposal of robot 1 and an unmatched round are kept, not lost.
    assert [(d["robot"], d["round"]) for d in late] == [(1, 0), (2, 1)]
    assert late[0]["actor"] == db["actor"]
    # A detail that never came: the entry says so, and still has no detail_seq.
    merged, late = merge_trace(trace, [])
    e0 = merged["rounds"][0]["entries"][0]
    assert e0[MISSING_KEY] is True and SEQ_KEY not in e0 and late == []
    assert expected_details(trace) == {(0, 0, 0), (1, 0, 2)}
    assert merge_trace({}, []) == ({}, [])


# --- the simulator's handler -----------------------------------------------------------------


def _sim() -> SimNode:
    node = SimNode(CFG, "t-detail", transport=None, seed=5)  # type: ignore[arg-type]
    node.begin(5)
    return node


def _payload(node: SimNode, **kw) -> bytes:
    fields = dict(episode=5, step=0, round=0, robot=1, seq=0,
                  detail={"actor": {"messages": [{"role": "user", "content": "x"}]}})
    fields.update(kw)
    return node.codec.encode(DetailMsg(**fields))


def test_sim_drops_and_counts_bad_details():
    node = _sim()
    k = node.keys
    node._on_detail(k.detail(1), _payload(node))
    node._on_detail(k.detail(2), _payload(node))  # robot 2 speaking for robot 1
    node._on_detail(k.detail(9), _payload(node, robot=9))  # no such robot
    node._on_detail(k.detail(1), _payload(node, episode=4))  # an earlier episode
    node._on_detail(k.detail(1), _payload(node, step=50))  # a step not run
    node._on_detail(k.detail(1), _payload(node, seq=1, detail={"actor": {"ok": False}}))
    node._on_detail(k.detail(1), _payload(node))  # the same one again
    node._on_detail(k.detail(1), b"\x00garbage")
    node._on_detail(k.detail(1), node.codec.encode(DetailMsg(
        episode=5, step=0, round=0, robot=1, seq=3, detail={})))
    assert node.codec.dropped == {"sender": 2, "episode": 1, "stale": 1, "malformed": 3,
                                  "duplicate": 1}
    assert list(node.details[0]) == [(1, 0, 0)]
    # Bounded: robots x (round limit + 2) per step, the rest is a flood.
    cap = len(node.env.robot_types) * (CFG.critic.round_limit + 2)
    for seq in range(1, cap + 5):
        node._on_detail(k.detail(0), _payload(node, robot=0, seq=seq))
    assert len(node.details[0]) == cap and node.codec.dropped["flood"] == 5
    node.begin(6)
    assert node.details == {}


def test_sim_record_holds_the_merged_details_and_the_late_ones():
    node = _sim()
    full = _entry(1)
    light, detail = split_entry(full, keep_text=False, seq=0)
    node.traces[0] = _trace([light])
    node.step_info[0] = {"commands": {}}
    node._on_detail(node.keys.detail(1), _payload(node, detail=detail))
    node._on_detail(node.keys.detail(1), _payload(node, round=1, seq=1, detail=detail))
    [d] = node.recent_decisions()
    assert d["rounds"][0]["entries"] == [entry_trace(full)]
    assert d["late_details"] == [{"robot": 1, "round": 1, **detail}]
    assert d["commands"] == {}


def test_sim_spills_finished_steps_and_writes_the_same_record_bytes(tmp_path):
    """Steps that fell out of the window in which their traces and details may still come
    go to the spill file as they finish (a long episode holds none of them in memory), and
    the record is byte for byte the one built from every step at the end."""
    from samalm.sim.policies import goal_policy
    from samalm.sim.records import encode_record, read_record

    # A wide arena, so that nobody arrives or collides within the 20 steps.
    cfg = load_config("fov360_h5_r3", overrides=["method=samalm", "sim.circle_radius=30",
                                                 "sim.time_limit=60"])
    node, unspilled = (SimNode(cfg, "t-detail", transport=None, seed=5)  # type: ignore[arg-type]
                       for _ in range(2))
    node.begin(5, spill_dir=tmp_path)
    unspilled.begin(5)
    light, detail = split_entry(_entry(1), keep_text=False, seq=0)
    steps = 20  # past 15 entries: the spliced array needs a 3-byte header
    for step in range(steps):
        for n in (node, unspilled):
            n.traces[step] = {**_trace([light]), "step": step}
            n.step_info[step] = {"commands": {}, "sim": {"wait_s": 0.01 * step}}
            n._on_detail(n.keys.detail(1), _payload(n, step=step, detail=detail))
        # After step k the window is k - 2 .. k + 1 (1 + 2 x decision_period steps back).
        spilled = max(0, step - 3)
        assert node.spill.count == spilled
        assert sorted(node.traces) == sorted(node.details) == list(range(spilled, step + 1))
        for n in (node, unspilled):
            n.obs, _, _ = n.env.step({r: goal_policy(o) for r, o in n.obs.items()})
            if n.env.done:
                pytest.fail(f"episode ended at step {step}")
        node._spill_old_steps()  # what _step does after each physics step
    assert node.spill.count == steps - 3 and unspilled.spill.count == 0
    assert len(node.recent_decisions()) == 3
    # A detail of a spilled step is stale now, as it was before spilling existed.
    node._on_detail(node.keys.detail(1), _payload(node, step=1, seq=1, detail=detail))
    assert node.codec.dropped["stale"] == 1
    want = encode_record(unspilled.env.record(unspilled.recent_decisions(), status="completed",
                                              name=cfg.name, config=msgspec.to_builtins(cfg)))
    for n, name in ((node, "spilled.msgpack"), (unspilled, "unspilled.msgpack")):
        metrics = n.write_record(tmp_path / name, status="completed", error="")
        assert (tmp_path / name).read_bytes() == want, name
        assert metrics == read_record(tmp_path / name).metrics
    rec = read_record(tmp_path / "spilled.msgpack")
    assert [d["step"] for d in rec.decisions] == list(range(steps))
    assert rec.decisions[4]["rounds"][0]["entries"][0]["actor"]["messages"]  # merged back
    node.spill.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spilled.msgpack",
                                                          "unspilled.msgpack"]


@pytest.mark.parametrize("announced", [False, True])
async def test_finish_traces_waits_for_announced_details_only(announced):
    node = _sim()
    node.step_info[0] = {"commands": {"1": {"source": "decision"}}}
    light, detail = split_entry(_entry(1), keep_text=False, seq=0)
    if not announced:
        light, detail = msgspec.structs.replace(light, meta={"policy": "goal"}), None
    node.traces[0] = _trace([light])
    if detail is not None:  # arrives a little after the trace
        asyncio.get_running_loop().call_later(
            0.05, node._on_detail, node.keys.detail(1), _payload(node, detail=detail))
    t0 = time.monotonic()
    await node.finish_traces()
    waited = time.monotonic() - t0
    assert waited < TRACE_WAIT_S * 0.8
    if announced:
        assert waited >= 0.04 and (1, 0, 0) in node.details[0]
    # A detail that never comes costs at most the bound.
    node.details.clear()
    t0 = time.monotonic()
    await node.finish_traces()
    assert time.monotonic() - t0 < TRACE_WAIT_S + 0.3
