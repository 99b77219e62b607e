"""A robot's liveliness token that flaps (gone, back, gone again) is failed
``failed_after_s`` after its *last* loss, not by the grace timer of the first one.

Real parts: a router subprocess, the simulator's SimNode on its own Zenoh session, and a
second session that declares and drops robot 2's token as a robot process would by starting
and dying."""

from __future__ import annotations

import asyncio
import time

from samalm.config import ZenohConfig, load_config
from samalm.runtime.sim_node import SimNode
from samalm.runtime.transport import Transport

GRACE_S = 3.0  # wide: the token's round trips through the router take ~0.1-0.5 s here


async def _until(pred, timeout_s: float) -> float:
    """Wait until ``pred()`` holds; the monotonic time it was first seen to."""
    end = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < end, "condition not met in time"
        await asyncio.sleep(0.01)
    return time.monotonic()


async def _robot_token(endpoint: str, node: SimNode) -> Transport:
    robot = await Transport.open(ZenohConfig(connect=[endpoint]))
    robot.declare_token(node.keys.alive("robot", 2))
    await _until(lambda: 2 in node.alive, 20.0)
    return robot


async def test_a_flapping_token_is_failed_by_its_last_loss(router_endpoint):
    endpoint, _router = router_endpoint
    cfg = load_config("fov360_h5_r3", overrides=["method=samalm"])
    sim = await Transport.open(ZenohConfig(connect=[endpoint]))
    node = SimNode(cfg, "t-flap", transport=sim, seed=5, failed_after_s=GRACE_S)
    node.begin(5)
    node.start()
    try:
        robot = await _robot_token(endpoint, node)
        await robot.close()
        first_loss = await _until(lambda: 2 not in node.alive, 10.0)
        robot = await _robot_token(endpoint, node)
        await asyncio.sleep(1.0)  # so that the first loss's timer falls inside the second
        await robot.close()
        second_loss = await _until(lambda: 2 not in node.alive, 10.0)
        assert second_loss < first_loss + GRACE_S - 0.5, (
            "the token did not come back and go again within the grace; the test's premise "
            f"failed ({second_loss - first_loss:.2f} s between the losses)")

        # Past the first loss's timer: the robot has been gone for less than the grace.
        await asyncio.sleep(max(0.0, first_loss + GRACE_S + 0.3 - time.monotonic()))
        assert 2 not in node.failed, (
            f"failed {time.monotonic() - second_loss:.2f} s after its last loss, "
            f"by the timer of the first one (grace {GRACE_S} s)")
        assert node.env.agents == [0, 1, 2]

        failed_at = await _until(lambda: 2 in node.failed, GRACE_S + 10.0)
        assert failed_at - second_loss >= GRACE_S - 0.05, (
            f"failed {failed_at - second_loss:.2f} s after its last loss; grace {GRACE_S} s")
        assert node.env.agents == [0, 1]
        assert [e.kind for e in node.env.events].count("robot_failed") == 1
    finally:
        node.request_stop()
        await sim.close()
