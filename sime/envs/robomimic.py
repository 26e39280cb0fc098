"""RoboMimic tasks (robosuite 1.5) as gymnasium envs with exact state restore.

Observations are robomimic's low-dimensional keys in robomimic's order, so that a policy
trained on a real robomimic HDF5 file runs here unchanged, plus, with ``cameras=``, one
``<camera>_image`` key per camera (uint8 HWC, the right way up, as robomimic stores them). ``get_state()`` returns
robomimic's state dict (``model`` XML + flattened ``states``) and ``reset_to(state)``
restores it, also into a fresh instance.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sime.envs.rendering import fast_offscreen
from sime.episodes import camera_key


@dataclasses.dataclass(frozen=True)
class RobomimicTask:
    env_name: str  # robosuite's class name, as in robomimic's env_args
    robots: tuple[str, ...]
    horizon: int  # robomimic's evaluation horizon (PH)
    extra_kwargs: tuple[tuple[str, Any], ...] = ()
    # What robosuite draws when it builds the model, which model_seed fixes (benchmarks/reset_determinism.py)
    drawn_on_build: str = ""


TASKS: dict[str, RobomimicTask] = {
    "Lift": RobomimicTask("Lift", ("Panda",), 400, drawn_on_build="cube size"),
    "Can": RobomimicTask("PickPlaceCan", ("Panda",), 400),
    "Square": RobomimicTask("NutAssemblySquare", ("Panda",), 400),
    "Transport": RobomimicTask(
        "TwoArmTransport",
        ("Panda", "Panda"),
        700,
        (("env_configuration", "single-arm-opposed"),),
        drawn_on_build="payload size",
    ),
    "ToolHang": RobomimicTask("ToolHang", ("Panda",), 700),
}

ROBOT_KEYS = ("eef_pos", "eef_quat", "gripper_qpos")
MODEL_SEED = 0  # robosuite.make's seed: one Lift cube and one Transport payload in every process


def low_dim_keys(task: str) -> tuple[str, ...]:
    """robomimic's low-dim observation keys for a task, in robomimic's order."""
    robots = len(TASKS[task].robots)
    return tuple(f"robot{r}_{k}" for r in range(robots) for k in ROBOT_KEYS) + ("object",)


def fast_rendering(sim) -> None:
    """:func:`~sime.envs.rendering.fast_offscreen` on a robosuite sim and its offscreen context."""
    fast_offscreen(sim.model, getattr(getattr(sim, "_render_context_offscreen", None), "scn", None))


def _quiet_robosuite() -> None:
    # robosuite warns about optional extras on every import; keep only real errors.
    for name in ("robosuite_logs", "robosuite"):
        logging.getLogger(name).setLevel(logging.ERROR)


class RobomimicEnv(gym.Env):
    """A RoboMimic task on robosuite: Panda robots, OSC_POSE delta control at 20 Hz.

    ``info["success"]`` is true from the first success on (robosuite re-checks it every
    step); with ``terminate_on_success`` the episode ends there. The reward is sparse:
    1.0 on a step where the task is solved.

    Args:
        task: one of ``Lift``, ``Can``, ``Square``, ``Transport``, ``ToolHang``.
        terminate_on_success: end the episode at the first success.
        obs_keys: the observation keys (default: robomimic's low-dim keys, then the cameras').
        cameras: robosuite cameras to render into ``<camera>_image`` keys (``agentview``,
            ``robot0_eye_in_hand``); rendering runs offscreen (``MUJOCO_GL=egl`` without a display, unless set).
        image_size: height and width of each camera image.
        gripper_hysteresis: a gripper command weaker than this keeps the gripper's last
            firm command (open or close) instead of its own sign; 0 (default) leaves every
            command to robosuite, which executes its sign. A diagnostic for policies whose
            gripper command hovers near 0 and flips sign (``benchmarks/failure_modes.py``);
            rollouts still record the policy's own commands.
        seed: seeds robosuite's generator (placements and initial joint noise).
        model_seed: seeds what robosuite draws when it builds the model (Lift's cube size,
            Transport's payload size). Fixed by default, so that every instance builds the
            same model and ``reset(seed=s)`` is a function of ``s`` in every process; None
            draws it anew in each instance (robosuite's default).
        suite_kwargs: passed to ``robosuite.make`` (e.g. ``control_freq``).

    Example:
        >>> import gymnasium as gym, sime.envs  # doctest: +SKIP
        >>> env = gym.make("sime/Lift-v0")      # doctest: +SKIP
        >>> obs, info = env.reset(seed=0)       # doctest: +SKIP
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str = "Lift",
        terminate_on_success: bool = False,
        obs_keys: Sequence[str] | None = None,
        seed: int | None = None,
        model_seed: int | None = MODEL_SEED,
        cameras: Sequence[str] = (),
        image_size: int = 84,
        gripper_hysteresis: float = 0.0,
        **suite_kwargs: Any,
    ):
        if task not in TASKS:
            raise ValueError(f"unknown RoboMimic task {task!r}; expected one of {sorted(TASKS)}")
        if isinstance(cameras, str):
            cameras = (cameras,)
        if not isinstance(image_size, int) or image_size < 8:
            raise ValueError(f"image_size must be an int >= 8, got {image_size!r}")
        if not 0.0 <= gripper_hysteresis <= 1.0:
            raise ValueError(f"gripper_hysteresis must be in [0, 1], got {gripper_hysteresis!r}")
        _quiet_robosuite()
        import robosuite
        from robosuite.controllers import load_composite_controller_config

        self.task = task
        self.spec_ = TASKS[task]
        self.terminate_on_success = terminate_on_success
        self.cameras = tuple(cameras)
        self._image_keys = frozenset(camera_key(c) for c in self.cameras)
        self.obs_keys = tuple(obs_keys or low_dim_keys(task) + tuple(camera_key(c) for c in self.cameras))
        camera_kwargs = (
            dict(camera_names=list(self.cameras), camera_heights=image_size, camera_widths=image_size) if cameras else {}
        )
        kwargs = dict(
            env_name=self.spec_.env_name,
            robots=list(self.spec_.robots),
            controller_configs=load_composite_controller_config(robot="Panda"),
            has_renderer=False,
            has_offscreen_renderer=bool(cameras),
            use_camera_obs=bool(cameras),
            **camera_kwargs,
            use_object_obs=True,
            reward_shaping=False,
            control_freq=20,
            ignore_done=True,
            hard_reset=False,
            # An unseeded build draws Lift's cube anew in each process, so that one reset
            # seed gave each rollout worker another state (first observations up to ~1e-3 apart).
            seed=model_seed,
            **dict(self.spec_.extra_kwargs),
        )
        kwargs.update(suite_kwargs)
        self.env_kwargs = {k: v for k, v in kwargs.items() if k != "env_name"}
        self.suite = robosuite.make(**kwargs)
        self._reseed(seed)
        # Compile the model once from its own XML, as any instance restoring our states will:
        # the XML rounds floats, and only then do a restore and the original simulate alike.
        self._model_xml = self.suite.sim.model.get_xml()
        self._rebuild(self._model_xml)
        raw = self._observe()
        missing = [k for k in self.obs_keys if k not in raw]
        if missing:
            raise ValueError(f"{task} has no observation keys {missing}; it has {sorted(raw)}")
        self.observation_space = gym.spaces.Dict([(k, self._space(k, raw[k].shape)) for k in self.obs_keys])
        low, high = self.suite.action_spec
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.gripper_hysteresis = float(gripper_hysteresis)
        self._gripper_dims = self._find_gripper_dims()
        self._succeeded = False

    # --- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._reseed(seed)
        self.suite.reset()
        return self._fresh_observation(), self._info()

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"{self.task} expects actions of shape {self.action_space.shape}, got {action.shape}")
        if self.gripper_hysteresis > 0:
            action = self._held_gripper(action)
        raw, reward, _, _ = self.suite.step(np.clip(action, self.action_space.low, self.action_space.high))
        solved = bool(self.suite._check_success())
        self._succeeded |= solved
        terminated = self._succeeded and self.terminate_on_success
        return self._select(raw), float(solved), terminated, False, self._info()

    def close(self) -> None:
        self.suite.close()

    # --- state protocol of MultiAttemptWrapper -------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """robomimic's state dict: the model XML and the flattened MuJoCo state."""
        return {"model": self._model_xml, "states": np.array(self.suite.sim.get_state().flatten())}

    def reset_to(self, state: dict[str, Any]):
        """Restore a state from :meth:`get_state` (or a robomimic file's ``states`` + ``model_file``)."""
        if "states" not in state:
            raise ValueError(f"a RoboMimic state needs 'states' (and usually 'model'), got keys {sorted(state)}")
        model = state.get("model")
        if model is not None and model != self._model_xml:
            # Another model (e.g. a different Lift cube size): rebuild it, as robomimic does.
            self._rebuild(model)
            self._model_xml = model
        else:
            self.suite.reset()
        self.suite.sim.set_state_from_flattened(np.asarray(state["states"]))
        self.suite.sim.forward()
        for robot in self.suite.robots:
            # The OSC nullspace target is the qpos at controller load, and it is not in the state.
            robot._load_controller()
            robot.composite_controller.update_state()
            robot.composite_controller.reset()
        return self._fresh_observation(), self._info()

    # --- helpers ---------------------------------------------------------------------------
    def _reseed(self, seed: int | None) -> None:
        # In place: the placement samplers hold a reference to this same generator.
        self.suite.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def _find_gripper_dims(self) -> np.ndarray:
        """Where the grippers' commands sit in the action: each robot's slice of the action,
        in robot order, split by its composite controller into arm and gripper parts."""
        dims, offset = [], 0
        for robot in self.suite.robots:
            parts = robot.composite_controller._action_split_indexes
            dims += [offset + i for name, (lo, hi) in parts.items() if name.endswith("gripper") for i in range(lo, hi)]
            offset += robot.action_dim
        return np.asarray(dims)

    def _held_gripper(self, action: np.ndarray) -> np.ndarray:
        command = action[self._gripper_dims]
        firm = np.abs(command) >= self.gripper_hysteresis
        self._firm_gripper = np.where(firm, np.sign(command), self._firm_gripper)
        action = action.copy()
        action[self._gripper_dims] = self._firm_gripper
        return action

    def _rebuild(self, xml: str) -> None:
        self.suite.reset_from_xml_string(self.suite.edit_model_xml(xml))
        if self.cameras:  # a rebuilt model and render context start from the slow defaults
            fast_rendering(self.suite.sim)

    def _space(self, key: str, shape: tuple[int, ...]) -> gym.spaces.Box:
        if key in self._image_keys:
            return gym.spaces.Box(0, 255, shape, np.uint8)
        return gym.spaces.Box(-np.inf, np.inf, shape, np.float32)

    def _fresh_observation(self) -> dict[str, np.ndarray]:
        # Observables keep sampling timers, and after a reset relative fields lag one update:
        # restart the timers and force two updates so that reset and restore read the same.
        self._succeeded = False
        self._firm_gripper = -np.ones(len(self._gripper_dims))  # every episode starts open
        for observable in self.suite._observables.values():
            observable.reset()
        self.suite._get_observations(force_update=True)
        return self._select(self.suite._get_observations(force_update=True))

    def _observe(self) -> dict[str, np.ndarray]:
        raw = dict(self.suite._get_observations(force_update=True))
        raw["object"] = raw.get("object-state")
        return {k: v for k, v in raw.items() if v is not None}

    def _select(self, raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: self._convert(k, raw["object-state" if k == "object" else k]) for k in self.obs_keys}

    def _convert(self, key: str, value: np.ndarray) -> np.ndarray:
        if key in self._image_keys:  # OpenGL's rows run bottom-up; robomimic stores them top-down
            return np.ascontiguousarray(value[::-1], dtype=np.uint8)
        return np.asarray(value, dtype=np.float32)

    def _info(self) -> dict[str, Any]:
        return {"success": self._succeeded}
