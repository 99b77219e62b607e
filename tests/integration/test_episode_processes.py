"""Whole episodes over real processes: router, simulator and one process per robot."""

from __future__ import annotations

import asyncio
import itertools
import json
import signal
import time

import msgspec
import pytest

from samalm.config import load_config
from samalm.runtime.launcher import run_episode, write_config_json
from samalm.runtime.procs import samalm_argv, start_child, stop_children
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import goal_policy
from samalm.sim.records import read_record
from tests.helpers.llm_servers import fake_llm_server, fake_stats
from tests.integration.helpers import wait_state_step

SHORT = ["sim.time_limit=2.5", "runtime.step_deadline_s=5.0", "runtime.round_deadline_s=2.0"]


def _in_process(cfg, seed):
    """The same episode in one process, with the same scripted (goal) actions."""
    env = CrowdEnv(cfg.sim)
    obs = env.reset(seed)
    while not env.done:
        obs, _, _ = env.step({r: goal_policy(obs[r]) for r in env.agents})
    return env.record()


def _start_router(tmp_path):
    """A router of the test's own on a free port (so that the test may kill it)."""
    from samalm.runtime.procs import free_port, wait_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"

    def start():
        c = start_child("router", samalm_argv("router", "--listen", ep),
                        log_path=tmp_path / "router.log")
        assert wait_port("127.0.0.1", port, 20.0)
        return c

    return ep, start


def _start_team(tmp_path, cfg, run, seed):
    """The simulator (recording to ``ep.msgpack``) and one process per robot, by PID."""
    conf = write_config_json(cfg, tmp_path / "cfg.json")
    common = ["--config-json", str(conf), "--run", run]
    path = tmp_path / "ep.msgpack"
    sim = start_child("sim", samalm_argv("sim", *common, "--seed", str(seed), "--record",
                                         str(path)), log_path=tmp_path / "sim.log")
    robots = [start_child(f"r{i}", samalm_argv("robot", *common, "--id", str(i)),
                          log_path=tmp_path / f"r{i}.log") for i in range(cfg.sim.robots)]
    return sim, robots, path


async def test_goal_episode_over_processes_equals_in_process_run(router, tmp_path):
    cfg = load_config("fov360_h5_r3", overrides=["method=goal", *SHORT])
    rec = await run_episode(cfg, 3, run="it-goal", llm_url=None, connect=router,
                            out_dir=tmp_path)
    ref = _in_process(cfg, 3)
    assert rec.status == "completed", rec.error
    assert rec.steps == ref.steps  # every robot and human position, bit for bit
    assert rec.events == ref.events
    assert rec.metrics == ref.metrics
    assert len(rec.decisions) == rec.metrics.steps
    assert (tmp_path / "episode_3.msgpack").exists()


LINKS = [("chain", "chain"), ("fanout", "chain"), ("fanout", "direct")]  # (down, up)


