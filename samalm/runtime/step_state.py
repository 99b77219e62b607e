"""What one robot holds about the step it is in and that step's rounds (the robot node's
state, :mod:`samalm.runtime.robot_node`; the leader's round loop, :mod:`samalm.runtime.leader`,
reads and fills the same objects).

Plain mutable classes, not Structs: they never cross a boundary. What crosses (entries, hops,
the command and decision as sent) is the wire's msgspec Structs, kept here so that a lost
message can be sent again as it was.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from samalm.deadline import Deadline
from samalm.runtime.messages import (
    CmdMsg,
    DecisionMsg,
    Entry,
    EntryDetail,
    FeedbackWire,
    Hop,
    ObsMsg,
    RequeryMsg,
)
from samalm.state import Observation

__all__ = ["RoundState", "StepState"]


class RoundState:
    """What this robot knows about one round of one step."""

    def __init__(self, index: int, requested: bool, deadline: Deadline) -> None:
        self.index = index
        self.requested = requested  # does this robot propose in this round?
        self.own_done = not requested
        self.entries: dict[int, Entry] = {}
        self.hops: list[Hop] = []
        self.senders: set[int] = set()
        self.forwarded_to: int | None = None
        self.sent: set[int] = set()
        self.deadline = deadline  # the leader's round deadline (relative to receipt here)
        self.hop_deadline = deadline
        self.feedback: dict[int, FeedbackWire] = {}
        self.requested_ids: set[int] | None = None  # leader: who was asked (None: everyone)
        self.leader = -1  # the leader that opened this round (re-query rounds)
        self.requery: RequeryMsg | None = None  # leader: as sent, for a RecallMsg

    def add_hops(self, hops: tuple[Hop, ...] | list[Hop]) -> None:
        for h in hops:
            if h not in self.hops:
                self.hops.append(h)


class StepState:
    """One step at this robot."""

    def __init__(self, msg: ObsMsg, prev: Observation | None) -> None:
        self.step = msg.step
        self.obs = msg.obs
        self.prev = prev
        self.team = {m.id: (m.px, m.py) for m in msg.team}
        self.deadline = Deadline.after(msg.step_deadline_s)
        self.budget_s = msg.step_deadline_s
        self.chain: list[int] = []
        self.rounds: dict[int, RoundState] = {}
        self.decided = False
        self.leading = False
        self.leaders: list[int] = []  # leaders this robot saw for this step (changes on death)
        self.changed = asyncio.Event()
        self.tasks: set[asyncio.Task[Any]] = set()
        self.timers: list[asyncio.TimerHandle] = []
        self.details: list[EntryDetail] = []  # to ride with the command
        self.t0 = time.monotonic()
        self.obs_repeat = msg.repeat  # >0: the first observation of this step was lost
        self.cmd: CmdMsg | None = None  # as sent, to send again if the simulator asks
        self.decision: DecisionMsg | None = None  # leading: as decided, for a RecallMsg

    def latest_round(self) -> RoundState | None:
        return self.rounds[max(self.rounds)] if self.rounds else None
