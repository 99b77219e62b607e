"""The examples in the benchmark modules' docstrings are hand-computed: keep them true."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["anatomy", "counter", "cpu", "llm", "realtime", "setup", "soak", "startup", "stats",
           "step", "sweep"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(f"samalm.benchmarks.{name}")
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
