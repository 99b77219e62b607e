"""Configuration: presets load, and every invalid value is a one-line error naming its key."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from samalm.config import PRESETS, ROBOT_TYPES, load_config, unset_defaults
from samalm.errors import ConfigError


@pytest.mark.parametrize(
    ("preset", "fov", "humans", "robots"),
    [("fov90_h5_r3", 90.0, 5, 3), ("fov360_h5_r3", 360.0, 5, 3), ("fov360_h10_r5", 360.0, 10, 5)],
)
def test_table1_presets(preset: str, fov: float, humans: int, robots: int) -> None:
    cfg = load_config(preset)
    assert (cfg.name, cfg.sim.fov_deg, cfg.sim.humans, cfg.sim.robots) == (
        preset, fov, humans, robots,
    )
    assert cfg.sim.dt == 0.25 and cfg.sim.robot_radius == 0.3  # CrowdNav defaults


def test_presets_listed() -> None:
    assert set(PRESETS) == {"fov90_h5_r3", "fov360_h5_r3", "fov360_h10_r5"}


def test_robot_types_follow_paper() -> None:
    assert {k: (t.v_pref, t.rho_pref) for k, t in ROBOT_TYPES.items()} == {
        "mobile": (1.25, 0.45), "dog": (1.0, 0.3), "drone": (1.5, 0.85),
    }


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("sim.fov_deg=0", "sim.fov_deg"),
        ("sim.fov_deg=360.5", "sim.fov_deg"),
        ("sim.robots=0", "sim.robots"),
        ("sim.robots=100000", "sim.robots"),
        ("sim.humans=100000", "sim.humans"),
        ("sim.dt=0", "sim.dt"),
        ("sim.dt=-0.1", "sim.dt"),
        ("sim.human_radius=-0.3", "sim.human_radius"),
        ("sim.robot_radius=0", "sim.robot_radius"),
        ("sim.humans=-1", "sim.humans"),
        ("sim.nonsense=1", "sim.nonsense"),
        ("nonsense=1", "nonsense"),
        ("sim.humans='five'", "sim.humans"),
        ("sim.robot_types=['tank']", "sim.robot_types"),
        ("critic.z_th=101", "critic.z_th"),
        ("critic.kappa=0", "critic.kappa"),
        ("critic.bound_commit='best'", "critic.bound_commit"),
        ("runtime.decision_period=0", "runtime.decision_period"),
        ("runtime.step_deadline_s=0", "runtime.step_deadline_s"),
        ("runtime.resend_s=-1", "runtime.resend_s"),
        ("runtime.resend_s=0.001", "runtime.resend_s"),
        ("llm.base_url='ftp://x'", "llm.base_url"),
        ("llm.base_url='http://h:port/v1'", "llm.base_url"),
        ("robot_llm.x.model='a'", "robot_llm: a key"),
        ("method='magic'", "method"),
        ("profile='faithful'", "shield"),  # only bad together with the next line
    ],
)
def test_invalid_values_name_the_key(override: str, key: str) -> None:
    extra = ["shield='orca'"] if override.startswith("profile") else []
    with pytest.raises(ConfigError) as info:
        load_config("fov90_h5_r3", overrides=[override, *extra])
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(key) or f"`$.{key}`" in message or key in message


def test_toml_file_merges_over_preset(tmp_path) -> None:
    path = tmp_path / "run.toml"
    path.write_text('[sim]\nhumans = 7\n[critic]\nz_th = 80.0\n')
    cfg = load_config("fov360_h10_r5", path)
    assert (cfg.sim.humans, cfg.sim.robots, cfg.critic.z_th) == (7, 5, 80.0)


def test_command_defaults_fill_only_what_preset_file_and_overrides_leave_unset(tmp_path) -> None:
    d = ["llm.timeout_s=120", "runtime.step_deadline_s=600", "sim.fov_deg=45",
         "critic.kappa=0.5"]
    # A key the preset sets (the field of view) is not a command's to fill.
    assert unset_defaults(d, "fov90_h5_r3") == [d[0], d[1], d[3]]
    f = tmp_path / "c.toml"
    f.write_text("[runtime]\nstep_deadline_s = 30.0\n")
    assert unset_defaults(d, "default", f, ["llm.timeout_s=5"]) == ["critic.kappa=0.5"]
    sets = ["llm.timeout_s=5"]
    cfg = load_config("default", f, [*sets, *unset_defaults(d, "default", f, sets)])
    assert (cfg.llm.timeout_s, cfg.runtime.step_deadline_s, cfg.critic.kappa) == (5, 30.0, 0.5)
    with pytest.raises(ConfigError, match="not valid TOML"):
        f.write_text("[runtime\n")
        unset_defaults(d, "default", f)


def test_bad_toml_file_is_one_line(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[sim\nhumans = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config("default", path)
    with pytest.raises(ConfigError, match="file not found"):
        load_config("default", tmp_path / "missing.toml")


def test_unknown_preset() -> None:
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config("fov45")


@pytest.mark.parametrize(
    "argv",
    [
        ["config", "--preset", "fov90_h5_r3", "--set", "sim.fov_deg=400"],
        ["config", "--preset", "nope"],
        ["config", "--set", "sim.robots=0"],
        ["config", "--set", "garbage-without-equals"],
        ["config", "--no-such-flag"],
        ["config", "--set", 'llm.base_url="http://llm:port/v1"'],
        ["config", "--set", 'robot_llm.2.base_url="http:///v1"'],
        ["config", "--set", 'robot_llm.x.model="a"'],
    ],
)
def test_cli_rejects_bad_input_with_status_2(argv: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "samalm.cli", *argv], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_cli_prints_valid_config() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "samalm.cli", "config", "--preset", "fov360_h10_r5"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert '"humans": 10' in proc.stdout


def test_cli_config_stars_endpoint_secrets_unless_asked() -> None:
    url = "http://bob:s3cret@llm.example:8000/v1?token=t0k"
    argv = [sys.executable, "-m", "samalm.cli", "config", "--set", f'llm.base_url="{url}"',
            "--set", f'robot_llm.1.base_url="{url}"']
    shown = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert shown.returncode == 0, shown.stderr
    data = json.loads(shown.stdout)
    masked = "http://bob:***@llm.example:8000/v1?token=***"
    assert data["llm"]["base_url"] == masked
    assert data["robot_llm"]["1"]["base_url"] == masked
    assert "s3cret" not in shown.stdout and "t0k" not in shown.stdout
    whole = subprocess.run([*argv, "--show-secrets"], capture_output=True, text=True, timeout=60)
    assert whole.returncode == 0, whole.stderr
    assert json.loads(whole.stdout)["llm"]["base_url"] == url


def test_config_doctests() -> None:
    import doctest

    import samalm.config

    result = doctest.testmod(samalm.config)
    assert result.attempted >= 3 and result.failed == 0
