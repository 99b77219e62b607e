"""Wire messages of the runtime: versioned msgspec Structs, MessagePack, strict decoding.

Every payload is one member of the tagged union :data:`Message` (tag field ``t``) carrying the
protocol version ``v``. :class:`Codec` decodes with ``forbid_unknown_fields`` and drops (and
counts, by reason) whatever does not fit, so a bad message never raises out of a handler:

* ``oversized``  payload longer than :data:`MAX_BYTES`
* ``malformed``  not MessagePack, unknown tag, wrong types, unknown fields
* ``version``    a well-formed envelope with another protocol version
* ``kind``       a valid message of a type the key does not carry
* ``sender``     the key and the payload disagree about who sent it (see the roles)

>>> c = Codec()
>>> m = c.decode(c.encode(CmdMsg(episode=0, step=3, robot=1, action=Velocity(0.5, 0.0))),
...              (CmdMsg,))
>>> m.robot, m.action
(1, Velocity(vx=0.5, vy=0.0))
>>> c.decode(b"\\x00garbage", (CmdMsg,)) is None, c.dropped["malformed"]
(True, 1)
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import msgspec

from samalm.state import Observation, Velocity

__all__ = [
    "MAX_BYTES",
    "VERSION",
    "BundleMsg",
    "CmdMsg",
    "Codec",
    "DecisionMsg",
    "DetailMsg",
    "Entry",
    "EntryDetail",
    "FeedbackWire",
    "Hop",
    "Message",
    "ObsMsg",
    "RecallMsg",
    "RequeryMsg",
    "ResultMsg",
    "StateMsg",
    "TeamMember",
    "TraceMsg",
]

# 2: the re-sends (ObsMsg.repeat and .team_commanded, CmdMsg.repeat, RecallMsg);
# 3: the re-sends of bundles and re-queries (BundleMsg.repeat, RecallMsg.round);
# 4: the simulator says which steps the team decides (ObsMsg.decide)
VERSION = 4
MAX_BYTES = 4 * 1024 * 1024  # a bundle of 50 robots stays far below this


class _Base(msgspec.Struct, tag_field="t", forbid_unknown_fields=True, frozen=True, kw_only=True):
    v: int = VERSION


class TeamMember(msgspec.Struct, frozen=True, forbid_unknown_fields=True, array_like=True):
    """One navigating robot of the team roster (the chain is computed from these positions)."""

    id: int
    px: float
    py: float


class ObsMsg(_Base, tag="obs"):
    """sim -> robot: the observation of one step, plus the roster of navigating robots."""

    episode: int
    step: int
    obs: Observation
    team: tuple[TeamMember, ...]
    step_deadline_s: float  # the time budget of this step, measured from receipt
    # Does the team decide this step? False: a robot with a committed command holds it
    # (samalm.runtime.pacing: the simulator is the one clock every robot's steps follow).
    decide: bool = True
    # 0: the step's first send; n: the simulator's n-th re-send to a robot whose command it
    # still lacks (runtime.resend_s). A robot that has commanded this step sends it again.
    repeat: int = 0
    # A re-send after some robot's command of this step came: the decision is out, and a
    # robot still without it recalls it from its leader (RecallMsg).
    team_commanded: bool = False


class Hop(msgspec.Struct, frozen=True, forbid_unknown_fields=True, array_like=True):
    """One chain hop: ``src`` sent a message of ``what`` (bundle/requery/decision) to ``dst``."""

    what: str
    round: int
    src: int
    dst: int
    wall: float  # time.time() at the sender, for per-hop latency in traces


class EntryDetail(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The heavy parts of one of the sender's own entries of the step (see DetailMsg)."""

    round: int
    seq: int
    detail: dict[str, Any]


class CmdMsg(_Base, tag="cmd"):
    """robot -> sim: the velocity robot ``robot`` executes at ``step``.

    ``details``: the step's proposal details that were ready when the robot executed,
    riding along instead of one DetailMsg each (one message less per robot and step, and
    none in the moments when the chain's bundles need the cores).
    """

    episode: int  # the sim's episode (its seed): late messages of an earlier one are dropped
    step: int
    robot: int
    action: Velocity
    source: str = "decision"  # decision | hold | own_proposal | fallback:<kind> (+"+shield")
    leader: int = -1  # the leader whose decision this executes (-1: none reached this robot)
    hops: tuple[Hop, ...] = ()  # the path the decision took down the chain to this robot
    details: tuple[EntryDetail, ...] = ()
    repeat: int = 0  # >0: sent again, answering the simulator's re-sent observation


