"""The examples in the robot role's docstrings: keep them true."""

import doctest

import samalm.runtime.robot_role


def test_docstring_examples():
    result = doctest.testmod(samalm.runtime.robot_role)
    assert result.attempted > 0 and result.failed == 0
