"""Scripted demonstrators: Meta-World's shipped per-task experts, waypoint experts for robosuite.

No human RoboMimic data can be downloaded here, so demonstrations come from these. The
robosuite experts randomize their approach per episode (approach height, speed, grasp
point, yaw offset, short pauses) so that demonstrations vary the way human ones do.
An expert is reset with the unwrapped env and a generator, then called with observations.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Protocol

import numpy as np

from sime.envs.metaworld import MetaWorldEnv
from sime.envs.robomimic import RobomimicEnv


class Expert(Protocol):
    def reset(self, env: Any, rng: np.random.Generator) -> None: ...

    def __call__(self, obs: Any) -> np.ndarray: ...


class MetaWorldExpert:
    """Meta-World's own scripted policy for a task (stateless, single-mode)."""

    def __init__(self, task: str):
        from metaworld.policies import ENV_POLICY_MAP

        if task not in ENV_POLICY_MAP:
            raise ValueError(f"Meta-World ships no expert for {task!r}")
        self._policy = ENV_POLICY_MAP[task]()

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(self._policy.get_action(np.asarray(obs, np.float64)), -1.0, 1.0).astype(np.float32)


@dataclasses.dataclass
class Waypoint:
    """Drive the gripper to ``target()`` (world position) at ``yaw()``, gripper command fixed.

    The phase ends once within ``tolerance`` (metres, and 0.05 rad of yaw), or after
    ``hold`` steps when ``hold`` is set (grasping and releasing are timed, not reached).
    """

    target: Callable[[], np.ndarray]
    gripper: float
    yaw: Callable[[], float] | None = None
    tolerance: float = 0.01
    hold: int | None = None
    max_steps: int = 120


class WaypointExpert:
    """Follows a list of :class:`Waypoint` phases with OSC_POSE delta actions."""

    POS_SCALE = 0.05  # OSC_POSE output_max for position (m per unit action)
    ROT_SCALE = 0.5  # OSC_POSE output_max for rotation (rad per unit action)

    def reset(self, env: RobomimicEnv, rng: np.random.Generator) -> None:
        self.env = env
        self.rng = rng
        self.gain = float(rng.uniform(0.6, 1.0))  # approach speed
        self.phases = self.plan(env, rng)
        self.phase = 0
        self.steps_in_phase = 0
        self.pause = 0

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        raise NotImplementedError

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        phase = self.phases[min(self.phase, len(self.phases) - 1)]
        action = np.zeros(7, np.float32)
        action[6] = phase.gripper
        if self.pause > 0:  # a short hesitation, as people do
            self.pause -= 1
            return action
        pos = self.eef_pos()
        error = phase.target() - pos
        action[:3] = np.clip(error / self.POS_SCALE * self.gain, -1, 1)
        yaw_error = 0.0
        if phase.yaw is not None:
            yaw_error = _wrap(phase.yaw() - self.eef_yaw())
            action[5] = np.clip(yaw_error / self.ROT_SCALE * 1.5, -1, 1)
        self.steps_in_phase += 1
        reached = np.linalg.norm(error) < phase.tolerance and abs(yaw_error) < 0.05
        if (phase.hold is not None and self.steps_in_phase >= phase.hold) or (phase.hold is None and reached) or (
            self.steps_in_phase >= phase.max_steps
        ):
            self.phase += 1
            self.steps_in_phase = 0
            if self.rng.uniform() < 0.15:
                self.pause = int(self.rng.integers(2, 6))
        return action

    # --- simulator read-outs (privileged, as a scripted demonstrator may be) ---------------
    def eef_pos(self) -> np.ndarray:
        robot = self.env.suite.robots[0]
        return np.array(self.env.suite.sim.data.site_xpos[robot.eef_site_id["right"]])

    def eef_yaw(self) -> float:
        robot = self.env.suite.robots[0]
        rot = self.env.suite.sim.data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)
        return float(np.arctan2(rot[1, 0], rot[0, 0]))

    def body_pos(self, body_id: int) -> np.ndarray:
        return np.array(self.env.suite.sim.data.body_xpos[body_id])

    def body_yaw(self, body_id: int) -> float:
        rot = self.env.suite.sim.data.body_xmat[body_id].reshape(3, 3)
        return float(np.arctan2(rot[1, 0], rot[0, 0]))


def _wrap(angle: float, period: float = 2 * np.pi) -> float:
    """Angle difference wrapped into [−period/2, period/2)."""
    return float((angle + period / 2) % period - period / 2)


def _nearest_symmetric(target: float, current: float, period: float) -> float:
    """The yaw equivalent to ``target`` under a ``period`` symmetry that is closest to ``current``."""
    return current + _wrap(target - current, period)


