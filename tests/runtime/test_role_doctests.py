"""The examples in the simulator role's docstrings: keep them true (the robot's advice on cut
calls moved with its examples to :mod:`samalm.runtime.pacing`, tests/runtime/test_pacing.py)."""

import doctest

import samalm.runtime.sim_role


def test_docstring_examples():
    result = doctest.testmod(samalm.runtime.sim_role)
    assert result.attempted > 0 and result.failed == 0
