"""Pictures of episodes: one RGB frame per step, written as a GIF (every frame) or a PNG
(one frame, the terminal one by default), for the README and reports.

- Point robots and MPE tasks: a 2D top view drawn with Pillow on a fixed window (the
  same scale in every frame, unlike mpe2's own renderer, which zooms to fit the entities
  each frame): agents numbered in their own colour with their trail so far; foods,
  destinations, landmarks (grey) and the prey (green) as the simulator sizes them;
  food-collection draws each agent's view radius.
- MuJoCo tasks: MuJoCo's offscreen renderer (`mujoco.Renderer`) through EGL, on the
  task's own model and data (MUJOCO_GL defaults to egl, `prepare_gl`; osmesa if set and
  installed). If no OpenGL context can be made, `RenderError` says so.

Every frame carries a caption "task  t = k/T  R = r" (r: the reward of the last step),
so consecutive frames always differ and a GIF keeps all T + 1 of them.

    python -m macfn_bridge render --task food-collection-sparse --seed 3 --out food.gif
    python -m macfn_bridge --task food-collection-sparse --render-dir runs/x/render   # one GIF per episode
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from macfn_bridge.envs import MultiAgentEnv, Vec, make_env

PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]  # fmt: skip
GREY, PREY, CAPTION_H = (90, 90, 90), (60, 170, 60), 18
MUJOCO_TASKS = ("reacher-2x1-sparse", "swimmer-2x1-sparse", "hopper-3x1-sparse")


class RenderError(RuntimeError):
    pass


def prepare_gl() -> None:
    """MUJOCO_GL=egl unless set: mujoco reads it when first imported, so call this before
    making a MuJoCo env (make_env imports mujoco)."""
    os.environ.setdefault("MUJOCO_GL", "egl")


def make_env_to_render(task: str, n_agents: int | None = None) -> MultiAgentEnv:
    """`make_env` after `prepare_gl`; a MuJoCo GL back end that cannot load (MUJOCO_GL=osmesa
    without libOSMesa, say) fails at mujoco's import: that becomes a `RenderError`."""
    prepare_gl()
    if task not in MUJOCO_TASKS:
        return make_env(task, n_agents)
    try:
        return make_env(task, n_agents)
    except (ImportError, AttributeError, OSError) as e:
        raise RenderError(
            f"mujoco could not load its OpenGL back end MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({e!r}); "
            "rendering MuJoCo tasks needs EGL (MUJOCO_GL=egl, libEGL) or OSMesa (MUJOCO_GL=osmesa, libOSMesa)"
        ) from e


class Canvas2D:
    """World coordinates in [lo, hi]^2 -> a size x size image (y up), caption strip on top."""

    def __init__(self, size: int, lo: float, hi: float):
        self.size, self.lo, self.hi = size, lo, hi
        self.scale = (size - 1) / (hi - lo)

    def px(self, p: Vec) -> tuple[float, float]:
        return ((float(p[0]) - self.lo) * self.scale, CAPTION_H + (self.hi - float(p[1])) * self.scale)

    def new(self) -> tuple[Image.Image, ImageDraw.ImageDraw]:
        img = Image.new("RGB", (self.size, self.size + CAPTION_H), (255, 255, 255))
        return img, ImageDraw.Draw(img)

    def disc(self, d: ImageDraw.ImageDraw, p: Vec, r: float, fill: Any, outline: Any = (0, 0, 0), width: int = 1) -> None:
        x, y = self.px(p)
        rp = max(r * self.scale, 2.0)
        d.ellipse((x - rp, y - rp, x + rp, y + rp), fill=fill, outline=outline, width=width)


