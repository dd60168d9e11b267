"""Rendering (render.py): the `render` command and the bridge's --render-dir write valid
images with one frame per state, the stated size, and frames that change."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from fake_agents import SIM_BRIDGE, Domain, FakeAgents, start_bridge
from macfn_bridge.render import CAPTION_H


def render_cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SIM_BRIDGE), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "macfn_bridge", "render", *args], env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def gif_frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        assert im.format == "GIF"
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB")))
        return out


def assert_frames_change(frames: list[np.ndarray]) -> None:
    for a, b in zip(frames, frames[1:]):
        assert not np.array_equal(a, b)
    # more than the caption changes over the episode: the picture below it does too
    assert not np.array_equal(frames[0][CAPTION_H:], frames[-1][CAPTION_H:])


def test_render_gif_and_png_of_food_collection(tmp_path: Path) -> None:
    gif, png = tmp_path / "food.gif", tmp_path / "sub" / "food.png"
    r = render_cli("--task", "food-collection-sparse", "--seed", "2", "--size", "128", "--out", str(gif))
    assert r.returncode == 0, r.stderr
    assert f"{gif}: 26 frame(s) of 128x{128 + CAPTION_H}" in r.stdout
    frames = gif_frames(gif)
    assert len(frames) == 26 and all(f.shape == (128 + CAPTION_H, 128, 3) for f in frames)
    assert_frames_change(frames)
    r = render_cli("--task", "food-collection-sparse", "--seed", "2", "--size", "128", "--frame", "0", "--out", str(png))
    assert r.returncode == 0, r.stderr
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size == (128, 128 + CAPTION_H)
        first = np.asarray(im.convert("RGB"))
    # the PNG of frame 0 is the GIF's first frame (up to GIF's palette: the same pixels differ)
    assert np.mean(np.any(first != frames[0], axis=2)) < 0.05
    # another seed, another layout
    r = render_cli("--task", "food-collection-sparse", "--seed", "3", "--size", "128", "--frame", "0", "--out", str(png))
    with Image.open(png) as im:
        assert not np.array_equal(np.asarray(im.convert("RGB"))[CAPTION_H:], first[CAPTION_H:])


def test_render_mujoco_reacher_offscreen(tmp_path: Path) -> None:
    """MuJoCo through EGL (MUJOCO_GL=egl by default): 50 steps, 51 frames."""
    gif = tmp_path / "reacher.gif"
    r = render_cli("--task", "reacher-2x1-sparse", "--seed", "1", "--size", "96", "--out", str(gif))
    assert r.returncode == 0, r.stderr
    frames = gif_frames(gif)
    assert len(frames) == 51 and frames[0].shape == (96 + CAPTION_H, 96, 3)
    assert_frames_change(frames)


def test_render_rejects_a_bad_output_name(tmp_path: Path) -> None:
    r = render_cli("--task", "point-robot", "--out", str(tmp_path / "x.jpg"))
    assert r.returncode == 2 and "--out must end in .gif or .png" in r.stderr
    assert not (tmp_path / "x.jpg").exists()


def test_bridge_render_dir_writes_one_gif_per_episode(tmp_path: Path, domain: Domain) -> None:
    ros_domain = domain("pytest_render_bridge")
    out = tmp_path / "render"
    agents = FakeAgents(ros_domain, 2, lambda i, ns, o: [[0.5 if i == 0 else -0.5]])
    bridge = start_bridge(ros_domain, tmp_path / "bridge.log", "--task", "robot-navigation-sparse", "--episodes", "2",
                          "--render-dir", str(out), "--render-size", "64")  # fmt: skip
    try:
        agents.wait_for(lambda: len(agents.done_events()) >= 1, 60, "command_done")
        assert bridge.wait(20) == 0, (tmp_path / "bridge.log").read_text()
    finally:
        if bridge.poll() is None:
            bridge.kill()
            bridge.wait()
        agents.close()
    assert agents.done_events()[0]["aborted"] == 0
    assert sorted(p.name for p in out.iterdir()) == ["episode_0.gif", "episode_1.gif"]
    for p in out.iterdir():
        frames = gif_frames(p)
        assert len(frames) == 13 and frames[0].shape == (64 + CAPTION_H, 64, 3)
        assert_frames_change(frames)
    assert "episode 1: 13 frames rendered to" in (tmp_path / "bridge.log").read_text()
