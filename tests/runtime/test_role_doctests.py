"""The examples in the robot node's and the simulator role's docstrings: keep them true."""

import doctest

import pytest

import samalm.runtime.robot_node
import samalm.runtime.sim_role


@pytest.mark.parametrize("module", [samalm.runtime.robot_node, samalm.runtime.sim_role],
                         ids=lambda m: m.__name__)
def test_docstring_examples(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0
