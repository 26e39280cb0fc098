"""Meta-World v3 tasks as gymnasium envs whose initial states can be restored bitwise."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sime.envs.rendering import fast_offscreen
from sime.episodes import camera_key

MAX_EPISODE_STEPS = 500
# Meta-World's corner cameras look at the table upside down; these are turned the right way up.
INVERTED_CAMERAS = ("corner", "corner2", "corner3", "corner4")


def task_names() -> list[str]:
    """The 50 Meta-World v3 task names (e.g. ``pick-place-v3``)."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return list(ALL_V3_ENVIRONMENTS)


class MetaWorldEnv(gym.Env):
    """One Meta-World v3 task, goal observable, 39-dim observation, 4-dim action in [−1, 1].

    Every ``reset()`` draws a new task vector (object and goal placement) from the env's
    seeded generator; ``get_state()`` returns that vector and ``reset_to(state)`` resets to
    it again, bitwise identically. Vectors come only from completed resets, so a restore
    never hands Meta-World a placement that its rejection loop cannot accept.
    ``info["success"]`` is true from the first success on (Meta-World recomputes it every
    step and can drop back to 0).

    Args:
        task: a Meta-World v3 task name (see :func:`task_names`).
        terminate_on_success: end the episode at the first success.
        seed: seeds the placement generator.
        cameras: Meta-World cameras (``corner``, ``topview``, ``behindGripper``, ``gripperPOV``,
            ...) to render; the observation then is a dict of the state vector under ``obs``
            and one ``<camera>_image`` (uint8 HWC, the right way up) per camera, rendered
            offscreen (``MUJOCO_GL=egl`` on a Linux machine without a display, unless set) without multisampling, shadows or reflections.
        image_size: height and width of each camera image.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str = "pick-place-v3",
        terminate_on_success: bool = False,
        seed: int | None = None,
        cameras: Sequence[str] = (),
        image_size: int = 84,
    ):
        cameras = (cameras,) if isinstance(cameras, str) else tuple(cameras)
        if not isinstance(image_size, int) or image_size < 8:
            raise ValueError(f"image_size must be an int >= 8, got {image_size!r}")
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        key = f"{task}-goal-observable"
        if key not in ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE:
            raise ValueError(f"unknown Meta-World task {task!r}; expected one of {task_names()}")
        self.task = task
        self.terminate_on_success = terminate_on_success
        self._mw = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[key](seed=seed)
        self._mw.seeded_rand_vec = True  # draw placements from the env's own seeded generator
        self._mw._freeze_rand_vec = False
        # Unbounded: Meta-World's own bounds are degenerate in places and clip its observations anyway.
        state_space = gym.spaces.Box(-np.inf, np.inf, self._mw.observation_space.shape, np.float32)
        self.cameras, self._renderer = cameras, None
        if cameras:
            self._renderer = _Cameras(self._mw.model, self._mw.data, image_size, cameras)
            images = {camera_key(c): gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8) for c in cameras}
            self.observation_space = gym.spaces.Dict({"obs": state_space, **images})
        else:
            self.observation_space = state_space
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._succeeded = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._mw.seed(seed)
        self._mw._freeze_rand_vec = False
        obs, _ = self._mw.reset()
        self._succeeded = False
        return self._observe(obs), {"success": False}

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (4,):
            raise ValueError(f"{self.task} expects actions of shape (4,), got {action.shape}")
        if self._mw.curr_path_length >= self._mw.max_path_length:
            raise RuntimeError(f"{self.task} ran {self._mw.max_path_length} steps: reset it")
        obs, reward, _, _, info = self._mw.step(np.clip(action, -1.0, 1.0))
        self._succeeded |= bool(info["success"])
        terminated = self._succeeded and self.terminate_on_success
        truncated = self._mw.curr_path_length >= self._mw.max_path_length
        return self._observe(obs), float(reward), terminated, truncated, dict(info, success=self._succeeded)

    def get_state(self) -> dict[str, np.ndarray]:
        """The task vector of the current episode's initial state."""
        return {"rand_vec": np.array(self._mw._last_rand_vec, copy=True)}

    def reset_to(self, state: dict[str, np.ndarray]):
        vec = np.asarray(state.get("rand_vec") if isinstance(state, dict) else None, dtype=np.float64)
        expected = self._mw._random_reset_space.low.shape
        if vec.shape != expected:
            raise ValueError(f"{self.task} needs a state with 'rand_vec' of shape {expected}, got {vec.shape}")
        self._mw._freeze_rand_vec, self._mw._last_rand_vec = True, vec.copy()
        try:
            obs, _ = self._mw.reset()
        finally:
            self._mw._freeze_rand_vec = False
        self._succeeded = False
        return self._observe(obs), {"success": False}

    def _observe(self, state: np.ndarray):
        state = state.astype(np.float32)
        if not self.cameras:
            return state
        import mujoco

        # Meta-World's reset leaves body poses of the previous scene in data until the next
        # step; forward kinematics puts the rendered scene where the state says it is.
        mujoco.mj_forward(self._mw.model, self._mw.data)
        images = {}
        for camera in self.cameras:
            image = self._renderer.render(camera)
            images[camera_key(camera)] = np.ascontiguousarray(image[::-1, ::-1] if camera in INVERTED_CAMERAS else image)
        return {"obs": state, **images}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()  # now, while the GL library is loaded, not at interpreter exit
            self._renderer = None
        self._mw.close()


class _Cameras:
    """Offscreen renders of named cameras. Gymnasium's viewer picks its GL backend from
    ``MUJOCO_GL`` when it is made, whatever mujoco chose when it was first imported."""

    def __init__(self, model, data, size: int, cameras: Sequence[str]):
        import mujoco
        from gymnasium.envs.mujoco.mujoco_rendering import OffScreenViewer

        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in names]
        if unknown:
            raise ValueError(f"unknown Meta-World cameras {unknown}; the scene has {names}")
        self.ids = {c: names.index(c) for c in cameras}
        fast_offscreen(model)  # multisampling off before the offscreen buffer is made
        self.viewer = OffScreenViewer(model, data, size, size)
        fast_offscreen(model, self.viewer.scn)

    def render(self, camera: str) -> np.ndarray:
        return self.viewer.render("rgb_array", camera_id=self.ids[camera])

    def close(self) -> None:
        self.viewer.close()