@pytest.mark.parametrize(("downlink", "uplink"), LINKS)
async def test_proposals_travel_up_the_chain_and_decisions_down(router, tmp_path, downlink,
                                                                uplink):
    cfg = load_config("fov360_h5_r3", overrides=["method=samalm", "sim.time_limit=1.0",
                                                 "runtime.step_deadline_s=5.0",
                                                 f"runtime.downlink={downlink}",
                                                 f"runtime.uplink={uplink}"])
    with fake_llm_server(latency=0.0) as url:
        rec = await run_episode(cfg, 0, run=f"it-hops-{downlink}-{uplink}", llm_url=url,
                                connect=router, out_dir=tmp_path)
    assert rec.status == "completed", rec.error
    assert len(rec.decisions) == 4
    for d in rec.decisions:
        chain = d["chain"]
        assert sorted(chain) == [0, 1, 2] and chain[0] == 0 == d["leader"]
        ups = [(h[2], h[3]) for h in d["rounds"][0]["hops"] if h[0] == "bundle"]
        if uplink == "chain":
            # The tail's bundle goes to the middle robot, the middle robot's to the leader.
            assert ups == [(chain[2], chain[1]), (chain[1], chain[0])]
        else:  # each robot's own bundle, straight to the leader, in any order
            assert sorted(ups) == [(r, chain[0]) for r in sorted(chain[1:])]
        # Down: through the middle robot ("chain"), or straight from the leader ("fanout").
        tail = d["commands"][str(chain[2])]
        assert [(h[2], h[3]) for h in tail["hops"]] == (
            [(chain[0], chain[1]), (chain[1], chain[2])] if downlink == "chain"
            else [(chain[0], chain[2])])
        assert sorted(h[3] for h in d["decision_hop0"]) == sorted(
            chain[1:2] if downlink == "chain" else chain[1:])
        assert [(h[2], h[3]) for h in d["commands"][str(chain[1])]["hops"]] == [
            (chain[0], chain[1])]
        assert all(c["source"] == "decision" and c["leader"] == 0
                   for c in d["commands"].values())
        # The leader's round trace holds every robot's proposal, score and the fusion.
        r0 = d["rounds_trace"]["rounds"][0]
        assert sorted(p["robot"] for p in r0["proposals"]) == [0, 1, 2]
        assert r0["z"] is not None and r0["omega"] is not None
        # Every robot's prompt and answer reached the record (they ride with its command).
        for entry in d["rounds"][0]["entries"]:
            assert entry["actor"]["messages"] and entry["actor"]["answer_text"], entry
    # Nothing was dropped: every message went where it belonged (fanout: the leader's own
    # broadcasts do not come back to it). A robot that dropped any logs its exit as a warning.
    for r in (0, 1, 2):
        log = (tmp_path / "logs" / f"it-hops-{downlink}-{uplink}-robot{r}.log").read_text()
        exits = [json.loads(ln) for ln in log.splitlines() if '"robot_exit"' in ln]
        assert all(e["dropped"] == {} for e in exits), (r, exits)


async def test_round_past_its_deadline_still_commands_every_robot(router, tmp_path):
    # The LLM answers after 3 s; a round may take 0.5 s and a step 1.2 s.
    cfg = load_config("fov360_h5_r3", overrides=[
        "method=samalm", "sim.time_limit=0.75", "runtime.step_deadline_s=1.2",
        "runtime.round_deadline_s=0.5", "llm.timeout_s=5.0"])
    with fake_llm_server(latency=3.0) as url:
        t0 = time.monotonic()
        rec = await run_episode(cfg, 0, run="it-deadline", llm_url=url, connect=router,
                                out_dir=tmp_path)
        wall = time.monotonic() - t0
    assert rec.status == "completed", rec.error
    assert rec.metrics.steps == 3 and rec.metrics.missing_commands == 0
    for d in rec.decisions:
        assert sorted(d["commands"]) == ["0", "1", "2"]  # every robot sent its command
        assert d["sim_fallback"] == [] and d["missing"] == []
        assert d["sim"]["wait_s"] < 1.2 + 0.5  # well before the LLM would have answered
        # Each actor gave up at its deadline and used the configured fallback.
        kinds = {v["kind"] for v in d["fallbacks"].values()}
        assert kinds == {"safe_heading"}
    assert wall < 3 * 1.8 + 30  # three bounded steps plus process start-up


