"""Offscreen pictures and short videos of a run (``MUJOCO_GL=osmesa`` where there is no GPU)."""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

from mujoco_bridge import model as mjmodel


class Recorder:
    """Grabs frames from a tracking camera at a fixed sim-time rate; writes PNG and GIF."""

    def __init__(self, model: mujoco.MjModel, fps: float = 25.0, settings: dict | None = None):
        os.environ.setdefault("MUJOCO_GL", "osmesa")
        scene = (settings or mjmodel.load_settings())["scene"]
        width, height = scene["image_size"]
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.renderer = mujoco.Renderer(model, height=height, width=width)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
        cam = scene["camera"]
        self.camera.distance = cam["distance"]
        self.camera.elevation = cam["elevation"]
        self.camera.azimuth = cam["azimuth"]
        self.period = 1.0 / fps
        self.fps = fps
        self.frames: list[np.ndarray] = []
        self._next = 0.0

    def maybe_capture(self, data: mujoco.MjData) -> None:
        if data.time + 1e-9 >= self._next:
            self.frames.append(self.capture(data))
            self._next += self.period

    def capture(self, data: mujoco.MjData) -> np.ndarray:
        self.renderer.update_scene(data, camera=self.camera)
        return self.renderer.render().copy()

    def save(self, out_dir, stem: str = "run", max_gif_frames: int = 400) -> list[Path]:
        """Write ``<stem>.png`` (last frame) and ``<stem>.gif`` (all frames, subsampled)."""
        from PIL import Image

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if not self.frames:
            return []
        written = [out / f"{stem}.png"]
        Image.fromarray(self.frames[-1]).save(written[0])
        step = max(1, len(self.frames) // max_gif_frames)
        images = [Image.fromarray(f) for f in self.frames[::step]]
        gif = out / f"{stem}.gif"
        images[0].save(gif, save_all=True, append_images=images[1:],
                       duration=int(1000 * self.period * step), loop=0)
        written.append(gif)
        return written

    def close(self) -> None:
        self.renderer.close()
