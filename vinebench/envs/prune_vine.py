"""``vinebench/PruneVine-v0``: one step executes the next cut of a vine with the approach parameters given as the action.

Episode: the ground-truth cuts of one vine (:func:`vinebench.envs.cut_world.cut_targets`,
sorted along the row). Each step plans the next target with the action's
:class:`vinebench.approach.ApproachParams` (stand-off, tilt) and executes it in MuJoCo
(:func:`vinebench.sim_execution.execute_in_sim`: speeds, limits, closing, retreat); the vine keeps
what earlier steps did to it.

* Action: Box over the ranges of :func:`vinebench.approach.tunable` (physical units, in
  that order; ``env.unwrapped.param_names``).
* Observation: Dict ``target_pose`` (next target: position m world + quaternion wxyz),
  ``diameter`` [m], ``cuts_left`` (including this one), ``base_offset_m`` (target x minus
  platform x).
* Reward: the trial's cut score of that ground-truth cut (:func:`vinebench.scoring.score_trial`):
  1 when it was cut in its window, square, without touching protected structures, else 0.
* Terminated after the last cut; never truncated. ``info``: the attempt record, ``success``,
  ``reason``, ``sim_time_s`` (this cut, including any platform move), ``damaging``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim.spec import VineSpec
from vinebench.approach import RANGES, ApproachParams, tunable
from vinebench.envs.cut_world import CutWorld, cut_targets, resolve_vine
from vinebench.envs.replay import episode_state, restore_episode, start_episode


class PruneVineEnv(gym.Env):
    """See the module docstring. ``vine``: spec or file (default: the small generated vine of ``vine_seed``);
    ``scene_seed`` draws the arena's looks (fixed for the environment's life); ``tool``: the tool's name or file
    (as ``--tool`` takes it)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, vine: VineSpec | str | Path | None = None, vine_seed: int | None = None, robot: str = "panda",
                 render_mode: str | None = None, render_size: tuple[int, int] = (320, 240), scene_seed: int = 0,
                 tool: str = "bypass25") -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}: choose None or one of {self.metadata['render_modes']}")
        self._kwargs = {"vine": vine, "vine_seed": vine_seed, "robot": robot, "render_mode": render_mode,
                        "render_size": tuple(render_size), "scene_seed": scene_seed, "tool": str(tool)}
        self.vine = resolve_vine(vine, vine_seed)
        self.robot_name = robot
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.gt, self.targets = cut_targets(self.vine)
        if not self.targets:
            raise ValueError(f"vine {self.vine.name!r}: the ground truth asks for no cut; choose another vine")
        self.param_names = tunable()
        lo = np.array([RANGES[n][0] for n in self.param_names], np.float32)
        hi = np.array([RANGES[n][1] for n in self.param_names], np.float32)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        n = len(self.targets)
        self.observation_space = spaces.Dict({
            "target_pose": spaces.Box(-10.0, 10.0, (7,), np.float64),
            "diameter": spaces.Box(0.0, 1.0, (1,), np.float64),
            "cuts_left": spaces.Box(0.0, float(n), (1,), np.float64),
            "base_offset_m": spaces.Box(-10.0, 10.0, (1,), np.float64),
        })
        from control.tool_spec import load_tool

        self.world = CutWorld.build(self.vine, robot, np.random.default_rng(scene_seed), load_tool(tool))
        self._live = False
        self._k = 0
        self._renderer = None
        self._episode: dict[str, Any] | None = None

    # -- gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self._reset_from_generator()

    def _reset_from_generator(self):
        self._episode = start_episode(self)
        self.world.restore()
        self._live = True
        self._k = 0
        return self._obs(), {"targets": len(self.targets)}

    def step(self, action):
        if not self._live:
            raise RuntimeError("PruneVine-v0: call reset() before step()")
        if self._k >= len(self.targets):
            raise RuntimeError("PruneVine-v0: the episode has ended; call reset()")
        self._episode["actions"].append(np.array(action, copy=True))
        params = ApproachParams.from_vector(self.param_names, np.asarray(action, np.float64))
        attempt = self.execute_cut(self._k, params)
        result = self.score(self._k, attempt)
        self._k += 1
        terminated = self._k >= len(self.targets)
        info = {"attempt": attempt, "success": bool(result["gt"][0]["success"]), "reason": result["gt"][0]["reason"],
                "sim_time_s": float(attempt.get("sim_time_s", 0.0)), "damaging": len(result["damaging"]),
                "executed": attempt.get("status") == "executed"}
        return self._obs(), float(info["success"]), terminated, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from vinebench.envs.viewer import side_view

        if self._renderer is None:
            self._renderer = side_view(self.world.sim_world.model, self.vine, self.render_size)
        return self._renderer.render(self.world.sim_world.data)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- one cut --------------------------------------------------------------------------
    def execute_cut(self, k: int, params: ApproachParams) -> dict[str, Any]:
        """Plan and execute target ``k`` with ``params``; returns the attempt's JSON record
        (:meth:`vinebench.attempts.CutAttempt.to_json`, as results.json's ``execution`` holds it)."""
        from control.planner import Planner
        from vinebench.sim_execution import execute_in_sim

        w = self.world
        target = params.tilt(self.targets[k])
        planner = Planner(w.sim_world.robot, **w.checks,
                          rng=np.random.default_rng(int(self.np_random.integers(2**62))), **params.planner_kwargs())
        plan = planner.plan([target], w.sim_world.sim.base_x())
        attempts = execute_in_sim(w.sim_world, plan, params=params.to_motion_params(), index_of={target.id: k})
        return attempts[0].to_json()

    def score(self, k: int, attempt: dict[str, Any]) -> dict[str, Any]:
        """The trial's score of ground-truth cut ``k`` given its attempt."""
        from vinebench.scoring import score_trial

        return score_trial(self.vine, [self.gt[k]], [attempt], tool=self.world.sim_world.robot.tool).to_json()

    def _obs(self) -> dict[str, np.ndarray]:
        k = min(self._k, len(self.targets) - 1)
        t = self.targets[k]
        base = self.world.sim_world.sim.base_x()
        return {
            "target_pose": np.concatenate([t.position, t.quaternion]).astype(np.float64),
            "diameter": np.array([t.diameter], np.float64),
            "cuts_left": np.array([len(self.targets) - self._k], np.float64),
            "base_offset_m": np.array([float(t.position[0]) - base], np.float64),
        }

    # -- pickling: the constructor's arguments and the episode so far, replayed -----------
    def __getstate__(self) -> dict[str, Any]:
        return episode_state(self)

    def __setstate__(self, state: dict[str, Any]) -> None:
        restore_episode(self, state)
