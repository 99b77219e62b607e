"""The strict wire decoder never raises: arbitrary bytes, cut or bit-flipped messages, other
versions, other kinds and oversized payloads are dropped and counted by reason (fast; the live
version is test_fuzz_live.py)."""

from __future__ import annotations

import msgspec
from hypothesis import given, settings
from hypothesis import strategies as st

from samalm.config import SimConfig
from samalm.runtime import messages as m
from samalm.runtime.messages import MAX_BYTES, VERSION, Codec
from samalm.sim.env import CrowdEnv
from samalm.state import Velocity

KINDS = (m.ObsMsg, m.CmdMsg, m.BundleMsg, m.RequeryMsg, m.DecisionMsg, m.TraceMsg, m.StateMsg,
         m.ResultMsg, m.DetailMsg)


def _mk(cls: type, **kw: object) -> msgspec.Struct:
    if "episode" in cls.__struct_fields__:
        kw.setdefault("episode", 0)
    return cls(**kw)


def _samples() -> list[msgspec.Struct]:
    obs = CrowdEnv(SimConfig()).reset(0)
    team = tuple(m.TeamMember(r, o.me.px, o.me.py) for r, o in obs.items())
    e = m.Entry(robot=1, round=0, obs=obs[1], action=Velocity(0.5, 0.0), score=90.0,
                reason="r", meta={"actor": {"ok": True}})
    return [
        _mk(m.ObsMsg, step=1, obs=obs[0], team=team, step_deadline_s=1.0),
        _mk(m.CmdMsg, step=1, robot=0, action=Velocity(0.3, 0.1)),
        _mk(m.BundleMsg, step=1, round=0, sender=1, entries=(e,),
            hops=(m.Hop("bundle", 0, 1, 0, 1.0),)),
        _mk(m.RequeryMsg, step=1, round=1, sender=0, chain=(0, 1, 2), requested=(1,),
            feedback={1: m.FeedbackWire("a", "b")}, hops=()),
        _mk(m.DecisionMsg, step=1, sender=0, leader=0, chain=(0, 1, 2),
            actions={1: Velocity(0.1, 0.1)}, hops=()),
        _mk(m.TraceMsg, step=1, sender=0, trace={"x": [1, 2]}),
        _mk(m.StateMsg, step=1, time=0.25, done=False, robots=team, humans=team),
        _mk(m.ResultMsg, status="completed", metrics={"success": True}, record="r"),
        _mk(m.DetailMsg, step=1, round=0, robot=1, seq=0,
            detail={"actor": {"messages": [{"role": "user", "content": "x"}],
                              "answer_text": "{}"}}),
    ]


SAMPLES = _samples()
CODEC = Codec()
ENCODED = [CODEC.encode(s) for s in SAMPLES]


def _decode_never_raises(c: Codec, raw: bytes, kinds: tuple[type, ...]) -> object:
    before = sum(c.dropped.values())
    out = c.decode(raw, kinds)
    after = sum(c.dropped.values())
    if out is None:
        assert after == before + 1  # every drop is counted exactly once
    else:
        assert isinstance(out, kinds) and out.v == VERSION and after == before
    return out


def test_every_kind_round_trips_and_only_on_its_own_key():
    c = Codec()
    for sample, raw in zip(SAMPLES, ENCODED, strict=True):
        assert c.decode(raw, (type(sample),)) == sample
        others = tuple(k for k in KINDS if k is not type(sample))
        assert c.decode(raw, others) is None
    assert c.dropped == {"kind": len(SAMPLES)}


def test_other_versions_unknown_fields_and_oversized_are_dropped_by_reason():
    c = Codec()
    for sample in SAMPLES:
        newer = msgspec.structs.replace(sample, v=VERSION + 1)
        assert c.decode(c.encode(newer), KINDS) is None
        extra = msgspec.msgpack.encode({**msgspec.to_builtins(sample), "intruder": 1})
        assert c.decode(extra, KINDS) is None
    assert c.decode(b"\x00" * (MAX_BYTES + 1), KINDS) is None
    assert c.dropped == {"version": len(SAMPLES), "malformed": len(SAMPLES), "oversized": 1}


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=4096))
def test_random_bytes_never_raise(raw):
    _decode_never_raises(Codec(), raw, KINDS)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(ENCODED) - 1), st.data())
def test_cut_and_flipped_messages_never_raise(i, data):
    raw = ENCODED[i]
    cut = data.draw(st.integers(0, len(raw) - 1))
    assert _decode_never_raises(Codec(), raw[:cut], KINDS) is None  # a prefix is never whole
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(raw) - 1), st.integers(0, 7)),
                               min_size=1, max_size=6))
    b = bytearray(raw)
    for pos, bit in flips:
        b[pos] ^= 1 << bit
    _decode_never_raises(Codec(), bytes(b), KINDS)


@settings(max_examples=200, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.integers(-2**63, 2**63) | st.floats()
                    | st.text(max_size=20)
                    | st.binary(max_size=20),
                    lambda inner: st.lists(inner, max_size=5)
                    | st.dictionaries(st.text(max_size=8), inner, max_size=5), max_leaves=30),
       st.sampled_from([k.__struct_config__.tag for k in KINDS]))
def test_well_formed_msgpack_of_the_wrong_shape_never_raises(value, tag):
    # A map with a known tag and random fields: the schema, not luck, rejects it.
    raw = msgspec.msgpack.encode({"t": tag, "v": VERSION, "x": value})
    assert _decode_never_raises(Codec(), raw, KINDS) is None
    _decode_never_raises(Codec(), msgspec.msgpack.encode(value), KINDS)
