"""Test case k is seed k, bit for bit: same seed, same record bytes, in and across processes."""

import hashlib
import os
import subprocess
import sys

from samalm.config import load_config
from samalm.sim.env import CrowdEnv
from samalm.sim.records import encode_record, recompute_metrics

from .scenes import run_orca

PRESET = "fov360_h10_r5"
SCRIPT = """
import hashlib, sys
from samalm.config import load_config
from samalm.sim.env import CrowdEnv
from samalm.sim.policies import OrcaRobotPolicy
from samalm.sim.records import encode_record, recompute_metrics
env = CrowdEnv(load_config(sys.argv[1]).sim)
obs = env.reset(int(sys.argv[2])); pol = OrcaRobotPolicy(env.cfg); done = False
while not done:
    obs, _, done = env.step({i: pol.act(obs[i]) for i in env.agents})
print(hashlib.sha256(encode_record(env.record())).hexdigest())
"""


def record_bytes(seed: int, preset: str = PRESET) -> bytes:
    env = CrowdEnv(load_config(preset).sim)
    run_orca(env, seed)
    return encode_record(env.record())


def test_same_seed_same_bytes_different_seeds_differ():
    a, b = record_bytes(3), record_bytes(3)
    rec = CrowdEnv(load_config(PRESET).sim)
    run_orca(rec, 3)
    assert recompute_metrics(rec.record()) == rec.metrics()  # metrics follow from the states
    assert a == b
    assert record_bytes(4) != a


def test_reset_replays_the_same_episode_on_one_env():
    env = CrowdEnv(load_config(PRESET).sim)
    run_orca(env, 5)
    first = encode_record(env.record())
    run_orca(env, 6)
    run_orca(env, 5)
    assert encode_record(env.record()) == first


def test_same_bytes_across_processes_with_different_hash_seeds():
    expected = hashlib.sha256(record_bytes(2)).hexdigest()
    for hash_seed in ("1", "12345"):
        out = subprocess.run(
            [sys.executable, "-c", SCRIPT, PRESET, "2"], capture_output=True, text=True,
            env={**os.environ, "PYTHONHASHSEED": hash_seed}, timeout=120, check=True,
        ).stdout.strip()
        assert out == expected
