"""Fuzz a live run: random bytes, cut and bit-flipped messages, wrong versions, wrong kinds,
oversized payloads and valid-but-wrong messages (unknown senders, spoofed keys, far-future
steps, another episode's result) on every key the processes subscribe to, published from a
separate Zenoh session of the test process while a ``samalm`` episode (chain, rounds, fake LLM)
runs. The episode completes, every robot commands every step, no handler raises, and the drop
counters (logged by each process at exit) show what was dropped and why.

(tests/integration covers short random bytes on a ``goal`` run; this one drives the chain
protocol and the valid-but-wrong cases.)
"""

from __future__ import annotations

import asyncio
import json
import random
from collections import Counter
from pathlib import Path

import msgspec
import pytest

from samalm.config import ZenohConfig
from samalm.runtime.keys import Keys
from samalm.runtime.messages import (
    MAX_BYTES,
    BundleMsg,
    CmdMsg,
    Codec,
    DecisionMsg,
    DetailMsg,
    Entry,
    ObsMsg,
    RequeryMsg,
    ResultMsg,
    StateMsg,
    TeamMember,
    TraceMsg,
)
from samalm.runtime.transport import Transport
from samalm.sim.env import CrowdEnv
from samalm.state import Velocity
from tests.faults.helpers import Episode, StateWatcher, short_config, with_llm
from tests.helpers.llm_servers import fake_llm_server
from tests.helpers.wire import with_other_version

pytestmark = pytest.mark.slow

RUN = "fz-fuzz"
SEED = 3


OLD = -10**9  # the step of every template: a flipped bit keeps it far from any real step
FOREIGN = 999  # the episode of the state and result templates
SPOOF = "spoofed answer"  # must never reach the record
FORGED = Velocity(0.987, -0.123)  # a forged decision's velocity: must never be executed


def _mk(cls: type, **kw: object) -> msgspec.Struct:
    """A message of this episode (``episode`` is filled in where the schema has it)."""
    if "episode" in cls.__struct_fields__:
        kw.setdefault("episode", SEED)
    return cls(**kw)


def _templates(cfg) -> list[msgspec.Struct]:
    """One well-formed message of every kind, of another episode or a long-gone step.

    Forged messages that are right in every field (key, sender, step, episode) are what only
    the router's access control stops (tests/faults/test_security.py); these are not.
    """
    env = CrowdEnv(cfg.sim)
    obs = env.reset(SEED)
    team = tuple(TeamMember(r, o.me.px, o.me.py) for r, o in obs.items())
    e = Entry(robot=1, round=0, obs=obs[1], action=Velocity(0.5, 0.0), score=90.0)
    return [
        _mk(ObsMsg, step=OLD, obs=obs[0], team=team, step_deadline_s=1.0),
        _mk(CmdMsg, step=OLD, robot=0, action=Velocity(0.3, 0.1)),
        _mk(BundleMsg, step=OLD, round=0, sender=1, entries=(e,), hops=()),
        _mk(RequeryMsg, step=OLD, round=1, sender=0, chain=(0, 1, 2), requested=(1,),
            feedback={}, hops=()),
        _mk(DecisionMsg, step=OLD, sender=0, leader=0, chain=(0, 1, 2),
            actions={1: Velocity(0.1, 0.1)}, hops=()),
        _mk(TraceMsg, step=OLD, sender=0, trace={"x": 1}),
        _mk(StateMsg, episode=FOREIGN, step=OLD, time=0.0, done=False, robots=team, humans=()),
        _mk(ResultMsg, episode=FOREIGN, status="completed", metrics={}, record=""),
        _mk(DetailMsg, step=OLD, round=0, robot=1, seq=0,
            detail={"actor": {"messages": [], "answer_text": "{}"}}),
    ]


