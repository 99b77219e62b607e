"""Short memory of humans that left a robot's field of view (an option beyond the paper).

With a 90° FOV a robot that turns away stops seeing the humans beside it, and a checklist
evaluated on the current observation alone then happily drives into them. ``HumanMemory``
keeps each human's last observed state for ``horizon_s`` seconds and, while it is out of
view, adds it back to the observation at its constant-velocity extrapolated position. The
robot still learns nothing it did not perceive itself.

>>> from samalm.state import HumanObs, Observation, SelfState
>>> me = SelfState(0, "mobile", 0, 0, 0, 0, 5, 0, 0.3, 1.25, 0.45, 0.0)
>>> mem = HumanMemory(horizon_s=1.0)
>>> _ = mem.update(Observation(0, 0.0, 0.25, me, (HumanObs(7, 1, 0, 0, 1, 0.3),)))
>>> [(h.id, h.py) for h in mem.update(Observation(1, 0.5, 0.25, me)).humans]
[(7, 0.5)]
"""

from __future__ import annotations

import msgspec

from samalm.state import HumanObs, Observation

__all__ = ["HumanMemory"]


class HumanMemory:
    """Per-robot memory; call :meth:`update` once per new observation, in time order."""

    def __init__(self, horizon_s: float = 2.0) -> None:
        if not horizon_s >= 0:
            raise ValueError("HumanMemory: horizon_s must be >= 0")
        self.horizon_s = horizon_s
        self._last: dict[int, tuple[float, HumanObs]] = {}

    def update(self, obs: Observation) -> Observation:
        """``obs`` with the recently seen, now unseen humans added (extrapolated)."""
        now = obs.time
        for h in obs.humans:
            self._last[h.id] = (now, h)
        seen = {h.id for h in obs.humans}
        extra: list[HumanObs] = []
        for hid in sorted(self._last):
            t, h = self._last[hid]
            age = now - t
            if age > self.horizon_s or age < 0:
                del self._last[hid]
                continue
            if hid not in seen:
                extra.append(msgspec.structs.replace(h, px=h.px + h.vx * age,
                                                     py=h.py + h.vy * age))
        if not extra:
            return obs
        return msgspec.structs.replace(obs, humans=(*obs.humans, *extra))

    def reset(self) -> None:
        self._last.clear()
