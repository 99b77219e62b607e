"""HumanMemory: humans that left the view come back, extrapolated, for a while."""

from __future__ import annotations

import doctest

import pytest

import samalm.core.fusion
import samalm.core.memory
import samalm.core.velocity_set
from samalm.core.memory import HumanMemory

from .scenes import human, me, obs


def test_unseen_human_is_extrapolated_then_forgotten():
    mem = HumanMemory(horizon_s=1.0)
    first = obs(me(), [human(3, 2.0, 0.0, vx=-1.0), human(4, 0.0, 3.0)], time=0.0)
    assert mem.update(first) == first
    # t = 0.5: human-3 out of view -> at 2.0 - 1.0 * 0.5 = 1.5; human-4 still seen
    o = mem.update(obs(me(), [human(4, 0.0, 3.0)], time=0.5))
    assert [(h.id, h.px, h.py) for h in o.humans] == [(4, 0.0, 3.0), (3, 1.5, 0.0)]
    # t = 1.25: last seen 1.25 s ago > 1.0 s horizon -> forgotten
    o = mem.update(obs(me(), [human(4, 0.0, 3.0)], time=1.25))
    assert [h.id for h in o.humans] == [4]


def test_a_seen_human_is_never_duplicated():
    mem = HumanMemory(horizon_s=5.0)
    mem.update(obs(me(), [human(3, 2.0, 0.0)], time=0.0))
    o = mem.update(obs(me(), [human(3, 1.0, 0.0)], time=0.25))
    assert [(h.id, h.px) for h in o.humans] == [(3, 1.0)]


def test_bad_horizon():
    with pytest.raises(ValueError):
        HumanMemory(horizon_s=-1.0)


@pytest.mark.parametrize("mod", [samalm.core.memory, samalm.core.fusion,
                                 samalm.core.velocity_set])
def test_docstring_examples(mod):
    assert doctest.testmod(mod).failed == 0
