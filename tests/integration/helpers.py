"""Helpers of the integration tests."""

from __future__ import annotations

import asyncio


async def wait_state_step(connect, run, step, timeout_s=60.0):
    """Return once the simulator of ``run`` published the state after ``step``."""
    from samalm.config import ZenohConfig
    from samalm.runtime.keys import Keys
    from samalm.runtime.messages import Codec, StateMsg
    from samalm.runtime.transport import Transport

    t = await Transport.open(ZenohConfig(connect=connect))
    codec = Codec()
    reached = asyncio.Event()

    def on_state(key, payload):
        m = codec.decode(payload, (StateMsg,))
        if m is not None and m.step >= step:
            reached.set()

    try:
        t.subscribe(Keys(run).state, on_state)
        await asyncio.wait_for(reached.wait(), timeout_s)
    finally:
        await t.close()
