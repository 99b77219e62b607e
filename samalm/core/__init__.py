"""The decision core: pure, transport-free logic every robot process runs.

=================  =========================================================================
module             job
=================  =========================================================================
``world_model``    G_i (Eq. 1) from one observation (+ the previous one), its text T_i, T̄
``checks``         vectorised distances now / t+1 / t+k behind both checklists
``critics``        rule critics: local Q_i (Eq. 5), global Q̄ (Eq. 6), reasons, suggestions
``velocity_set``   the sampled velocity set searched for "try [vx, vy]"
``fusion``         entropy fusion (Eq. 7-10)
``rounds``         Algorithm 1's round controller (re-query rule, deadlines, trace)
``shield``         optional ORCA safety shield (beyond the paper)
``memory``         optional memory of humans that left the FOV (beyond the paper)
``bench``          ``python -m samalm.core.bench``: timings as JSON
=================  =========================================================================

Imports nothing from ``samalm.runtime``, ``samalm.llm`` or ``samalm.sim``.
"""