@pytest.mark.parametrize("uplink", ["chain", "direct"])
@pytest.mark.parametrize("victim", [0, 1])
async def test_a_killed_robot_leaves_the_chain_and_a_dead_leader_is_replaced(router, tmp_path,
                                                                            victim, uplink):
    cfg = load_config("fov360_h5_r3", overrides=[
        "method=samalm", "sim.time_limit=3.0", "runtime.step_deadline_s=3.0",
        "runtime.round_deadline_s=1.5", f"runtime.uplink={uplink}"])
    run = f"it-kill{victim}-{uplink}"
    with fake_llm_server(latency=0.15) as url:
        cfg = msgspec.structs.replace(cfg, llm=msgspec.structs.replace(cfg.llm, base_url=url),
                                      zenoh=msgspec.structs.replace(cfg.zenoh, connect=router))
        sim, robots, path = _start_team(tmp_path, cfg, run, 0)
        try:
            await wait_state_step(router, run, 3)
            robots[victim].signal(signal.SIGKILL)
            assert await sim.wait(60.0) == 0, sim.log_tail()
            for r in robots[:victim] + robots[victim + 1:]:  # they leave on the result
                assert await r.wait(10.0) == 0, r.log_tail()
        finally:
            await stop_children([sim, *robots])
        assert fake_stats(url)["requests"] > 0
    rec = read_record(path)
    failed = [e for e in rec.events if e.kind == "robot_failed"]
    assert [e.robot for e in failed] == [victim]
    after = [d for d in rec.decisions if d["step"] > failed[0].step]
    assert after, "the episode went on after the robot died"
    leader = 1 if victim == 0 else 0
    survivors = sorted(str(r) for r in range(3) if r != victim)
    assert all(d["leader"] == leader and victim not in d["chain"] for d in after)
    assert all(sorted(d["commands"]) == survivors for d in after)
    assert all(c["source"] == "decision" for d in after for c in d["commands"].values())
    assert rec.decisions[0]["leader"] == 0


@pytest.mark.parametrize("method", ["ablation", "centralized", "orca"])
async def test_other_methods_run_through_the_same_runtime(router, tmp_path, method):
    cfg = load_config("fov360_h5_r3", overrides=[f"method={method}", "sim.time_limit=0.75",
                                                 "runtime.step_deadline_s=5.0"])
    with fake_llm_server(latency=0.0) as url:
        rec = await run_episode(cfg, 1, run=f"it-{method}", llm_url=url, connect=router,
                                out_dir=tmp_path)
    assert rec.status == "completed", rec.error
    assert rec.metrics.missing_commands == 0
    for d in rec.decisions:
        assert d["method"] == method
        assert all(c["source"] == "decision" for c in d["commands"].values())
        if method == "centralized":
            assert d["central"]["actor"]["messages"]
        else:
            assert "rounds_trace" not in d  # no critics, first proposal executed


@pytest.mark.parametrize(("downlink", "uplink"), LINKS)
async def test_requery_travels_down_with_feedback_and_back_up(router, tmp_path, downlink,
                                                              uplink):
    # z_th = 100: any penalty triggers a re-query (seed 0 has a human inside robot 1's social
    # distance at step 0, hand-checked: local score 95).
    cfg = load_config("fov360_h10_r5", overrides=[
        "method=samalm", "critic.z_th=100", "critic.round_limit=1", "sim.time_limit=0.5",
        "runtime.step_deadline_s=5.0", f"runtime.downlink={downlink}",
        f"runtime.uplink={uplink}"])
    with fake_llm_server(latency=0.0) as url:
        rec = await run_episode(cfg, 0, run=f"it-requery-{downlink}-{uplink}", llm_url=url,
                                connect=router, out_dir=tmp_path)
    assert rec.status == "completed", rec.error
    d = rec.decisions[0]
    chain = d["chain"]
    rt = d["rounds_trace"]
    assert len(rt["rounds"]) == 2 and rt["stop_reason"] == "round_limit"
    # No robot sat out its hop deadline (seconds here) in the re-query round.
    assert rt["rounds"][1]["duration_s"] < 1.0, rt["rounds"][1]["duration_s"]
    r0 = rt["rounds"][0]
    low = sorted(p["robot"] for p in r0["proposals"] if p["score"] < r0["z"])
    assert low and d["rounds"][1]["requested"] == low
    hops = [(h[0], h[2], h[3]) for h in d["rounds"][1]["hops"]]
    down = ([("requery", a, b) for a, b in itertools.pairwise(chain)] if downlink == "chain"
            else [("requery", chain[0], b) for b in chain[1:]])
    up = [("bundle", b, a) for a, b in reversed(list(itertools.pairwise(chain)))]
    if uplink == "direct":  # only the robots asked answer, each straight to the leader
        up = [("bundle", r, chain[0]) for r in low if r != chain[0]]
    assert sorted(h for h in hops if h[0] == "requery") == sorted(down)
    if downlink == "chain":  # fanout: the hops are recorded as they arrive
        assert [h for h in hops if h[0] == "bundle"] == up
    else:
        assert sorted(h for h in hops if h[0] == "bundle") == sorted(up)
    reasons = {e["robot"]: e["reason"] for e in d["rounds"][0]["entries"]}
    for e in d["rounds"][1]["entries"]:
        prompt = e["actor"]["messages"][-1]["content"]
        assert reasons[e["robot"]] in prompt  # D_i = [R_i, R̄] reached the actor
        assert rt["rounds"][0]["global_reason"] in prompt


