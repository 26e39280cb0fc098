"""Scripted demonstrators with distinct strategies, for robosuite and Meta-World tasks.

No human RoboMimic data can be downloaded here, so demonstrations come from these. Human
demonstrations differ by *strategy* (which way around an obstacle, which side to approach
from): the modes that modal-level exploration switches between. So each expert here has a
set of named strategies, one drawn per demonstration (or fixed with ``strategy=``), each
of which solves the task on its own. Nuisance variation the policy cannot observe (speed,
pauses, small offsets) is a separate knob, ``nuisance=True``, off by default: it makes
outcomes random per attempt instead of decided by the state.

An expert is reset with the unwrapped env and a generator, then called with observations;
after ``reset`` its ``strategy`` attribute names the strategy it plays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from sime.envs.robomimic import RobomimicEnv


class Expert(Protocol):
    strategies: tuple[str, ...]
    strategy: str

    def reset(self, env: Any, rng: np.random.Generator) -> None: ...

    def __call__(self, obs: Any) -> np.ndarray: ...


def _check_strategy(expert: Any, strategy: str | None) -> str | None:
    if strategy is not None and strategy not in expert.strategies:
        raise ValueError(f"{type(expert).__name__} has strategies {expert.strategies}, got {strategy!r}")
    return strategy


def _draw_strategy(expert: Any, env: Any, rng: np.random.Generator) -> str:
    if expert.fixed_strategy is not None:
        return expert.fixed_strategy
    if expert.by_state:
        return expert.choose(env, rng)
    return expert.strategies[int(rng.integers(len(expert.strategies)))]


class MetaWorldExpert:
    """Meta-World's own scripted policy for a task (stateless, one strategy)."""

    strategies = ("shipped",)
    by_state = False

    def __init__(self, task: str, strategy: str | None = None, nuisance: bool = False, by_state: bool = False):
        from metaworld.policies import ENV_POLICY_MAP

        if task not in ENV_POLICY_MAP:
            raise ValueError(f"Meta-World ships no expert for {task!r}")
        self._policy = ENV_POLICY_MAP[task]()
        self.fixed_strategy = _check_strategy(self, strategy)
        self.strategy = "shipped"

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
    """Follows a list of :class:`Waypoint` phases with OSC_POSE delta actions.

    Strategies ``left`` and ``right`` approach the object through a via point 10 cm to that
    side (world y) of it; both solve the task. With ``by_state``, the strategy is the one a
    person would pick for the state: the side the object lies on (:meth:`side_coordinate`
    above or below 0), drawn at random within ``BAND`` of the middle.
    """

    POS_SCALE = 0.05  # OSC_POSE output_max for position (m per unit action)
    ROT_SCALE = 0.5  # OSC_POSE output_max for rotation (rad per unit action)
    SIDE = {"left": 1.0, "right": -1.0}  # the via point's world-y direction
    strategies = ("left", "right")
    BAND = 0.01  # m either side of the middle where a person might take either side

    def __init__(self, strategy: str | None = None, nuisance: bool = False, by_state: bool = False):
        self.fixed_strategy = _check_strategy(self, strategy)
        self.nuisance, self.by_state = nuisance, by_state

    def side_coordinate(self, env: RobomimicEnv) -> float:
        """Where the object lies across the workspace (m, world y from its placement's middle)."""
        raise NotImplementedError

    def choose(self, env: RobomimicEnv, rng: np.random.Generator) -> str:
        y = self.side_coordinate(env) + rng.uniform(-self.BAND, self.BAND)
        return "left" if y > 0 else "right"

    def reset(self, env: RobomimicEnv, rng: np.random.Generator) -> None:
        self.env = env
        self.rng = rng
        self.strategy = _draw_strategy(self, env, rng)
        self.gain = float(rng.uniform(0.6, 1.0)) if self.nuisance else 0.8  # approach speed
        self.phases = self.plan(env, rng)
        self.phase = 0
        self.steps_in_phase = 0
        self.pause = 0

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        raise NotImplementedError

    def vary(self, low, high) -> Any:
        """A nuisance draw in [low, high] with ``nuisance=True``, else the midpoint."""
        low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        value = self.rng.uniform(low, high) if self.nuisance else (low + high) / 2
        return float(value) if value.ndim == 0 else value

    def hold(self) -> int:
        """Steps to hold the gripper closed before lifting."""
        return int(self.rng.integers(6, 10)) if self.nuisance else 8

    def via(self, target: Callable[[], np.ndarray], height: float) -> Waypoint:
        """The strategy's via point: 10 cm to its side of ``target`` and ``height`` above it."""
        side = self.SIDE[self.strategy]
        return Waypoint(lambda: target() + [0.0, 0.1 * side, height], -1.0, tolerance=0.03)

    def grasp_yaw(self, target: Callable[[], float], period: float) -> Callable[[], float]:
        """Grasp yaw ``target`` (mod ``period``), the equivalent nearest the gripper's yaw."""
        return lambda: _nearest_symmetric(target(), self.eef_yaw(), period)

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
        if (
            (phase.hold is not None and self.steps_in_phase >= phase.hold)
            or (phase.hold is None and reached)
            or (self.steps_in_phase >= phase.max_steps)
        ):
            self.phase += 1
            self.steps_in_phase = 0
            if self.nuisance and self.rng.uniform() < 0.15:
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
    """Via point beside the cube → above it at its yaw (mod 90°) → descend → close → lift."""

    def side_coordinate(self, env: RobomimicEnv) -> float:
        return float(env.suite.sim.data.body_xpos[env.suite.cube_body_id][1])  # placed in y ∈ [−0.03, 0.03]

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        cube = env.suite.cube_body_id
        offset = self.vary([-0.006, -0.006, -0.004], [0.006, 0.006, 0.002])
        height = self.vary(0.06, 0.14)
        yaw_offset = self.vary(-0.15, 0.15)
        yaw = self.grasp_yaw(lambda: self.body_yaw(cube) + yaw_offset, np.pi / 2)
        grasp = lambda: self.body_pos(cube) + offset  # noqa: E731
        return [
            self.via(grasp, height),
            Waypoint(lambda: grasp() + [0, 0, height], -1.0, yaw, tolerance=0.015),
            Waypoint(grasp, -1.0, yaw, tolerance=0.008),
            Waypoint(grasp, 1.0, hold=self.hold()),
            Waypoint(lambda: grasp() + [0, 0, 0.25], 1.0, max_steps=400),
        ]


