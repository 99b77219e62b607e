import json
import subprocess
import sys

from samalm.sim.bench import bench_config, measure


def test_sim_bench_cli_prints_json():
    r = subprocess.run([sys.executable, "-m", "samalm.cli", "sim-bench", "--humans", "10",
                        "--steps", "20", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["humans"] == 10 and out["ms_per_step"] > 0


def test_bench_world_scales_with_the_crowd():
    cfg = bench_config(1000)
    assert cfg.humans == 1000 and cfg.robots == 5 and cfg.square_width > 60
    res = measure(bench_config(3, robots=2), steps=10)
    assert set(res) == {"ms_per_step", "mean_ms", "p90_ms", "cpu_ms_per_step"}


def test_sim_bench_rejects_bad_flags():
    r = subprocess.run([sys.executable, "-m", "samalm.cli", "sim-bench", "--humans", "-1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