def _wrong_but_valid(k: Keys, step: int, obs_by_robot) -> list[tuple[str, msgspec.Struct]]:
    """Well-formed messages that must be refused: spoofed, unknown or stale senders."""
    far = step + 10_000
    return [
        (k.cmd(2), _mk(CmdMsg, step=step, robot=1, action=Velocity(1.0, 0.0))),  # 1 speaks for 2
        (k.cmd(9), _mk(CmdMsg, step=step, robot=9, action=Velocity(1.0, 0.0))),  # no such robot
        (k.chain(0, 42), _mk(BundleMsg, step=step, round=0, sender=42, entries=(), hops=())),
        (k.chain(1, 1), _mk(BundleMsg, step=step, round=0, sender=1, entries=(), hops=())),  # self
        # Every robot gets a sender it must refuse (itself), so no counter depends on luck.
        (k.chain(2, 2), _mk(BundleMsg, step=step, round=0, sender=2, entries=(), hops=())),
        # Robot 1 sending as the leader (robot 0) on its own key: the key names the sender.
        (k.chain(2, 1), _mk(DecisionMsg, step=step, sender=0, leader=0, chain=(0, 1, 2),
                            actions={2: FORGED}, hops=())),
        # The same on the broadcast key, which every robot takes a decision from.
        (k.chain_all(1), _mk(DecisionMsg, step=step, sender=0, leader=0, chain=(0, 1, 2),
                             actions={2: FORGED}, hops=())),
        (k.chain(1, 0), _mk(BundleMsg, step=far, round=0, sender=0, entries=(), hops=())),
        (k.chain(2, 0), _mk(DecisionMsg, step=far, sender=0, leader=0, chain=(0, 1, 2),
                            actions={2: Velocity(0.0, 0.0)}, hops=())),
        (k.chain(2, 0), _mk(DecisionMsg, step=max(0, step - 3), sender=0, leader=0,
                            chain=(0, 1, 2), actions={2: Velocity(0.0, 0.0)}, hops=())),  # stale
        (k.trace(77), _mk(TraceMsg, step=step, sender=77, trace={"spoof": True})),
        (k.trace(1), _mk(TraceMsg, step=step, sender=0, trace={"spoof": True})),  # 1 as 0
        (k.obs(1), _mk(ObsMsg, step=far, obs=obs_by_robot[0], team=(),
                       step_deadline_s=1.0)),  # robot 0's observation on robot 1's key
        (k.result(999), _mk(ResultMsg, episode=999, status="completed", metrics={}, record="")),
        (k.detail(2), _mk(DetailMsg, step=step, round=0, robot=1, seq=0,  # 1 speaks for 2
                          detail={"actor": {"answer_text": SPOOF}})),
        (k.detail(1), _mk(DetailMsg, step=step, round=0, robot=1, seq=0,  # not prompt/answer
                          detail={"actor": {"action": [9.0, 9.0], "answer_text": SPOOF}})),
    ]


def _mutations(rng: random.Random, valid: list[bytes], *, started: bool) -> list[bytes]:
    """Random bytes; once the episode runs, cut and bit-flipped templates too (before step 0
    a forged observation of another episode would be taken for the robot's first)."""
    out = [rng.randbytes(rng.randint(0, 2048)) for _ in range(3)]
    if not started:
        return out
    for i in rng.sample(range(len(valid)), 3):
        raw = valid[i]
        out.append(raw[: rng.randint(0, len(raw) - 1)])  # cut
        if i == 0:
            continue  # a flipped episode number would pass for the simulator starting anew
        b = bytearray(raw)
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        out.append(bytes(b))  # flipped bits: malformed, or valid with odd values
    return out


def _counters(log: Path, event: str) -> dict[str, int]:
    for line in reversed(log.read_text().splitlines()):
        if f'"{event}"' in line:
            return json.loads(line)["dropped"]
    raise AssertionError(f"{log.name}: no {event} line:\n{log.read_text()[-1500:]}")