async def test_garbage_on_every_key_changes_nothing(router, tmp_path):
    """Random bytes, wrong versions and spoofed commands are dropped; the run is unchanged."""
    import random

    from samalm.config import ZenohConfig
    from samalm.runtime.keys import Keys
    from samalm.runtime.messages import CmdMsg, Codec
    from samalm.runtime.transport import Transport
    from samalm.state import Velocity
    from tests.helpers.wire import with_other_version

    cfg = load_config("fov360_h5_r3", overrides=["method=goal", *SHORT])
    run = "it-garbage"
    k = Keys(run)
    keys = [k.obs(0), k.obs(1), k.cmd(0), k.cmd(2), k.chain(0, 1), k.chain(1, 0), k.chain(2, 1),
            k.trace(0),
            k.state, k.result(3)]
    codec = Codec()
    # robot 1's command on robot 2's key, and a newer protocol version:
    spoof = codec.encode(CmdMsg(episode=3, step=0, robot=1, action=Velocity(1.0, 0.0)))
    newer = with_other_version(codec.encode(CmdMsg(episode=3, step=0, robot=0,
                                                   action=Velocity(1.0, 0.0))))
    assert newer != codec.encode(CmdMsg(episode=3, step=0, robot=0, action=Velocity(1.0, 0.0)))
    rng = random.Random(7)
    t = await Transport.open(ZenohConfig(connect=router))
    stop = asyncio.Event()

    async def spray():
        while not stop.is_set():
            for key in keys:
                t.publish(key, rng.randbytes(rng.randint(0, 64)))
            t.publish(k.cmd(2), spoof)
            t.publish(k.cmd(0), newer)
            await asyncio.sleep(0.005)

    task = asyncio.create_task(spray())
    try:
        rec = await run_episode(cfg, 3, run=run, llm_url=None, connect=router, out_dir=tmp_path)
    finally:
        stop.set()
        await task
        await t.close()
    ref = _in_process(cfg, 3)
    assert rec.status == "completed", rec.error
    assert rec.steps == ref.steps and rec.events == ref.events
    sim_log = json.loads((tmp_path / "logs" / f"{run}-sim.log").read_text().splitlines()[-1])
    dropped = sim_log["dropped"]
    assert dropped["malformed"] > 0 and dropped["sender"] > 0 and dropped["version"] > 0
    robot_log = (tmp_path / "logs" / f"{run}-robot0.log").read_text().splitlines()[-1]
    assert json.loads(robot_log)["dropped"]["malformed"] > 0


