"""The optional ORCA shield: moves a colliding command, leaves a free one alone."""

from __future__ import annotations

import math

import pytest

from samalm.core.shield import orca_shield
from samalm.state import Velocity

from .scenes import human, me, obs, robot


def test_free_command_is_unchanged():
    o = obs(me(vx=1.0), [human(1, 0.0, 4.0, vx=1.0)])
    v, moved = orca_shield(o, Velocity(1.0, 0.0))
    assert v == Velocity(1.0, 0.0) and moved == 0.0


def test_colliding_command_is_moved_away_from_the_human():
    # head-on: human 1 m ahead walking at us at 1 m/s, robot commands 1 m/s forward.
    o = obs(me(vx=1.0), [human(1, 1.0, 0.0, vx=-1.0)])
    cmd = Velocity(1.0, 0.0)
    v, moved = orca_shield(o, cmd)
    assert moved > 0.3
    assert moved == pytest.approx(math.hypot(v.vx - cmd.vx, v.vy - cmd.vy))
    assert v.vx < 1.0  # slower towards the human (and/or sideways)
    # ORCA's answer keeps the pair apart for the next step at least (centre distance > 0.6)
    dt = o.dt
    gap = math.hypot(1.0 - dt - v.vx * dt, -v.vy * dt)
    assert gap > 0.6


def test_teammates_count_too():
    o = obs(me(vx=1.0), [], [robot(1, 0.8, 0.0, vx=-1.0)])
    _, moved = orca_shield(o, Velocity(1.0, 0.0))
    assert moved > 0.0


@pytest.mark.parametrize("standing", ["arrived", "failed"])
def test_a_standing_teammate_counts_too(standing):
    # parked at its goal or stopped by a failure, 0.8 m ahead: the sim counts driving into it
    import msgspec

    mate = msgspec.structs.replace(robot(1, 0.8, 0.0), **{standing: True})
    v, moved = orca_shield(obs(me(vx=1.0), [], [mate]), Velocity(1.0, 0.0))
    assert moved > 0.0 and v.vx < 1.0


def test_over_speed_is_clipped_to_v_pref():
    v, moved = orca_shield(obs(me()), Velocity(3.0, 0.0))
    assert v.vx == pytest.approx(1.25) and moved == pytest.approx(1.75)


def test_non_finite_input_is_rejected():
    with pytest.raises(ValueError, match="non-finite"):
        orca_shield(obs(me()), Velocity(math.inf, 0.0))
