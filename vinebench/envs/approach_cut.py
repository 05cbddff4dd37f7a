"""``vinebench/ApproachCut-v0``: approach and cut one pruning target on a vine, closed loop.

Episode. ``reset`` picks one planned ground-truth cut of the vine (planned once per
environment by :class:`control.planner.Planner` with the trial's collision checks)
and starts the arm still, a random 2-6 cm behind (and up to ~1 cm beside) its pre-cut
pose, the platform at the cut's stop. The agent drives the shear to the pre-cut pose,
then along the approach to the cut pose.

Action (normalized Box in [-1, 1]): ``action_type="twist"`` (default) is the tool's
twist in the world frame, (vx, vy, vz, wx, wy, wz) times (``max_tool_speed`` m/s,
``max_tool_rate`` rad/s), turned into joint velocity references by the damped
pseudo-inverse of the Pinocchio tool Jacobian; ``"joint"`` is joint velocity times half
the URDF limits. Either way the references are integrated at every 2 ms physics step
and tracked by computed torque (:class:`control.computed_torque.ComputedTorque`);
one environment step is ``control_dt`` (20 ms: 10 physics steps).

Closing (decided here): the shear closes **automatically** when the tool reaches the
cut pose (within :attr:`Tolerances.cut_position_m` and :attr:`Tolerances.cut_angle_rad`),
as the trial's executor does at the end of its approach; the arm then holds while the
blade closes and :class:`vinebench.sim_execution.CutTrigger` cuts the vine as it is at that
moment (bent by the approach). The episode terminates after that closing.

Reward per step (weights in :class:`RewardWeights`):

* progress: decrease of the distance to the current goal (pre-cut pose, then cut pose;
  position [m] + ``angle_weight_m`` per rad of orientation error);
* contact: minus the peak force [N] on protected structures this step (posts, wires,
  trunk, main cordon, kept canes: :func:`vinebench.scoring.contact_label`);
* pushing: minus the target point's displacement from rest beyond ``push_free_m`` [m];
* time: minus ``time`` per simulated second (default 0, off);
* cut: ``cut_bonus`` when the cut succeeds by the trial's rules
  (:func:`vinebench.scoring.score_trial`: in its window, square, no protected contact
  above the force limit), minus ``miss_penalty`` otherwise.

Terminated on the closing or on damage (a protected contact above the scoring force
limit, ``damage_penalty``); truncated after ``time_limit_s`` of simulated time.
``obs_mode="rgbd"`` adds the camera's colour and exact depth [m] at ``image_size``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sim.scene import TIMESTEP_S
from sim.spec import VineSpec
from vinebench.envs.cut_world import CutWorld, cut_targets, resolve_vine, vine_key
from vinebench.envs.replay import episode_state, restore_episode, start_episode

OBS_MODES = ("state", "rgbd")
ACTION_TYPES = ("twist", "joint")
#: Observation bounds: poses [m] (quaternion parts lie in [-1, 1]), depth [m]; joint speeds are
#: bounded by twice the URDF limits. Values beyond are clipped (a collision can spike a speed).
POSE_BOUND_M = 10.0
MAX_DEPTH_M = 20.0


@dataclass(frozen=True)
class RewardWeights:
    """progress [1/m]; angle_weight_m [m/rad] (orientation error's share of the goal distance);
    contact [1/N]; push [1/m] beyond push_free_m [m]; cut_bonus, miss_penalty, damage_penalty [-];
    time [1/s] per simulated second (0: none; a shaping term that favours quick approaches)."""

    progress: float = 10.0
    angle_weight_m: float = 0.05
    contact: float = 0.02
    push: float = 20.0
    push_free_m: float = 0.005
    cut_bonus: float = 10.0
    miss_penalty: float = 2.0
    damage_penalty: float = 10.0
    time: float = 0.0


@dataclass(frozen=True)
class Tolerances:
    """When the pre-cut pose counts as reached and when the shear closes (position [m], angle [rad])."""

    pre_position_m: float = 0.01
    pre_angle_rad: float = 0.15
    cut_position_m: float = 0.005
    cut_angle_rad: float = 0.15

    def at_pre_cut(self, errors: tuple[float, float]) -> bool:
        """Whether (position [m], angle [rad]) errors to the pre-cut pose count as reached."""
        return errors[0] < self.pre_position_m and errors[1] < self.pre_angle_rad

    def at_cut(self, errors: tuple[float, float]) -> bool:
        """Whether (position [m], angle [rad]) errors to the cut pose close the shear."""
        return errors[0] < self.cut_position_m and errors[1] < self.cut_angle_rad


#: Planned cuts per (vine content, robot, scene seed): planning (IK + collision checks, ~0.5 s a cut)
#: is deterministic, so environments on the same vine share it.
_PLANS: dict[tuple[str, str, int], list] = {}


class NoPlannableCut(ValueError):
    """The vine has no ground-truth cut the planner can reach (another vine is needed)."""


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


def _pose7(T: np.ndarray) -> np.ndarray:
    """[x, y, z, qw, qx, qy, qz] of a 4x4 pose."""
    return np.concatenate([T[:3, 3], _quat(T[:3, :3])])


def pose_errors(T: np.ndarray, T_goal: np.ndarray) -> tuple[float, float]:
    """(position error [m], rotation angle [rad]) of the 4x4 pose ``T`` from ``T_goal``."""
    c = (np.trace(T[:3, :3].T @ T_goal[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(T[:3, 3] - T_goal[:3, 3])), float(math.acos(min(1.0, max(-1.0, c))))


def cut_poses(cut) -> tuple[np.ndarray, np.ndarray]:
    """(cut pose, pre-cut pose) in the world (4x4) of a planned cut (:class:`control.planner.PlannedCut`): the
    pre-cut pose lies the approach's length (the stand-off [m]) back along the tool's z axis."""
    T_cut = np.array(cut.tool_pose, float)
    T_pre = T_cut.copy()
    T_pre[:3, 3] -= float(cut.approach.s[-1]) * T_cut[:3, 2]
    return T_cut, T_pre


def state_observation(q: np.ndarray, dq: np.ndarray, T_tool: np.ndarray, T_cut: np.ndarray, T_pre: np.ndarray,
                      phase: int, v_bound: np.ndarray) -> dict[str, np.ndarray]:
    """The state part of the observation (the table of docs/envs.md): joints [rad] and speeds [rad/s]
    (clipped to ``v_bound``), the tool's world pose ``T_tool``, and the cut and pre-cut poses (world 4x4)
    seen from the tool. A trial's learned approach builds its observation with this too."""
    inv = np.linalg.inv(T_tool)
    return {
        "joint_pos": np.clip(q, -2 * np.pi, 2 * np.pi),
        "joint_vel": np.clip(dq, -v_bound, v_bound),
        "tool_pose": np.clip(_pose7(T_tool), -POSE_BOUND_M, POSE_BOUND_M),
        "target_in_tool": np.clip(_pose7(inv @ T_cut), -POSE_BOUND_M, POSE_BOUND_M),
        "pre_cut_in_tool": np.clip(_pose7(inv @ T_pre), -POSE_BOUND_M, POSE_BOUND_M),
        "phase": np.array([float(phase)]),
    }


class ApproachCutEnv(gym.Env):
    """See the module docstring. ``vine``: spec or file (default: the small generated vine of ``vine_seed``);
    ``scene_seed`` draws the arena's looks (fixed for the environment's life); ``tool``: a shipped tool's
    name or a ``vinebench.tool/1`` file (docs/tools.md)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, vine: VineSpec | str | Path | None = None, vine_seed: int | None = None, robot: str = "panda",
                 obs_mode: str = "state", action_type: str = "twist", render_mode: str | None = None,
                 control_dt: float = 0.02, time_limit_s: float = 3.0, image_size: tuple[int, int] = (128, 96),
                 render_size: tuple[int, int] = (320, 240), scene_seed: int = 0, max_tool_speed: float = 0.15,
                 max_tool_rate: float = 0.6, weights: RewardWeights | dict | None = None,
                 tolerances: Tolerances | dict | None = None, tool: str = "bypass25") -> None:
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode {obs_mode!r}: choose one of {', '.join(OBS_MODES)}")
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type {action_type!r}: choose one of {', '.join(ACTION_TYPES)}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}: choose None or one of {self.metadata['render_modes']}")
        n_sub = int(round(control_dt / TIMESTEP_S))
        if n_sub < 1 or abs(n_sub * TIMESTEP_S - control_dt) > 1e-9:
            raise ValueError(f"control_dt {control_dt} s: must be a positive multiple of the {TIMESTEP_S} s physics step")
        if time_limit_s <= 0:
            raise ValueError(f"time_limit_s {time_limit_s}: must be positive")
        weights = RewardWeights(**weights) if isinstance(weights, dict) else (weights or RewardWeights())
        tolerances = Tolerances(**tolerances) if isinstance(tolerances, dict) else (tolerances or Tolerances())
        self._kwargs = dict(vine=vine, vine_seed=vine_seed, robot=robot, obs_mode=obs_mode, action_type=action_type,
                            render_mode=render_mode, control_dt=control_dt, time_limit_s=time_limit_s,
                            image_size=tuple(image_size), render_size=tuple(render_size), scene_seed=scene_seed,
                            max_tool_speed=max_tool_speed, max_tool_rate=max_tool_rate, weights=asdict(weights),
                            tolerances=asdict(tolerances), tool=str(tool))
        self.vine = resolve_vine(vine, vine_seed)
        self.obs_mode, self.action_type, self.render_mode = obs_mode, action_type, render_mode
        self.n_sub, self.time_limit_s = n_sub, float(time_limit_s)
        self.image_size, self.render_size = tuple(image_size), tuple(render_size)
        self.max_tool_speed, self.max_tool_rate = float(max_tool_speed), float(max_tool_rate)
        self.weights, self.tol = weights, tolerances

        from control.computed_torque import ComputedTorque
        from vinebench.scoring import ScoringParams, kept_parts

        from control.tool_spec import load_tool

        self.world = CutWorld.build(self.vine, robot, np.random.default_rng(scene_seed), load_tool(tool))
        w = self.world.sim_world
        self.robot = w.robot
        self.law = ComputedTorque(self.robot)
        self.gt, targets = cut_targets(self.vine)
        key = (vine_key(self.vine), robot, int(scene_seed), json.dumps(self.robot.tool.to_json(), sort_keys=True))
        if key not in _PLANS:
            from control.planner import Planner

            planner = Planner(self.robot, **self.world.checks,
                              rng=np.random.default_rng(0))
            _PLANS[key] = planner.plan(targets, self.world.base_x).cuts
        self.cuts = _PLANS[key]
        if not self.cuts:
            raise NoPlannableCut(f"vine {self.vine.name!r}: no ground-truth cut can be planned; choose another vine")
        self.gt_of = {f"gt{k}": g for k, g in enumerate(self.gt)}
        self.scoring = ScoringParams()
        self._kept, _, self._kept_to = kept_parts(self.vine, self.gt)

        nq = self.robot.nq
        self._v_bound = 2.0 * self.robot.v_max
        self.action_space = spaces.Box(-1.0, 1.0, (6 if action_type == "twist" else nq,), np.float32)
        obs = {
            "joint_pos": spaces.Box(-2 * np.pi, 2 * np.pi, (nq,), np.float64),
            "joint_vel": spaces.Box(-self._v_bound, self._v_bound, (nq,), np.float64),
            "tool_pose": spaces.Box(-POSE_BOUND_M, POSE_BOUND_M, (7,), np.float64),
            "target_in_tool": spaces.Box(-POSE_BOUND_M, POSE_BOUND_M, (7,), np.float64),
            "pre_cut_in_tool": spaces.Box(-POSE_BOUND_M, POSE_BOUND_M, (7,), np.float64),
            "phase": spaces.Box(0.0, 1.0, (1,), np.float64),
        }
        if obs_mode == "rgbd":
            W, H = self.image_size
            obs["rgb"] = spaces.Box(0, 255, (H, W, 3), np.uint8)
            obs["depth"] = spaces.Box(0.0, MAX_DEPTH_M, (H, W), np.float32)
        self.observation_space = spaces.Dict(obs)
        self._camera = None
        self._eye = None
        self._viewer = None
        self._episode: dict[str, Any] | None = None
        self._live = False

    # -- episode --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self._reset_from_generator()

    def _reset_from_generator(self):
        from control.ik import solve_pose

        self._episode = start_episode(self)
        rng = self.np_random
        w = self.world.sim_world
        d = w.data
        self.world.restore()

        self.cut = self.cuts[int(rng.integers(len(self.cuts)))]
        self.g = self.gt_of[self.cut.target.id]
        mount = self.robot.info.mount
        self.world_from_base = mount.world_from_base(self.cut.base_x)
        self.T_cut, self.T_pre = cut_poses(self.cut)
        T0 = self.T_pre.copy()
        back = rng.uniform(0.02, 0.06)
        side = rng.normal(0.0, 0.005, size=2)
        T0[:3, 3] += -back * T0[:3, 2] + side[0] * T0[:3, 0] + side[1] * T0[:3, 1]
        res = solve_pose(self.robot, np.linalg.inv(self.world_from_base) @ T0, self.cut.q_pre)
        q0 = res.q if res.success else self.cut.q_pre.copy()
        w.sim.reset(q0, self.cut.base_x)
        w.monitor.take()
        self.q_ref = q0.copy()
        self.t0 = float(d.time)
        self.phase = 0
        self.organ = int(self.g["window"]["organ"])
        self._seg = w.scene.segment_at(self.organ, float(self.g["s"]))
        self.rest_point = self._target_point()
        self.d_prev = self._goal_distance()
        self.contacts: dict[tuple, dict] = {}
        self._live = True
        return self._obs(), {"target": self.cut.target.id, "organ": self.organ}

    def step(self, action):
        if not self._live:
            raise RuntimeError("ApproachCut-v0: call reset() before step() (and again after the episode ends)")
        self._episode["actions"].append(np.array(action, copy=True))
        w = self.world.sim_world
        d = w.data
        dq_ref = self._joint_rates(np.clip(np.asarray(action, np.float64), -1.0, 1.0))
        lo, hi = self.robot.q_lower, self.robot.q_upper
        zero = np.zeros(self.robot.nq)
        for _ in range(self.n_sub):
            q_next = self.q_ref + dq_ref * TIMESTEP_S
            dq = np.where((q_next < lo) | (q_next > hi), 0.0, dq_ref)
            self.q_ref = np.clip(q_next, lo, hi)
            self._physics_step(dq, zero, "approach")
        W = self.weights
        terms = {"progress": 0.0, "contact": 0.0, "push": 0.0, "cut": 0.0, "damage": 0.0,
                 "time": -W.time * self.n_sub * TIMESTEP_S}
        d_now = self._goal_distance()
        terms["progress"] = W.progress * (self.d_prev - d_now)
        self.d_prev = d_now
        if self.phase == 0 and self.tol.at_pre_cut(self._errors(self.T_pre)):
            self.phase = 1
            self.d_prev = self._goal_distance()
        force = self._protected_force(w.monitor.take())
        terms["contact"] = -W.contact * force
        push = float(np.linalg.norm(self._target_point() - self.rest_point))
        terms["push"] = -W.push * max(0.0, push - W.push_free_m)
        terminated = False
        info: dict[str, Any] = {"phase": "pre_cut" if self.phase == 0 else "approach", "push_m": push,
                                "protected_force_n": force}
        if force > self.scoring.force_limit_n:
            terms["damage"] = -W.damage_penalty
            terminated = True
            info["damage"] = True
        elif self.phase == 1:
            if self.tol.at_cut(self._errors(self.T_cut)):
                result = self._close()
                ok = bool(result["gt"][0]["success"])
                terms["cut"] = W.cut_bonus if ok else -W.miss_penalty
                info.update(cut=True, success=ok, reason=result["gt"][0]["reason"], cuts=result["cuts"],
                            closing_force_n=result["closing_force_n"])
                terminated = True
        truncated = not terminated and float(d.time) - self.t0 >= self.time_limit_s - 1e-9
        if terminated or truncated:
            self._live = False
        info["reward_terms"] = terms
        return self._obs(), float(sum(terms.values())), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from vinebench.envs.viewer import side_view

        if self._viewer is None:
            self._viewer = side_view(self.world.sim_world.model, self.vine, self.render_size)
        return self._viewer.render(self.world.sim_world.data)

    def close(self) -> None:
        for r in (self._viewer, self._eye):
            if r is not None:
                r.close()
        self._viewer = self._eye = None

    # -- internals --------------------------------------------------------------------------
    def _physics_step(self, dq_ref: np.ndarray, ddq_ref: np.ndarray, phase: str) -> None:
        w = self.world.sim_world
        q, dq = w.sim.read()
        w.sim.command_torque(self.law.torque(q, dq, self.q_ref, dq_ref, ddq_ref))
        w.monitor.step(w.data, phase)
        if phase == "close":
            w.trigger.step(w.model, w.data, w.sim.blade_closed())
        w.sim.step()

    def _joint_rates(self, a: np.ndarray) -> np.ndarray:
        """Joint velocity references [rad/s] for a normalized action."""
        v_lim = 0.5 * self.robot.v_max
        if self.action_type == "joint":
            return a * v_lim
        from control.twist import joint_rates_for_twist

        twist_w = np.concatenate([a[:3] * self.max_tool_speed, a[3:] * self.max_tool_rate])
        q, _ = self.world.sim_world.sim.read()
        return joint_rates_for_twist(self.robot, q, self.world_from_base, twist_w, v_lim)

    def _tool(self) -> np.ndarray:
        return self.world.sim_world.sim.tool_pose()

    def _errors(self, T_goal: np.ndarray) -> tuple[float, float]:
        return pose_errors(self._tool(), T_goal)

    def _goal_distance(self) -> float:
        p, a = self._errors(self.T_pre if self.phase == 0 else self.T_cut)
        return p + self.weights.angle_weight_m * a

    def _target_point(self) -> np.ndarray:
        """[m, world] the target's point on its (compliant) organ now."""
        w = self.world.sim_world
        _, g, s0, s1 = self._seg
        axis = w.data.geom_xmat[g].reshape(3, 3)[:, 2]
        half = w.model.geom_size[g, 1]
        t = (float(self.g["s"]) - s0) / (s1 - s0) if s1 > s0 else 0.5
        return w.data.geom_xpos[g] + axis * (2 * half) * (t - 0.5)

    def _protected_force(self, peaks: list[dict]) -> float:
        """Largest force [N] on a protected structure among this step's contact peaks; keeps the episode's peaks."""
        from vinebench.scoring import contact_label

        worst = 0.0
        for c in peaks:
            key = (c["with"], c["organ"])
            if key not in self.contacts or c["peak_force_n"] > self.contacts[key]["peak_force_n"]:
                self.contacts[key] = c
            if contact_label(self.vine, c, self.organ, self._kept, self._kept_to) is not None:
                worst = max(worst, float(c["peak_force_n"]))
        return worst

    def _close(self) -> dict[str, Any]:
        """Close the shear holding the arm; score the attempt as the trial does."""
        from vinebench.scoring import score_trial

        w = self.world.sim_world
        w.trigger.arm(w.model)
        w.sim.command_shear(True)
        zero = np.zeros(self.robot.nq)
        for _ in range(int(round(0.5 / TIMESTEP_S))):
            self._physics_step(zero, zero, "close")
            if w.trigger.fired:
                break
        w.trigger.release(w.data)  # the blade's reaction acted for the step of the cut
        closing_force = self._protected_force(w.monitor.take())
        t = self.cut.target
        note = w.trigger.stall_note()
        attempt = {"index": 0, "target": {"id": t.id, "organ": t.organ_id, "point": [float(v) for v in t.position]},
                   "status": "executed", "reason": None, "cuts": [e.to_dict() for e in w.trigger.events],
                   "contacts": list(self.contacts.values()),
                   **({"stalled": note} if note else {})}
        result = score_trial(self.vine, [self.g], [attempt], self.scoring, tool=self.robot.tool).to_json()
        result["cuts"] = attempt["cuts"]
        result["closing_force_n"] = closing_force
        return result

    def _obs(self) -> dict[str, np.ndarray]:
        q, dq = self.world.sim_world.sim.read()
        obs = state_observation(q, dq, self._tool(), self.T_cut, self.T_pre, self.phase, self._v_bound)
        if self.obs_mode == "rgbd":
            rgb, depth = self._rgbd()
            obs["rgb"], obs["depth"] = rgb, np.clip(depth, 0.0, MAX_DEPTH_M)
        return obs

    def _rgbd(self) -> tuple[np.ndarray, np.ndarray]:
        from sim.camera import camera_for_vine
        from vinebench.envs.viewer import SideView

        if self._eye is None:
            self._eye = SideView(self.world.sim_world.model, camera_for_vine(self.vine, None, *self.image_size),
                                 self.image_size)
        return self._eye.render_rgbd(self.world.sim_world.data)

    # -- pickling by replay (vinebench.envs.replay) ------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        return episode_state(self)

    def __setstate__(self, state: dict[str, Any]) -> None:
        restore_episode(self, state)
