"""Offscreen frames show the robot; filmstrips have 15 panels, also for an episode that falls."""

import itertools
import os

import mujoco
import numpy as np
import pytest
from PIL import Image

from bosa import algos, cli, engine, envs, render
from bosa.errors import UserError
from hopper_controller import rollouts

H, W = render.PANEL


def _renders() -> bool:
    try:
        render.View("hopper").close()
        return True
    except UserError:
        return False


# CI installs the GL libraries (.ci/run) and must render; a machine without them skips, saying what it lacks.
pytestmark = [
    pytest.mark.skipif(
        not os.environ.get("CI") and not _renders(),
        reason="offscreen rendering needs libegl1, libopengl0 and libgl1-mesa-dri (README, 'Rendering')",
    ),
    pytest.mark.slow,  # renders episodes
]


@pytest.mark.parametrize("variant", ["hopper", "a1"])
def test_a_frame_shows_the_robot_against_the_background(variant):
    env = envs.make(variant)
    env.reset(seed=0)
    qpos = env.unwrapped.data.qpos.copy()
    view = render.View(variant)
    rgb = view(qpos)
    view.renderer.enable_segmentation_rendering()
    geom, kind = np.moveaxis(view(qpos), -1, 0)
    view.close()
    assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8
    robot = (kind == int(mujoco.mjtObj.mjOBJ_GEOM)) & (view.model.geom_bodyid[geom] > 0)
    assert 0.005 < robot.mean() < 0.5  # in view, and not filling it
    gap = np.abs(rgb[robot].mean(0) - rgb[~robot].mean(0)).max()
    assert gap > 20, f"robot and background colours differ by only {gap:.1f}"


def panels(path):
    image = np.asarray(Image.open(path).convert("RGB"))
    assert image.shape == (H, render.FRAMES * W, 3)
    return [image[:, i * W : (i + 1) * W] for i in range(render.FRAMES)]


def test_zoo_expert_filmstrip_through_the_cli(tmp_path, monkeypatch):
    monkeypatch.setattr("sys.argv", ["bosa", "render", "--zoo", "hopper:expert", "--filmstrip", "--no-gif", "--out", str(tmp_path)])
    with pytest.raises(SystemExit) as exit:
        cli.main()
    assert exit.value.code in (0, None)
    strip = panels(tmp_path / "zoo-hopper-expert.png")
    assert all(p.std() > 10 for p in strip)
    assert all(np.abs(a.astype(int) - b).mean() > 1 for a, b in itertools.pairwise(strip))  # the hopper moves


def test_a_falling_run_still_fills_15_panels_and_a_gif(tmp_path):
    algo = algos.get("bc")
    sets = ["hidden=8", "batch_size=32", "steps=10", "chunk=10", "eval_every=0", "checkpoint_every=0", "eval_episodes=1"]
    engine.train(algo, rollouts(200), "hopper", tmp_path / "run", *engine.resolve(algo, sets))
    policy = render.run_policy(tmp_path / "run")
    result = render.write(policy, tmp_path / "out")
    assert result["length"] < 1000  # a 10-update policy falls
    assert len(panels(tmp_path / "out" / "run.png")) == render.FRAMES
    gif = Image.open(tmp_path / "out" / "run.gif")
    assert gif.size == (W, H) and gif.n_frames == min(render.GIF_FRAMES, result["length"] + 1)
