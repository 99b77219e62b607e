"""Chain order, pure: who leads, who forwards to whom (DESIGN.md, "One control step").

The leader is the lowest alive robot id; the others follow by greedy nearest neighbour starting
at the leader (each next robot is the one nearest to the previous, ties by lower id). Every
robot computes the same order from the same roster, so no message is needed to agree on it.
Bundles travel *up* (towards the leader, index 0); re-queries and decisions travel *down*.

>>> order = chain_order({0: (0.0, 0.0), 1: (5.0, 0.0), 2: (1.0, 0.0)}, alive={0, 1, 2})
>>> order
[0, 2, 1]
>>> parent(order, 1), child(order, 0), child(order, 1)
(2, 2, None)
>>> chain_order({0: (0.0, 0.0), 1: (5.0, 0.0), 2: (1.0, 0.0)}, alive={1, 2})
[1, 2]
"""

from __future__ import annotations

import math
from collections.abc import Container, Iterable, Mapping, Sequence

__all__ = ["below", "chain_order", "child", "depth", "down_targets", "leader_of", "next_live_down",
           "parent"]


def leader_of(alive: Iterable[int]) -> int | None:
    ids = list(alive)
    return min(ids) if ids else None


def chain_order(positions: Mapping[int, tuple[float, float]], alive: Iterable[int]) -> list[int]:
    """Leader first, then greedy nearest neighbour; robots without a position are left out."""
    ids = sorted(i for i in set(alive) if i in positions)
    if not ids:
        return []
    # Every robot runs this on every observation, before its LLM call: a plain loop over
    # the remaining ids (sorted, so the first strict minimum is the lower id on a tie) is
    # twice as cheap as min() with a key (0.33 -> 0.18 ms at 50 robots).
    order = [ids[0]]
    remaining = [(j, *positions[j]) for j in ids[1:]]
    while remaining:
        cx, cy = positions[order[-1]]
        best, best_d = 0, math.inf
        for k, (_, x, y) in enumerate(remaining):
            d = math.hypot(x - cx, y - cy)
            if d < best_d:
                best, best_d = k, d
        order.append(remaining.pop(best)[0])
    return order


def parent(order: list[int], robot: int, *, direct: bool = False) -> int | None:
    """Where ``robot``'s bundle goes: the next robot up (towards the leader), or the leader
    itself with a ``direct`` uplink; None for the leader or a robot not in the chain.

    >>> parent([0, 2, 1], 1), parent([0, 2, 1], 1, direct=True), parent([0, 2, 1], 0, direct=True)
    (2, 0, None)
    """
    if robot not in order:
        return None
    i = order.index(robot)
    if i == 0:
        return None
    return order[0] if direct else order[i - 1]


def child(order: list[int], robot: int, *, direct: bool = False) -> int | None:
    """Whose bundle ``robot`` waits for: the next robot down; None for the tail, a robot not
    in the chain, or anyone with a ``direct`` uplink (nobody forwards through another)."""
    if direct or robot not in order:
        return None
    i = order.index(robot)
    return order[i + 1] if i + 1 < len(order) else None


def depth(order: list[int], robot: int, *, direct: bool = False) -> int:
    """Hops from the leader (0 for the leader); len(order) for a robot not in the chain. With
    a ``direct`` uplink everyone else is one hop away."""
    d = order.index(robot) if robot in order else len(order)
    return min(d, 1) if direct else d


def below(order: list[int], robot: int) -> list[int]:
    """The robots whose bundles reach the leader through ``robot`` (itself included)."""
    return order[order.index(robot):] if robot in order else []


def margins(step_deadline_s: float, n: int, *, fanout: bool = False) -> tuple[float, float]:
    """``(hop, commit)`` time margins of a chain of ``n`` robots, in seconds.

    Each hop up the chain stops waiting for its child ``hop`` seconds before its parent does,
    so a dead or slow robot costs the round one deadline, not one per hop. The leader commits
    ``commit`` seconds before the step deadline, leaving the decision time to travel down:
    one hop with the ``fanout`` downlink (one put that every robot receives), ``n`` down the
    chain. Both shrink for long chains or short deadlines, so that the hops of the longest
    path take at most an eighth of the step and the commit margin at most a quarter.

    Every second the commit margin keeps is a second the deepest robot's LLM call does not
    get: with the chain's margins on a fanout downlink, a 20-robot team deciding every 1.25 s
    in real time cut the calls of its deeper 15 robots short of a 1 s LLM.

    >>> margins(60.0, 3)
    (0.02, 0.11)
    >>> hop, commit = margins(0.8, 50); round(hop, 4), round(commit, 3)
    (0.002, 0.15)
    >>> [round(x, 4) for x in margins(1.25, 20)], [round(x, 4) for x in margins(1.25, 20,
    ...                                                                        fanout=True)]
    ([0.0078, 0.2062], [0.0078, 0.0578])
    """
    n = max(1, n)
    budget = 0.25 * step_deadline_s
    hop = min(0.02, budget / (2 * n))
    commit = min(0.05 + hop * (1 if fanout else n), budget)
    return hop, commit


def next_live_down(order: Sequence[int], robot: int, gone: Container[int]) -> int | None:
    """The first robot below ``robot`` in ``order`` whose token has not vanished: where a
    re-query or decision goes next on a hop-by-hop downlink; None for the tail or a robot
    not in the chain.

    >>> next_live_down([0, 2, 1, 3], 0, gone={2}), next_live_down([0, 2, 1], 1, gone=set())
    (1, None)
    """
    if robot not in order:
        return None
    for r in order[list(order).index(robot) + 1 :]:
        if r not in gone:
            return r
    return None


def down_targets(order: Sequence[int], robot: int, gone: Container[int], *,
                 fanout: bool) -> list[int]:
    """Whom ``robot``, leading, sends a re-query or decision to: every other live robot of
    the chain (``runtime.downlink = "fanout"``, one put that the router copies), or only the
    next live one ("chain").

    >>> down_targets([0, 2, 1, 3], 0, {1}, fanout=True)
    [2, 3]
    >>> down_targets([0, 2, 1], 0, {2}, fanout=False)
    [1]
    """
    if not fanout:
        nxt = next_live_down(order, robot, gone)
        return [] if nxt is None else [nxt]
    return [r for r in order if r != robot and r not in gone]