class CanExpert(WaypointExpert):
    """Via point beside the can → above it → descend → close → lift over the bin wall →
    carry to its bin cell → lower → open."""

    def side_coordinate(self, env: RobomimicEnv) -> float:
        suite = env.suite
        return float(suite.sim.data.body_xpos[suite.obj_body_id["Can"]][1] - suite.bin1_pos[1])

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        suite = env.suite
        can = suite.obj_body_id["Can"]
        goal = np.array(suite.target_bin_placements[suite.object_to_id["can"]])
        goal[:2] += self.vary([-0.02, -0.02], [0.02, 0.02])
        offset = self.vary([-0.005, -0.005, 0.0], [0.005, 0.005, 0.01])
        height = self.vary(0.06, 0.12)
        carry = suite.bin2_pos[2] + self.vary(0.2, 0.26)
        grasp = lambda: self.body_pos(can) + offset  # noqa: E731
        return [
            self.via(grasp, height),
            Waypoint(lambda: grasp() + [0, 0, height], -1.0, tolerance=0.015),
            Waypoint(grasp, -1.0, tolerance=0.008),
            Waypoint(grasp, 1.0, hold=self.hold()),
            Waypoint(lambda: np.append(self.eef_pos()[:2], carry), 1.0, tolerance=0.03),
            Waypoint(lambda: np.append(goal[:2], carry), 1.0, tolerance=0.02, max_steps=200),
            Waypoint(lambda: np.append(goal[:2], suite.bin2_pos[2] + 0.12), 1.0, tolerance=0.02),
            Waypoint(lambda: np.append(goal[:2], suite.bin2_pos[2] + 0.12), -1.0, hold=15),
        ]