class Frames:
    """Renders the env's current state; `trail` keeps the agents' past positions (2D tasks)."""

    def __init__(self, env: MultiAgentEnv, size: int = 256):
        self.env, self.size = env, size
        self.trail: list[np.ndarray] = []
        task = env.spec.task
        if task in MUJOCO_TASKS:
            self._draw: Callable[[], np.ndarray] = _mujoco_drawer(env, size)
        elif task in ("point-robot", "robot-navigation-sparse"):
            goals = env.goals  # type: ignore[attr-defined]
            hi = max(13.0, float(np.max(goals)) + 2.0)
            self.canvas = Canvas2D(size, -1.0, hi)
            self._draw = self._points
        elif task in ("food-collection-sparse", "predator-prey-sparse"):
            self.canvas = Canvas2D(size, -1.6, 1.6)
            self._draw = self._mpe
        else:
            raise RenderError(f"no renderer for task {task!r}")

    def reset(self) -> None:
        self.trail = []

    def frame(self, t: int, reward: float) -> np.ndarray:
        """(H, W, 3) uint8 of the current state, captioned with step t and the last reward."""
        img = Image.fromarray(self._draw())
        d = ImageDraw.Draw(img)
        d.rectangle((0, 0, img.width, CAPTION_H - 1), fill=(255, 255, 255))
        d.text((4, 3), f"{self.env.spec.task}  t = {t}/{self.env.spec.episode_len}  R = {reward:.3f}", fill=(0, 0, 0))
        return np.asarray(img)

    def _agents(self, pos: np.ndarray, d: ImageDraw.ImageDraw, radius: float) -> None:
        c = self.canvas
        self.trail.append(pos.copy())
        for i in range(pos.shape[0]):
            col = PALETTE[i % len(PALETTE)]
            pts = [c.px(p[i]) for p in self.trail]
            if len(pts) > 1:
                d.line(pts, fill=col, width=2)
            c.disc(d, pos[i], radius, fill=col)
            x, y = c.px(pos[i])
            d.text((x - 3, y - 5), str(i), fill=(255, 255, 255))

    def _points(self) -> np.ndarray:
        env: Any = self.env
        img, d = self.canvas.new()
        for g in env.goals:
            self.canvas.disc(d, g, 0.35, fill=GREY)
        self._agents(np.asarray(env.pos, dtype=np.float64), d, 0.3)
        return np.asarray(img)

    def _mpe(self) -> np.ndarray:
        env: Any = self.env
        c = self.canvas
        img, d = c.new()
        world = env.world
        n = env.n
        for lm in world.landmarks:
            c.disc(d, lm.state.p_pos, lm.size, fill=GREY)
        others = world.agents[n:]  # the scripted prey of predator-prey
        for a in others:
            c.disc(d, a.state.p_pos, a.size, fill=PREY)
        pos = np.array([a.state.p_pos for a in world.agents[:n]], dtype=np.float64)
        radius = getattr(env, "view_radius", None)
        if radius is not None:
            for i in range(n):
                light = tuple(255 - (255 - x) * 2 // 5 for x in PALETTE[i % len(PALETTE)])
                c.disc(d, pos[i], radius, fill=None, outline=light)
        self._agents(pos, d, float(world.agents[0].size))
        return np.asarray(img)


def _mujoco_drawer(env: MultiAgentEnv, size: int) -> Callable[[], np.ndarray]:
    import mujoco

    sim: Any = env.sim  # type: ignore[attr-defined]
    try:
        renderer = mujoco.Renderer(sim.model, size, size)
    except Exception as e:  # mujoco raises plain Exceptions/FatalErrors from GL setup
        raise RenderError(
            f"MuJoCo offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({e}); "
            "it needs EGL (libEGL, e.g. Mesa) or OSMesa: set MUJOCO_GL=egl or MUJOCO_GL=osmesa "
            "before mujoco is first imported (render.prepare_gl() does this)"
        ) from e
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(sim.model, cam)
    task = env.spec.task
    if task == "reacher-2x1-sparse":  # from above, the whole arena (0.2 m each side of the centre)
        cam.distance, cam.elevation, cam.azimuth = 0.75, -90.0, 90.0
        cam.lookat[:] = (0.0, 0.0, 0.0)
    else:  # follow the root from the side (hopper) or from above at an angle (swimmer)
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        cam.trackbodyid = 1
        cam.distance, cam.elevation, cam.azimuth = (3.0, -15.0, 90.0) if task.startswith("hopper") else (6.0, -70.0, 90.0)

    def draw() -> np.ndarray:
        renderer.update_scene(sim.data, camera=cam)
        img = np.asarray(renderer.render())
        return np.concatenate([np.full((CAPTION_H, size, 3), 255, np.uint8), img], axis=0)

    return draw


def write(frames: list[np.ndarray], out: Path, frame: int = -1, fps: float = 8.0) -> Path:
    """GIF: all frames at `fps`, looping; PNG: frames[frame]. Makes the parent directory."""
    out = Path(out)
    if not frames:
        raise ValueError("no frames to write")
    out.parent.mkdir(parents=True, exist_ok=True)
    suffix = out.suffix.lower()
    if suffix == ".gif":
        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(out, save_all=True, append_images=imgs[1:], duration=round(1000 / fps), loop=0, disposal=1)
    elif suffix == ".png":
        Image.fromarray(frames[frame]).save(out)
    else:
        raise ValueError(f"{out}: the file must end in .gif or .png")
    return out


def episode(env: MultiAgentEnv, seed: int, policy: Callable[[int, int, Vec], Vec], size: int = 256) -> tuple[list[np.ndarray], float]:
    """Runs one episode offline (no ROS) with `policy(agent, t, observation)` and renders
    every state: returns (frames, return); len(frames) = steps + 1."""
    frames = Frames(env, size)
    obs = env.reset(seed)
    imgs = [frames.frame(0, 0.0)]
    ret, t, done = 0.0, 0, False
    while not done and t < env.spec.episode_len:
        res = env.step([policy(i, t, o) for i, o in enumerate(obs)])
        t += 1
        ret += res.reward
        obs, done = res.observations, res.done
        imgs.append(frames.frame(t, res.reward))
    return imgs, ret


def policies(env: MultiAgentEnv, seed: int) -> dict[str, Callable[[int, int, Vec], Vec]]:
    """`random`: uniform in the box (numpy generator seeded with `seed`); `centre`: the
    box centre."""
    s = env.spec
    lo = [np.asarray(x, dtype=np.float64) for x in s.action_low]
    hi = [np.asarray(x, dtype=np.float64) for x in s.action_high]
    rng = np.random.default_rng(seed)
    return {
        "random": lambda i, t, o: rng.uniform(lo[i], hi[i]),
        "centre": lambda i, t, o: (lo[i] + hi[i]) / 2,
    }
