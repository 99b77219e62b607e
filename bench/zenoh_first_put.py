"""Does zenoh lose the first put on a freshly declared publisher? (A lost-put suspect.)

    python bench/zenoh_first_put.py [--keys 50] [--rounds 20]

Starts a router, and two sessions of samalm's ``Transport`` in this process: A subscribes to
``samalm/fp/**``; B publishes once on each of ``--keys`` new keys at once (``publish``
declares a publisher per key on first use, and zenoh then asks the router which subscribers
match, without waiting for the answer), per round. Prints the keys A never got. Run it with
the cores loaded (``python3 -c "while True: pass" &``, twice) to widen the window.
"""

from __future__ import annotations

import argparse
import asyncio
import json

from samalm.config import ZenohConfig
from samalm.runtime.procs import free_port, samalm_argv, start_child, stop_children, wait_port
from samalm.runtime.transport import Transport


async def run(keys: int, rounds: int) -> dict[str, int]:
    port = free_port()
    router = start_child("router", samalm_argv("router", "--listen", f"tcp/127.0.0.1:{port}"))
    try:
        if not wait_port("127.0.0.1", port, 20.0):
            raise SystemExit(f"router did not start: {router.log_tail()}")
        endpoint = [f"tcp/127.0.0.1:{port}"]
        a = await Transport.open(ZenohConfig(connect=endpoint))
        b = await Transport.open(ZenohConfig(connect=endpoint))
        got: set[str] = set()
        a.subscribe("samalm/fp/**", lambda k, p: got.add(k))
        await asyncio.sleep(1.0)
        lost = 0
        for r in range(rounds):
            batch = [f"samalm/fp/{r}/{i}" for i in range(keys)]
            for k in batch:
                b.publish(k, b"x")
            await asyncio.sleep(0.5)
            missing = [k for k in batch if k not in got]
            lost += len(missing)
            if missing:
                print(f"round {r}: {len(missing)} lost, e.g. {missing[:3]}", flush=True)
        await a.close()
        await b.close()
        return {"first_puts": keys * rounds, "lost": lost}
    finally:
        await stop_children([router])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keys", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=20)
    a = ap.parse_args()
    print(json.dumps(asyncio.run(run(a.keys, a.rounds))))


if __name__ == "__main__":
    main()