async def test_router_restart_mid_episode_fails_nobody(tmp_path):
    ep, router = _start_router(tmp_path)
    r1 = router()
    # ORCA robots avoid each other: with the goal policy, which steps the outage hits
    # changed the paths enough that two robots collided right after it, ending the episode.
    cfg = load_config("fov360_h5_r3", overrides=["method=orca", "sim.time_limit=6.0",
                                                 "runtime.step_deadline_s=1.0"])
    cfg = msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(cfg.zenoh, connect=[ep]))
    sim, robots, path = _start_team(tmp_path, cfg, "it-restart", 4)
    r2 = None
    try:
        await wait_state_step([ep], "it-restart", 2)
        r1.signal(signal.SIGKILL)
        await r1.wait(5.0)
        r2 = router()
        assert await sim.wait(90.0) == 0, sim.log_tail()
    finally:
        await stop_children([sim, *robots, r1, *([r2] if r2 else [])])
    rec = read_record(path)
    assert rec.status == "completed"
    assert [e for e in rec.events if e.kind == "robot_failed"] == []
    # The outage cost a few steps of missing commands (each bounded by the step deadline),
    # then every robot was back.
    # A navigating robot without its command: the sim's fallback, or missing.
    gaps = [d["step"] for d in rec.decisions if d["sim_fallback"] or d["missing"]]
    assert 1 <= len(gaps) <= 4, gaps
    after = [d for d in rec.decisions if d["step"] > max(gaps)]
    assert len(after) >= 3, (gaps, len(after))
    assert all(d["commands"] and not (d["sim_fallback"] or d["missing"]) for d in after)


async def test_a_batch_of_episodes_with_one_set_of_processes(router, tmp_path):
    from samalm.runtime.launcher import run_episodes

    cfg = load_config("fov360_h5_r3", overrides=["method=goal", *SHORT])
    recs = await run_episodes(cfg, [5, 2, 9], run="it-batch", llm_url=None, connect=router,
                              out_dir=tmp_path)
    assert [r.seed for r in recs] == [5, 2, 9]
    for r in recs:
        ref = _in_process(cfg, r.seed)
        assert r.status == "completed", r.error
        assert r.steps == ref.steps and r.events == ref.events
        assert (tmp_path / f"episode_{r.seed}.msgpack").exists()
    # One simulator and one process per robot served all three episodes.
    assert sorted(p.name for p in (tmp_path / "logs").iterdir()) == [
        "it-batch-robot0.log", "it-batch-robot1.log", "it-batch-robot2.log", "it-batch-sim.log"]


async def test_peers_link_directly_so_a_router_killed_mid_episode_costs_nothing(tmp_path):
    """``zenoh.mode = "peer"``: the processes find each other through the router, then talk
    over their own links. In client mode the same outage costs steps (the test above)."""
    from samalm.runtime import launcher

    ep, start_router = _start_router(tmp_path)
    router = start_router()
    cfg = load_config("fov360_h5_r3", overrides=["method=samalm", "sim.time_limit=3.0",
                                                 "runtime.step_deadline_s=3.0"])
    with fake_llm_server(latency=0.15) as url:  # ~0.2 s per step: the kill lands mid-episode
        cfg = msgspec.structs.replace(
            cfg, llm=msgspec.structs.replace(cfg.llm, base_url=url),
            zenoh=launcher.process_zenoh(msgspec.structs.replace(cfg.zenoh, mode="peer"), [ep]))
        sim, robots, path = _start_team(tmp_path, cfg, "it-peer", 4)
        try:
            await wait_state_step([ep], "it-peer", 2)
            router.signal(signal.SIGKILL)
            assert await router.wait(5.0) is not None
            killed_at = time.time()
            assert await sim.wait(90.0) == 0, sim.log_tail()
            for r in robots:
                assert await r.wait(10.0) == 0, r.log_tail()
        finally:
            await stop_children([sim, *robots, router])
    rec = read_record(path)
    assert rec.status == "completed"
    assert [e for e in rec.events if e.kind == "robot_failed"] == []
    assert rec.metrics.missing_commands == 0
    walls = [h[4] for d in rec.decisions for c in d["commands"].values() for h in c["hops"]]
    assert sum(w > killed_at for w in walls) >= 5 * 2, "too few decisions after the kill"
    for d in rec.decisions:
        assert sorted(d["commands"]) == ["0", "1", "2"] and d["sim_fallback"] == []
        assert all(c["source"] == "decision" for c in d["commands"].values())