class Entry(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One robot's contribution to a round: its proposal and local critique."""

    robot: int
    round: int
    obs: Observation | None = None  # sent in round 0 only: the leader's global critic needs it
    text: str = ""  # world-model text T_i (round 0; the centralized leader prompts with it)
    action: Velocity | None = None  # None: no proposal (centralized, or the actor failed hard)
    score: float | None = None
    reason: str = ""
    penalties: list[Any] = []
    suggested: Velocity | None = None
    # fallback_used, error_kind, latency_s, tokens; the prompt and answer text travel apart
    # (DetailMsg), see samalm.runtime.detail_merge
    meta: dict[str, Any] = {}


class BundleMsg(_Base, tag="bundle"):
    """robot -> its parent: the entries of this robot and everyone below it in the chain."""

    episode: int  # the sim's episode (its seed): late messages of an earlier one are dropped
    step: int
    round: int
    sender: int
    entries: tuple[Entry, ...]
    hops: tuple[Hop, ...]
    repeat: int = 0  # >0: sent again on the simulator's n-th re-sent observation


class FeedbackWire(msgspec.Struct, frozen=True, forbid_unknown_fields=True, array_like=True):
    """D_i = [R_i, R̄] for a re-queried robot."""

    local_reason: str
    global_reason: str
    suggestion: tuple[float, float] | None = None


class RequeryMsg(_Base, tag="requery"):
    """leader -> down the chain: round ``round``; the ``requested`` robots propose again
    (with their D_i from ``feedback``, or none if they had not answered yet). ``fanout``:
    the leader sent it to every robot itself, so nobody forwards it."""

    episode: int  # the sim's episode (its seed): late messages of an earlier one are dropped
    step: int
    round: int
    sender: int
    chain: tuple[int, ...]
    requested: tuple[int, ...]
    feedback: dict[int, FeedbackWire]
    hops: tuple[Hop, ...]
    fanout: bool = False


class DecisionMsg(_Base, tag="decision"):
    """leader -> down the chain: the committed joint action of this step (``fanout``: sent
    by the leader to every robot itself, so nobody forwards it)."""

    episode: int  # the sim's episode (its seed): late messages of an earlier one are dropped
    step: int
    sender: int
    leader: int
    chain: tuple[int, ...]
    actions: dict[int, Velocity]
    hops: tuple[Hop, ...]
    fanout: bool = False


class RecallMsg(_Base, tag="recall"):
    """robot -> the leader of its chain: the simulator re-sent my observation of ``step`` and
    I am without the decision; send again what I may have lost: the decision, or while you
    are still deciding, your latest re-query if it is later than ``round``."""

    episode: int
    step: int
    sender: int
    round: int = 0  # the latest round whose re-query reached me: send a later one, if any


class TraceMsg(_Base, tag="trace"):
    """leader -> sim: the DecisionTrace of one step (stored in the episode record)."""

    episode: int  # the sim's episode (its seed): late messages of an earlier one are dropped
    step: int
    sender: int
    trace: dict[str, Any]


class DetailMsg(_Base, tag="detail"):
    """robot -> sim: the heavy parts of one of this robot's own entries (prompt, answer text).

    Sent once, straight to the simulator, instead of up the chain where every hop would
    re-send it; the simulator merges it back into the step's trace
    (:mod:`samalm.runtime.detail_merge`). ``seq`` is the ``detail_seq`` in the light entry's
    meta, so that the detail finds its proposal when one robot proposed twice in a round.
    """

    episode: int  # the sim's episode (its seed): late messages of an earlier one are dropped
    step: int
    round: int
    robot: int
    seq: int
    detail: dict[str, Any]  # {"actor": {"messages", "answer_text"}, "critic": {...}}


class StateMsg(_Base, tag="state"):
    """sim -> *: the ground truth after a step (for viewers and recorders)."""

    episode: int
    step: int
    time: float
    done: bool
    robots: tuple[TeamMember, ...]
    humans: tuple[TeamMember, ...]
    events: list[dict[str, Any]] = []


class ResultMsg(_Base, tag="result"):
    """sim -> *: the episode outcome; robots exit when they see it."""

    episode: int
    status: str
    metrics: dict[str, Any]
    record: str  # path of the record file written by the sim ("" if none)
    error: str = ""
    last: bool = True  # robots exit after the last episode of a batch, else await the next


Message = (
    ObsMsg | CmdMsg | BundleMsg | RequeryMsg | DecisionMsg | RecallMsg | TraceMsg | DetailMsg
    | StateMsg | ResultMsg
)


class _Envelope(msgspec.Struct):
    # Lenient view used only to tell a wrong version from garbage.
    v: int = -1


class Codec:
    """Reusable encoder/decoder with drop counters (one per process)."""

    def __init__(self, max_bytes: int = MAX_BYTES) -> None:
        self.max_bytes = max_bytes
        self.dropped: Counter[str] = Counter()
        self._enc = msgspec.msgpack.Encoder()
        self._dec = msgspec.msgpack.Decoder(Message)
        self._env = msgspec.msgpack.Decoder(_Envelope)

    def encode(self, msg: Message) -> bytes:
        return self._enc.encode(msg)

    def decode(self, payload: bytes, kinds: tuple[type, ...]) -> Any:
        """The message, or None after counting why it was dropped."""
        if len(payload) > self.max_bytes:
            self.dropped["oversized"] += 1
            return None
        try:
            msg = self._dec.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            try:
                v = self._env.decode(payload).v
            except (msgspec.DecodeError, msgspec.ValidationError):
                v = -1
            self.dropped["version" if v not in (-1, VERSION) else "malformed"] += 1
            return None
        if msg.v != VERSION:
            self.dropped["version"] += 1
            return None
        if not isinstance(msg, kinds):
            self.dropped["kind"] += 1
            return None
        return msg

    def drop(self, reason: str) -> None:
        """Count a message a role rejected after decoding (e.g. ``sender``)."""
        self.dropped[reason] += 1


def feedback_from_wire(wire: FeedbackWire) -> Any:
    """The core's :class:`~samalm.core.rounds.Feedback` from its wire form."""
    from samalm.core.rounds import Feedback

    sug = None if wire.suggestion is None else Velocity(*wire.suggestion)
    return Feedback(wire.local_reason, wire.global_reason, sug)