class SquareExpert(WaypointExpert):
    """Via point beside the nut's handle → above it at the handle's yaw → settle → descend →
    close → lift → centre the nut over the square peg → lower it down the peg → open → press."""

    def side_coordinate(self, env: RobomimicEnv) -> float:
        suite = env.suite
        # robosuite places the square nut at y in [0.11, 0.225] from the table's centre
        return float(suite.sim.data.body_xpos[suite.obj_body_id["SquareNut"]][1] - suite.table_offset[1] - 0.1675)

    def plan(self, env: RobomimicEnv, rng: np.random.Generator) -> list[Waypoint]:
        suite, model = env.suite, env.suite.sim.model
        handle_site = model.site_name2id("SquareNut_handle_site")
        nut = suite.obj_body_id["SquareNut"]
        peg = self.body_pos(suite.peg1_body_id)
        table = suite.table_offset[2]
        peg_goal = peg[:2] + self.vary([-0.004, -0.004], [0.004, 0.004])
        offset = self.vary([-0.004, -0.004, -0.004], [0.004, 0.004, 0.0])
        height = self.vary(0.06, 0.12)
        carry = table + self.vary(0.16, 0.2)
        handle = lambda: np.array(suite.sim.data.site_xpos[handle_site]) + offset  # noqa: E731
        hover = lambda: handle() + [0, 0, height]  # noqa: E731
        yaw = self.grasp_yaw(lambda: self.body_yaw(nut) + np.pi / 2, np.pi)
        over_peg = lambda z: lambda: np.append(peg_goal + self.eef_pos()[:2] - self.body_pos(nut)[:2], z)  # noqa: E731
        # turn the held nut so that its square hole lines up with the square peg
        square_up = lambda: self.eef_yaw() + _wrap(self.body_yaw(suite.peg1_body_id) - self.body_yaw(nut), np.pi / 2)  # noqa: E731
        return [
            self.via(handle, height),
            Waypoint(hover, -1.0, yaw, tolerance=0.012),
            # settle: the arm reaches the hover point still moving and coasted 3-4 cm past it,
            # landing a finger on the nut's ring (descents stalled for 120 steps)
            Waypoint(hover, -1.0, yaw, hold=20),
            # fingertips rest on the table about 5 mm above the handle target: 8 mm ends the descent
            Waypoint(handle, -1.0, yaw, tolerance=0.008),
            Waypoint(handle, 1.0, hold=self.hold()),
            Waypoint(lambda: np.append(self.eef_pos()[:2], carry), 1.0, tolerance=0.02),
            # centred to 2 mm before lowering (6 mm before; measured together with the press below)
            Waypoint(over_peg(carry), 1.0, square_up, tolerance=0.002, max_steps=200),
            Waypoint(over_peg(table + 0.06), 1.0, square_up, tolerance=0.008),
            Waypoint(over_peg(table + 0.06), -1.0, hold=12),
            # a nut that tilts in the grasp can stick on the peg after release: press it down
            Waypoint(lambda: np.append(self.eef_pos()[:2], table + 0.02), -1.0, hold=40),
        ]


