"""Fallback commands (hand-computed)."""

from __future__ import annotations

import math

import pytest

from samalm.llm.fallback import clamp_speed, fallback_velocity
from samalm.state import Velocity
from tests.llm.conftest import make_obs


def test_stop_and_hold():
    obs = make_obs(vx=0.3, vy=0.4)
    assert fallback_velocity("stop", obs) == Velocity(0.0, 0.0)
    assert fallback_velocity("hold", obs) == Velocity(0.3, 0.4)
    assert fallback_velocity("hold", obs, Velocity(-0.1, 0.2)) == Velocity(-0.1, 0.2)
    # a held command faster than v_pref is clamped: (3, 4) at v_pref 1.25 -> (0.75, 1.0)
    v = fallback_velocity("hold", obs, Velocity(3.0, 4.0))
    assert v.vx == pytest.approx(0.75) and v.vy == pytest.approx(1.0)


def test_safe_heading_free_path_and_no_overshoot():
    obs = make_obs(gx=0.0, gy=4.0)
    assert fallback_velocity("safe_heading", obs) == Velocity(0.0, 1.25)
    near = make_obs(gx=0.0, gy=0.2)  # 0.2 m in one 0.25 s step -> 0.8 m/s
    v = fallback_velocity("safe_heading", near)
    assert v.vx == 0.0 and v.vy == pytest.approx(0.8)
    assert fallback_velocity("safe_heading", make_obs(gx=0.0, gy=0.0)) == Velocity(0.0, 0.0)


def test_safe_heading_slows_for_a_human_ahead():
    # dis_s = 0.45 + 0.3 + 0.3 = 1.05. A still human at (0, 2.2):
    #   full 1.25 m/s reaches y = 1.25 at t = 1 s -> gap 0.95 < 1.05 (rejected);
    #   half 0.625 -> y = 0.625 -> gap 1.575 (accepted).
    obs = make_obs(humans=[(0.0, 2.2, 0.0, 0.0)])
    v = fallback_velocity("safe_heading", obs)
    assert v.vx == 0.0 and v.vy == pytest.approx(0.625)


def test_safe_heading_stops_when_human_is_already_close():
    obs = make_obs(humans=[(0.0, 0.9, 0.0, 0.0)])
    assert fallback_velocity("safe_heading", obs) == Velocity(0.0, 0.0)


def test_clamp_speed():
    assert clamp_speed(0.3, 0.4, 1.0) == (Velocity(0.3, 0.4), False)
    v, c = clamp_speed(1e6, -1e6, 1.25)
    assert c and math.hypot(v.vx, v.vy) == pytest.approx(1.25) and v.vx == pytest.approx(-v.vy)
    assert clamp_speed(math.nan, 0.0, 1.0) == (Velocity(0.0, 0.0), True)


def test_unknown_kind():
    with pytest.raises(ValueError):
        fallback_velocity("teleport", make_obs())
