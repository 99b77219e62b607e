import subprocess
import sys

import imageio.v3 as iio
import pytest

from samalm.config import load_config
from samalm.sim.env import CrowdEnv
from samalm.sim.records import write_record
from samalm.sim.render import render_gif, render_png

from .scenes import run_orca, scene


@pytest.fixture(scope="module")
def record():
    env = CrowdEnv(load_config("fov90_h5_r3").sim)
    run_orca(env, 1)  # ends in a collision: the cross is drawn too
    return env.record(name="fov90_h5_r3")


def test_png_and_gif_are_real_images(tmp_path, record):
    png = render_png(record, tmp_path / "a.png")
    data = png.read_bytes()
    assert data.startswith(b"\x89PNG") and len(data) > 5000
    gif = render_gif(record, tmp_path / "a.gif", max_frames=6)
    frames = iio.imread(gif, index=None)
    assert gif.read_bytes().startswith(b"GIF8")
    assert frames.shape[0] == 6 and frames.shape[1] > 100 and frames.std() > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif", "a.png"]


def test_render_a_short_constructed_episode(tmp_path):
    env = scene([((0.0, 0.0), (1.0, 0.0), "mobile")], [((2.0, 2.0), (2.0, 2.0), 1.0)])
    env.reset(0)
    render_gif(env.record(), tmp_path / "one.gif")  # a single state is one frame
    assert iio.imread(tmp_path / "one.gif", index=None).shape[0] == 1


def test_render_cli(tmp_path, record):
    ep = write_record(tmp_path / "ep.msgpack", record)
    out = tmp_path / "ep.gif"
    r = subprocess.run([sys.executable, "-m", "samalm.cli", "render", str(ep), "--out", str(out),
                        "--max-frames", "4"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 1000