class MetaWorldWallExpert:
    """Strategies around Meta-World's wall (x ∈ [−0.02, 0.22], y = 0.75, 0.12 m high):
    ``over`` it, around its ``left`` end or around its ``right`` end.

    ``reach-wall-v3`` moves the hand there; ``pick-place-wall-v3`` grasps the puck first and
    carries it; ``push-wall-v3`` grasps it and drags it along the table (the arm, stretched
    past the wall, lifts it 3–5 cm), so only around the wall's ends. Each strategy alone
    solves ≥ 98 % of states (``benchmarks/strategies.py``).
    With ``by_state`` the strategy follows the state as a person's would: left when the goal
    (reach) or the puck lies left (x < −THIRD), right when it lies right (x > THIRD), over in
    between (push-wall: left below x = 0, right above), drawn at random within ``BAND`` of
    each boundary.
    """

    STRATEGIES = {
        "reach-wall-v3": ("over", "left", "right"),
        "pick-place-wall-v3": ("over", "left", "right"),
        "push-wall-v3": ("left", "right"),
    }
    THIRD = 0.017  # m: placements span x ∈ [−0.05, 0.05]
    BAND = 0.005
    WALL_X = (-0.02, 0.22)
    WALL_Y = 0.75
    # the over route crosses at its start's x, up to 3 cm past the wall's left end; round an
    # end the route passes CLEARANCE beyond it. The wall's top is at 0.12 m; the fingers hang below the hand.
    END_MARGIN = 0.035
    OVER_MIN = 0.15
    CLEARANCE = 0.07  # m beside the wall's end
    OVER_Z = 0.30  # m, above the wall and the arm's sweep
    GAIN = 10.0  # P gain on position error, as Meta-World's own experts

    def __init__(self, task: str, strategy: str | None = None, nuisance: bool = False, by_state: bool = False):
        if task not in self.STRATEGIES:
            raise ValueError(f"MetaWorldWallExpert plays {sorted(self.STRATEGIES)}, got {task!r}")
        self.task, self.nuisance, self.by_state = task, nuisance, by_state
        self.strategies = self.STRATEGIES[task]
        self.fixed_strategy = _check_strategy(self, strategy)

    def choose(self, env: Any, rng: np.random.Generator) -> str:
        return self.strategy_for(self.task, env._mw._get_obs(), rng.uniform(-self.BAND, self.BAND))

    @classmethod
    def strategy_for(cls, task: str, obs: np.ndarray, jitter: float = 0.0) -> str:
        """The ``by_state`` strategy of the state whose Meta-World observation is ``obs``, its
        deciding x moved by ``jitter`` (the demonstrator draws it within ``BAND``; 0 names the
        state's own side, which is how a rollout's first observation says what the demos did there)."""
        x = (obs[-3] if task == "reach-wall-v3" else obs[4]) + jitter
        middle = 0.0 if "over" not in cls.STRATEGIES[task] else cls.THIRD
        return "left" if x < -middle else "right" if x > middle else "over"

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        self.strategy = _draw_strategy(self, env, rng)
        self.rng = rng
        self.phase = "carry" if self.task == "reach-wall-v3" else "above"
        self.waypoint = 0
        self.held = 0
        self.gain = self.GAIN * (float(rng.uniform(0.5, 1.0)) if self.nuisance else 1.0)
        self.start = None

    @classmethod
    def route_taken(cls, hand: np.ndarray) -> str:
        """Which way a hand path of shape (T, 3) went past the wall: ``over``, ``left``,
        ``right``, or ``none`` if it never reached the wall's far side (y > 0.75).

        Judged where the hand first crosses the wall's plane: beyond an end by more than
        ``END_MARGIN`` it went round that end; within that span it went over if it was
        above ``OVER_MIN`` and otherwise slipped round the nearer end."""
        hand = np.asarray(hand, np.float64)
        if hand.ndim != 2 or hand.shape[1] != 3:
            raise ValueError(f"hand must have shape (T, 3), got {hand.shape}")
        beyond = np.flatnonzero(hand[:, 1] > cls.WALL_Y)
        if len(beyond) == 0:
            return "none"
        x, _, z = hand[beyond[0]]
        low, high = cls.WALL_X
        if x < low - cls.END_MARGIN or x > high + cls.END_MARGIN or z < cls.OVER_MIN:
            return "left" if x < (low + high) / 2 else "right"
        return "over"

    def _route(self, goal: np.ndarray, height: float) -> list[np.ndarray]:
        if self.strategy == "over":
            return [np.r_[self.start[:2], self.OVER_Z], np.r_[goal[:2], self.OVER_Z], goal]
        x = self.WALL_X[0] - self.CLEARANCE if self.strategy == "left" else self.WALL_X[1] + self.CLEARANCE
        # past the wall at a height the arm can sweep, then straight to the goal
        return [np.r_[x, self.start[1], height], np.r_[x, goal[1], height], np.r_[goal[:2], height], goal]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float64)
        hand, puck, goal = obs[:3], obs[4:7], obs[-3:]
        grip = -1.0
        if self.phase == "above":  # over the puck, gripper open
            target = np.r_[puck[:2] + [-0.005, 0.0], puck[2] + 0.12]
            self.phase = "descend" if np.linalg.norm(target - hand) < 0.015 else self.phase
        elif self.phase == "descend":  # the open fingers stop about 3 cm above the puck's centre
            target = np.r_[puck[:2] + [-0.005, 0.0], puck[2]]
            self.phase = "close" if hand[2] - puck[2] < 0.035 else self.phase
        elif self.phase == "close":
            target, grip = hand, 1.0
            self.held += 1
            self.phase = "carry" if self.held >= 10 else self.phase
        else:
            carried = self.task != "reach-wall-v3"
            point = puck if carried else hand
            self.start = point.copy() if self.start is None else self.start
            # a pushed puck stays at the height it rests at; a carried one clears the table
            height = {"push-wall-v3": self.start[2], "pick-place-wall-v3": 0.05}.get(self.task, max(goal[2], 0.15))
            route = self._route(goal, height)
            waypoint = route[self.waypoint]
            # far from the base the arm cannot keep a pushed puck on the table: steer it in x-y only
            gap = (waypoint - point)[:2] if self.task == "push-wall-v3" else waypoint - point
            if self.waypoint < len(route) - 1 and np.linalg.norm(gap) < 0.02:
                self.waypoint += 1
            target = hand + (waypoint - point)  # the hand moves what it holds by the same amount
            grip = 1.0 if carried else -1.0
        action = np.r_[np.clip((target - hand) * self.gain, -1.0, 1.0), grip]
        return action.astype(np.float32)


def make_expert(task: str, strategy: str | None = None, nuisance: bool = False, by_state: bool = False) -> Expert:
    """The scripted expert of a task: a RoboMimic task name or a Meta-World v3 name.

    ``strategy`` fixes one of the expert's ``strategies``; otherwise each episode draws one,
    uniformly, or with ``by_state`` as a person would for its initial state. ``nuisance``
    adds random speed, pauses and offsets.
    """
    experts = {"Lift": LiftExpert, "Can": CanExpert, "Square": SquareExpert}
    if task in experts:
        return experts[task](strategy, nuisance, by_state)
    if task in MetaWorldWallExpert.STRATEGIES:
        return MetaWorldWallExpert(task, strategy, nuisance, by_state)
    if task.endswith("-v3"):
        return MetaWorldExpert(task, strategy, nuisance, by_state)
    raise ValueError(
        f"no scripted expert for {task!r}: robosuite experts exist for {sorted(experts)}; "
        "other RoboMimic tasks need real robomimic demonstration files"
    )