class LiftExpert(WaypointExpert):
    """Above the cube → match its yaw (mod 90°) → descend → close → lift."""

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        cube = env.suite.cube_body_id
        offset = np.append(rng.uniform(-0.006, 0.006, 2), rng.uniform(-0.004, 0.002))
        height = rng.uniform(0.06, 0.14)
        yaw_offset = rng.uniform(-0.15, 0.15)
        yaw = lambda: _nearest_symmetric(self.body_yaw(cube) + yaw_offset, self.eef_yaw(), np.pi / 2)  # noqa: E731
        grasp = lambda: self.body_pos(cube) + offset  # noqa: E731
        return [
            Waypoint(lambda: grasp() + [0, 0, height], -1.0, yaw, tolerance=0.015),
            Waypoint(grasp, -1.0, yaw, tolerance=0.008),
            Waypoint(grasp, 1.0, hold=int(rng.integers(6, 10))),
            Waypoint(lambda: grasp() + [0, 0, 0.25], 1.0, max_steps=400),
        ]


class CanExpert(WaypointExpert):
    """Above the can → descend → close → lift over the bin wall → carry to its bin cell → lower → open."""

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        suite = env.suite
        can = suite.obj_body_id["Can"]
        goal = np.array(suite.target_bin_placements[suite.object_to_id["can"]])
        goal[:2] += rng.uniform(-0.02, 0.02, 2)
        offset = np.append(rng.uniform(-0.005, 0.005, 2), rng.uniform(0.0, 0.01))
        height = rng.uniform(0.06, 0.12)
        carry = suite.bin2_pos[2] + rng.uniform(0.2, 0.26)
        grasp = lambda: self.body_pos(can) + offset  # noqa: E731
        return [
            Waypoint(lambda: grasp() + [0, 0, height], -1.0, tolerance=0.015),
            Waypoint(grasp, -1.0, tolerance=0.008),
            Waypoint(grasp, 1.0, hold=int(rng.integers(6, 10))),
            Waypoint(lambda: np.append(self.eef_pos()[:2], carry), 1.0, tolerance=0.03),
            Waypoint(lambda: np.append(goal[:2], carry), 1.0, tolerance=0.02, max_steps=200),
            Waypoint(lambda: np.append(goal[:2], suite.bin2_pos[2] + 0.12), 1.0, tolerance=0.02),
            Waypoint(lambda: np.append(goal[:2], suite.bin2_pos[2] + 0.12), -1.0, hold=15),
        ]


class SquareExpert(WaypointExpert):
    """Above the nut's handle → match the handle's yaw → descend → close → lift → centre the nut
    over the square peg → lower it down the peg → open."""

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        suite, model = env.suite, env.suite.sim.model
        handle_site = model.site_name2id("SquareNut_handle_site")
        nut = suite.obj_body_id["SquareNut"]
        peg = self.body_pos(suite.peg1_body_id)
        table = suite.table_offset[2]
        peg_goal = peg[:2] + rng.uniform(-0.004, 0.004, 2)
        offset = np.append(rng.uniform(-0.004, 0.004, 2), rng.uniform(-0.004, 0.0))
        height = rng.uniform(0.06, 0.12)
        carry = table + rng.uniform(0.16, 0.2)
        handle = lambda: np.array(suite.sim.data.site_xpos[handle_site]) + offset  # noqa: E731
        yaw = lambda: _nearest_symmetric(self.body_yaw(nut) + np.pi / 2, self.eef_yaw(), np.pi)  # noqa: E731
        over_peg = lambda z: lambda: np.append(peg_goal + self.eef_pos()[:2] - self.body_pos(nut)[:2], z)  # noqa: E731
        # turn the held nut so that its square hole lines up with the square peg
        square_up = lambda: self.eef_yaw() + _wrap(self.body_yaw(suite.peg1_body_id) - self.body_yaw(nut), np.pi / 2)  # noqa: E731
        return [
            Waypoint(lambda: handle() + [0, 0, height], -1.0, yaw, tolerance=0.012),
            Waypoint(handle, -1.0, yaw, tolerance=0.006),
            Waypoint(handle, 1.0, hold=int(rng.integers(6, 10))),
            Waypoint(lambda: np.append(self.eef_pos()[:2], carry), 1.0, tolerance=0.02),
            Waypoint(over_peg(carry), 1.0, square_up, tolerance=0.006, max_steps=200),
            Waypoint(over_peg(table + 0.06), 1.0, square_up, tolerance=0.008),
            Waypoint(over_peg(table + 0.06), -1.0, hold=12),
        ]


def make_expert(task: str) -> Expert:
    """The scripted expert of a task: a RoboMimic task name or a Meta-World v3 name."""
    experts = {"Lift": LiftExpert, "Can": CanExpert, "Square": SquareExpert}
    if task in experts:
        return experts[task]()
    if task.endswith("-v3"):
        return MetaWorldExpert(task)
    raise ValueError(f"no scripted expert for {task!r}: robosuite experts exist for {sorted(experts)}; "
                     "other RoboMimic tasks need real robomimic demonstration files")