async def test_fuzz_every_key_of_a_live_samalm_run(router, tmp_path, figure):
    cfg = short_config("fov360_h5_r3", "method=samalm", "sim.time_limit=3.0",
                       "runtime.step_deadline_s=3.0", "runtime.round_deadline_s=1.5")
    k = Keys(RUN)
    codec = Codec()
    valid = [codec.encode(m) for m in _templates(cfg)]
    wrong_version = [with_other_version(raw) for raw in valid]
    assert all(w != v for w, v in zip(wrong_version, valid, strict=True))
    obs0 = CrowdEnv(cfg.sim).reset(SEED)
    keys = [k.obs(r) for r in range(3)] + [k.chain(r, (r + 1) % 3) for r in range(3)] + [
        k.cmd(r) for r in range(3)] + [k.chain_all(0), k.trace(0), k.state, k.result(SEED)]
    # The detail keys get the well-formed spoofs of _wrong_but_valid (their decoding is the
    # codec's, fuzzed on the other keys); spraying them too overloads a 2-core VM.
    rng = random.Random(11)
    sent: Counter[str] = Counter()
    stop = asyncio.Event()
    watcher_state: dict[str, int] = {"step": 0}

    spray = await Transport.open(ZenohConfig(connect=router))

    async def sprayer() -> None:
        oversized = b"\x00" * (MAX_BYTES + 1)
        oversized_steps: set[int] = set()
        while not stop.is_set():
            step = watcher_state["step"]
            if step >= 1 and step % 2 and sent["oversized"] < 4 * len(keys) \
                    and step not in oversized_steps:
                # 4 MB per key, a few times (zenoh drops what its queues cannot take)
                oversized_steps.add(step)
                for key in keys:
                    spray.publish(key, oversized)
                    sent["oversized"] += 1
                    await asyncio.sleep(0.02)
            for key in keys:
                for raw in _mutations(rng, valid, started=step >= 1):
                    spray.publish(key, raw)
                    sent["mutated"] += 1
                spray.publish(key, rng.choice(wrong_version))
                sent["version"] += 1
                if step >= 1:  # templates of every kind on every key
                    spray.publish(key, rng.choice(valid))
                    sent["template_any_kind"] += 1
            if step >= 1:
                for key, msg in _wrong_but_valid(k, step, obs0):
                    spray.publish(key, codec.encode(msg))
                    sent["wrong_but_valid"] += 1
            await asyncio.sleep(0.02)

    with fake_llm_server(latency=0.05) as url:
        ep = Episode(with_llm(cfg, url), RUN, router, tmp_path, seed=SEED)
        async with StateWatcher(router, RUN) as w:
            task = asyncio.create_task(sprayer())
            ep.start()
            try:
                while ep.sim.alive():
                    if w.states:
                        watcher_state["step"] = w.states[-1][1].step
                    await ep.sim.wait(0.05)
                rc_sim = await ep.sim.wait(120.0)
                rcs = [await r.wait(15.0) for r in ep.robots]
            finally:
                stop.set()
                await task
                await spray.close()
                await ep.stop()
    assert rc_sim == 0 and rcs == [0, 0, 0], ep.logs()
    from samalm.sim.records import read_record

    rec = read_record(ep.record_path)
    assert rec.status == "completed", rec.error
    assert rec.metrics.failed_robots == 0 and rec.metrics.missing_commands == 0
    for d in rec.decisions:
        assert sorted(d["commands"]) == ["0", "1", "2"] and d["sim_fallback"] == []
        # A spoofed command (no leader, no hops) never stood in for a robot's own.
        assert not any(c["source"] == "decision" and c["leader"] == -1
                       for c in d["commands"].values()), d["commands"]
        assert "other_traces" not in d, d["other_traces"]  # nobody else's trace kept
        assert SPOOF not in msgspec.json.encode(d).decode()  # no forged prompt or answer
        assert all(c["action"] != [FORGED.vx, FORGED.vy] for c in d["commands"].values())
    logs = {c.name: c.log_path for c in ep.children}
    for name, path in logs.items():
        text = path.read_text()
        assert "handler_failed" not in text and "Traceback" not in text, (name, text[-2000:])
    sim_drops = _counters(logs["sim"], "episode_done")
    robot_drops = [_counters(logs[f"robot{i}"], "robot_exit") for i in range(3)]
    for reason in ("malformed", "version", "kind", "sender", "oversized"):
        assert sim_drops.get(reason, 0) > 0, (reason, sim_drops)
    for drops in robot_drops:
        for reason in ("malformed", "version", "kind", "sender", "oversized"):
            assert drops.get(reason, 0) > 0, (reason, drops)
    figure("fuzz: messages sent by kind", dict(sent))
    figure("fuzz: sim drops", sim_drops)
    figure("fuzz: robot drops", robot_drops)
    figure("fuzz: steps", rec.metrics.steps)
