"""The ground-truth simulator: a seeded crowd world with heterogeneous robots.

Modules (import the one you need; this package imports nothing itself, so reading records
does not load pyrvo or matplotlib):

* ``env``: :class:`~samalm.sim.env.CrowdEnv`, the PettingZoo-like world;
* ``scenario``: seeded circle/square crossing test cases, :class:`Scenario` for constructed ones;
* ``pedestrians``: ORCA humans through one shared pyrvo simulator;
* ``geometry``: swept distances, FOV cones, close pairs (numpy);
* ``events``, ``metrics``, ``records``: what happened, how well, and the episode file;
* ``policies``: straight-to-goal and ORCA reference robots;
* ``render``, ``render_cli``: PNG/GIF pictures (``samalm render``);
* ``bench``: ``samalm sim-bench``.
"""
