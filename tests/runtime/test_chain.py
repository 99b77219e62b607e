"""Chain order and the key schema, hand-computed."""

from __future__ import annotations

import doctest

import pytest

import samalm.runtime.chain
from samalm.errors import ConfigError
from samalm.runtime.chain import (
    below,
    chain_order,
    child,
    depth,
    down_targets,
    leader_of,
    margins,
    next_live_down,
    parent,
)
from samalm.runtime.keys import Keys, validate_run

POS = {0: (0.0, 0.0), 1: (4.0, 0.0), 2: (1.0, 0.0), 3: (1.0, 2.5), 4: (-3.0, 0.0)}


def test_leader_is_lowest_alive_id_then_greedy_nearest_neighbour():
    # From 0: nearest is 2 (1.0). From 2 (1,0): 3 at 2.5, 1 at 3.0 -> 3. From 3 (1,2.5):
    # 1 at hypot(3,2.5)=3.91, 4 at hypot(4,2.5)=4.72 -> 1. Then 4.
    assert chain_order(POS, POS) == [0, 2, 3, 1, 4]
    assert leader_of(POS) == 0


def test_dead_robots_leave_the_chain_and_the_next_id_leads():
    assert chain_order(POS, {1, 2, 3, 4}) == [1, 2, 3, 4]  # from 1 (4,0): 2 at 3.0, 3 at 3.9
    assert chain_order(POS, {3, 4}) == [3, 4]
    assert chain_order(POS, set()) == []
    assert chain_order(POS, {7}) == []  # no position, no place in the chain


def test_ties_go_to_the_lower_id():
    pos = {0: (0.0, 0.0), 2: (1.0, 0.0), 1: (-1.0, 0.0)}
    assert chain_order(pos, pos) == [0, 1, 2]


def test_neighbours_along_the_chain():
    order = [0, 2, 3, 1, 4]
    assert parent(order, 0) is None and parent(order, 3) == 2
    assert child(order, 1) == 4 and child(order, 4) is None
    assert depth(order, 1) == 3 and depth(order, 9) == 5
    assert below(order, 3) == [3, 1, 4]
    assert parent(order, 9) is None and child(order, 9) is None


def test_keys_of_a_run_namespace():
    k = Keys("ep-7")
    assert k.obs(3) == "samalm/ep-7/sim/obs/3"
    assert k.cmd(12) == "samalm/ep-7/robot/12/cmd"
    assert k.chain(0, 2) == "samalm/ep-7/chain/0/2" and k.chain_in(0) == "samalm/ep-7/chain/0/*"
    assert k.chain_sender("samalm/ep-7/chain/0/2", 0) == 2
    assert k.chain_sender("samalm/ep-7/chain/0/2", 1) is None  # addressed to robot 0, not 1
    assert k.chain_sender("samalm/ep-7/chain/0/x", 0) is None
    # The broadcast key (fanout): a sender of its own, and no robot's per-robot key.
    assert k.chain_all(1) == "samalm/ep-7/chain/all/1"
    assert k.chain_all_in == "samalm/ep-7/chain/all/*"
    assert k.chain_all_sender(k.chain_all(1)) == 1 and k.chain_all_sender(k.chain(1, 0)) is None
    assert k.chain_sender(k.chain_all(1), 0) is None
    assert k.trace(3) == "samalm/ep-7/sim/trace/3" and k.trace_all == "samalm/ep-7/sim/trace/*"
    assert k.trace_sender(k.trace(3)) == 3 and k.trace_sender("samalm/ep-7/sim/trace/x") is None
    assert k.alive("robot", 2) == "samalm/ep-7/alive/robot/2"
    assert k.result(4) == "samalm/ep-7/episode/4/result"
    assert Keys.robot_from_key("samalm/ep-7/robot/12/cmd", k.cmd_prefix, "/cmd") == 12
    assert Keys.robot_from_key("samalm/ep-7/robot/x/cmd", k.cmd_prefix, "/cmd") is None
    assert Keys.robot_from_key("samalm/other/robot/1/cmd", k.cmd_prefix, "/cmd") is None
    assert k.alive_from_key("samalm/ep-7/alive/sim/0") == ("sim", "0")
    assert k.alive_from_key("samalm/ep-8/alive/sim/0") is None


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "a b", "x" * 65])
def test_bad_run_names_are_config_errors(bad):
    with pytest.raises(ConfigError, match="--run"):
        validate_run(bad)


def test_down_messages_skip_the_robots_whose_token_vanished():
    order = [0, 2, 3, 1, 4]
    assert next_live_down(order, 0, gone=set()) == 2
    assert next_live_down(order, 0, gone={2, 3}) == 1  # the hop passes over the dead
    assert next_live_down(order, 2, gone={3, 1, 4}) is None  # nobody live below
    assert next_live_down(order, 7, gone=set()) is None  # not in the chain
    # Fanout: everyone live but the sender, in chain order; hop by hop: the next live one.
    assert down_targets(order, 0, {3}, fanout=True) == [2, 1, 4]
    assert down_targets(order, 0, {3}, fanout=False) == [2]
    assert down_targets(order, 3, {1, 4}, fanout=False) == []
    assert down_targets([0], 0, set(), fanout=True) == []


def test_margins_keep_a_quarter_at_most_and_one_hop_down_with_the_fanout():
    for budget in (0.1, 0.25, 1.25, 2.0, 60.0):
        for n in (1, 3, 20, 50):
            hop, commit = margins(budget, n)
            f_hop, f_commit = margins(budget, n, fanout=True)
            assert f_hop == hop and f_commit <= commit  # the uplink's hops are the same
            assert hop * (n - 1) <= budget / 8 and commit <= budget / 4, (budget, n)
            assert f_commit == min(0.05 + hop, 0.25 * budget)


def test_docstring_examples():
    result = doctest.testmod(samalm.runtime.chain)
    assert result.attempted > 0 and result.failed == 0
