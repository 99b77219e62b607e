"""The simulator process's episodes: one :class:`~samalm.runtime.sim_node.SimNode` on one
transport serves the seeds of a batch in turn (``samalm sim --seeds``; one seed is a batch of
one), and each episode's record is written before its result is published, so that whoever
waits for the result (the robots, the eval runner) finds the record complete.

A signal aborts the episode in flight (recorded as ``aborted``) and skips the rest; an
exception inside an episode is recorded as ``crashed`` with its one-line error, and the
process goes on to write that record and publish its result.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import msgspec

from samalm.config import Config
from samalm.runtime.messages import ResultMsg
from samalm.runtime.sim_node import SimNode, log
from samalm.runtime.transport import Transport

__all__ = ["run_batch_process"]


async def run_batch_process(cfg: Config, run_ns: str, seeds: list[int], paths: list[Path],
                            wait_robots_s: float, failed_after_s: float = 1.0) -> int:
    """Episodes ``seeds`` one after another with the same robot processes; 0 if all completed.

    Each episode's record is written before its result is published (``last`` on the final
    one, so that robots exit then). A signal aborts the episode in flight and skips the rest.
    """
    from samalm.runtime.procs import install_stop_signals

    transport = await Transport.open(cfg.zenoh)
    all_ok = True
    node: SimNode | None = None
    try:
        node = SimNode(cfg, run_ns, transport, seeds[0], failed_after_s=failed_after_s)
        install_stop_signals(asyncio.get_running_loop(), node.request_stop)
        node.begin(seeds[0], spill_dir=paths[0].parent)
        node.start()
        for i, (seed, path) in enumerate(zip(seeds, paths, strict=True)):
            if node.stop.is_set():
                all_ok = False
                break
            if i:
                node.begin(seed, spill_dir=path.parent)
            # Later episodes wait only briefly: a robot missing by then has died meanwhile.
            status, error = await _one_episode(node, wait_robots_s if i == 0 else failed_after_s)
            metrics = node.write_record(path, status=status, error=error)
            last = i == len(seeds) - 1 or node.stop.is_set()
            node.t.publish(node.keys.result(seed), node.codec.encode(ResultMsg(
                episode=seed, status=status, metrics=msgspec.to_builtins(metrics),
                record=str(path), error=error, last=last)))
            # Dropped messages are worth a warning: someone sends what nobody asked for. So
            # are re-sends to a robot that lagged its team: a message was lost, or it was
            # that late (not those before any command came: mostly a slow LLM).
            late = node.repeats["obs_resent"] or node.repeats["cmd_recovered"]
            emit = log.warning if node.codec.dropped or late else log.info
            emit("episode_done", seed=seed, status=status, steps=node.env.step_index,
                 dropped=dict(node.codec.dropped), repeats=dict(node.repeats),
                 **({"expired_ticks": node.expired_ticks} if node.expired_ticks else {}))
            all_ok = all_ok and status == "completed"
        await asyncio.sleep(0.1)  # let the last result leave before the session closes
        return 0 if all_ok else 1
    finally:
        if node is not None:
            node.spill.close()
        await transport.close()


async def _one_episode(node: SimNode, wait_robots_s: float) -> tuple[str, str]:
    try:
        await node.wait_for_robots(wait_robots_s)
        if node.cfg.runtime.mode == "realtime":
            await node.run_realtime()
        else:
            await node.run_lockstep()
        await node.finish_traces()
        if node.stop.is_set() and not node.env.done:
            return "aborted", "simulator stopped by signal"
        return "completed", ""
    except Exception as exc:  # the record must say what happened
        error = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        log.error("sim_crashed", error=error)
        return "crashed", error
