"""Gymnasium contract of vinebench's environments (in the style of Gymnasium-Robotics' tests/test_envs.py):
check_env, same seed -> same rollout, pickling mid-episode, render modes, 2-env vector envs (sync and async),
registration; plus the approach parameters' file contract, a scripted approach that cuts and reads only the
observation, a trial's observation from the kinematic model, and vines drawn per episode from one generator."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import vinebench.envs  # noqa: F401  (registers the ids)
from vinebench.approach import RANGES, ApproachParams, tunable
from vinebench.envs import ENV_IDS
from vinebench.envs.approach_cut import ApproachCutEnv, state_observation
from vinebench.envs.many_vines import ManyVines
from vinebench.envs.scripted import scripted_twist
from vinebench.errors import UsageError

#: (id, kwargs) of every configuration checked; PruneVine steps take ~1 s each, so it gets fewer steps.
CONFIGS = [
    ("vinebench/ApproachCut-v0", {}),
    ("vinebench/ApproachCut-v0", {"obs_mode": "rgbd", "image_size": (64, 48)}),
    ("vinebench/ApproachCut-v0", {"action_type": "joint"}),
    ("vinebench/PruneVine-v0", {}),
]
STEPS = {"vinebench/ApproachCut-v0": 40, "vinebench/PruneVine-v0": 2}


def _equal(a, b) -> None:
    """Exact equality of observations / infos (dicts, arrays, numbers)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _equal(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _equal(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


def _rollout(env, seed: int, n: int):
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        out.append((obs, r, term, trunc))
        if term or trunc:
            obs, info = env.reset()
            out.append(obs)
    return out


@pytest.mark.parametrize("env_id,kwargs", CONFIGS)
def test_check_env_passes(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PruneVine's Box is in physical units on purpose (docs/envs.md)
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id,kwargs", CONFIGS[:2] + CONFIGS[3:])
def test_same_seed_gives_identical_rollouts(env_id, kwargs):
    a, b = gym.make(env_id, **kwargs), gym.make(env_id, **kwargs)
    n = 10 if kwargs.get("obs_mode") == "rgbd" else STEPS[env_id]
    _equal(_rollout(a, 7, n), _rollout(b, 7, n))
    a.close()
    b.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_pickle_mid_episode_continues_identically(env_id):
    env = gym.make(env_id)
    env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(STEPS[env_id] // 2):
        env.step(env.action_space.sample())
    clone = pickle.loads(pickle.dumps(env))
    actions = [env.action_space.sample() for _ in range(1 if "Prune" in env_id else 10)]
    for a in actions:
        _equal(env.step(a)[:4], clone.step(a)[:4])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_render_modes(env_id):
    env = gym.make(env_id, render_mode="rgb_array", render_size=(80, 60))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (60, 80, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    plain = gym.make(env_id)
    plain.reset(seed=0)
    assert plain.unwrapped.render() is None


@pytest.mark.parametrize("vectorization", ["sync", "async"])
def test_two_env_vector_env(vectorization):
    envs = gym.make_vec("vinebench/ApproachCut-v0", num_envs=2, vectorization_mode=vectorization)
    obs, _ = envs.reset(seed=[1, 2])
    assert obs["joint_pos"].shape == (2, 7)
    envs.action_space.seed(0)
    for _ in range(5):
        obs, rew, term, trunc, _ = envs.step(envs.action_space.sample())
    assert rew.shape == (2,) and np.all(np.isfinite(rew))
    envs.close()


def test_make_works_in_a_fresh_interpreter_by_module_id():
    code = ("import gymnasium as gym; e = gym.make('vinebench.envs:vinebench/ApproachCut-v0'); "
            "o, _ = e.reset(seed=0); print(sorted(o))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "target_in_tool" in out.stdout


def test_entry_point_is_declared_for_gymnasium_plugin_loaders():
    from importlib.metadata import entry_points

    eps = [ep for ep in entry_points(group="gymnasium.envs") if ep.value == "vinebench.envs:register_envs"]
    assert eps, "pyproject's [project.entry-points.'gymnasium.envs'] is not installed (pip install -e .)"
    eps[0].load()()  # calling it again is a no-op
    assert all(i in gym.registry for i in ENV_IDS)


def test_scripted_approach_cuts_in_the_window_and_earns_the_bonus():
    env = gym.make("vinebench/ApproachCut-v0")
    # Seeds 0 and 2 draw the cane cut (gt1) of the small vine. Its other target, the spur cut
    # between the basal cane and a sibling 2 cm up (seed 1), is brushed at ~19 N by this
    # proportional controller's open jaw: a policy has to learn to do better there.
    for seed in (0, 2):
        obs, _ = env.reset(seed=seed)
        total, info = 0.0, {}
        for _ in range(150):
            obs, r, term, trunc, info = env.step(scripted_twist(obs))
            total += r
            if term or trunc:
                break
        assert term and info.get("success"), info
        assert info["reward_terms"]["cut"] == env.unwrapped.weights.cut_bonus
        assert total > env.unwrapped.weights.cut_bonus


def test_idle_policy_is_truncated_at_the_time_limit():
    env = gym.make("vinebench/ApproachCut-v0", time_limit_s=0.2)
    env.reset(seed=0)
    flags = [env.step(np.zeros(6, np.float32))[2:4] for _ in range(10)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])


def test_approach_params_json_round_trip(tmp_path):
    p = ApproachParams(standoff_m=0.1, approach_speed_mps=0.04, approach_tilt_deg=-10.0, jerk_scale=0.3)
    p.to_json(tmp_path / "a.json")
    assert json.loads((tmp_path / "a.json").read_text())["format"] == "vinebench.approach/1"
    assert ApproachParams.from_json(tmp_path / "a.json") == p
    assert ApproachParams.from_vector(tunable(), p.vector(tunable())) == p
    # A null reads as what it means: the same vector, the same joint limits.
    unset = ApproachParams()
    again = ApproachParams.from_vector(tunable(), unset.vector(tunable()))
    assert np.array_equal(again.vector(tunable()), unset.vector(tunable()))


@pytest.mark.parametrize("data,word", [({"standoff_m": 0.5}, "standoff_m = 0.5: out of range"),
                                       ({"speed": 1}, "unknown approach parameter 'speed'"),
                                       ({"velocity_scale": "fast"}, "velocity_scale: expected a number"),
                                       ({"format": "x/1"}, "format 'x/1'")])
def test_bad_approach_params_are_refused_in_one_line(tmp_path, data, word):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    with pytest.raises(UsageError, match=word.replace("(", r"\(")) as exc:
        ApproachParams.from_json(f)
    assert "\n" not in str(exc.value)


def test_defaults_are_the_executors_and_lie_in_range():
    from vinebench.sim_execution import MotionParams

    p, m = ApproachParams(), MotionParams()
    assert p.to_motion_params() == m
    for name, (lo, hi) in RANGES.items():
        assert lo <= p.vector((name,))[0] <= hi


def test_tilt_turns_the_approach_about_the_organ_axis_only():
    from control.planner import target_from_axes

    t = target_from_axes("c", [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.01)
    T0, T1 = t.pose(), ApproachParams(approach_tilt_deg=20.0).tilt(t).pose()
    np.testing.assert_allclose(T1[:3, 3], T0[:3, 3])
    np.testing.assert_allclose(T1[:3, 0], T0[:3, 0], atol=1e-9)
    assert np.degrees(np.arccos(T0[:3, 2] @ T1[:3, 2])) == pytest.approx(20.0, abs=1e-6)


def test_an_environment_carries_the_tool_it_is_given_and_refuses_a_bad_one(tmp_path):
    from control.tool_spec import ToolError

    env = gym.make("vinebench/ApproachCut-v0", tool="narrow_nose", time_limit_s=0.2)
    robot = env.unwrapped.robot
    assert robot.tool.name == "narrow_nose" and env.unwrapped.world.sim_world.cutter.tool == robot.tool
    env.reset(seed=0)
    assert pickle.loads(pickle.dumps(env.unwrapped))._kwargs["tool"] == "narrow_nose"
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "vinebench.tool/1"}')
    with pytest.raises(ToolError, match="bad.json"):
        gym.make("vinebench/PruneVine-v0", tool=str(bad))


def _pose_based_twist(env: ApproachCutEnv) -> np.ndarray:
    """The scripted twist computed from the environment's own poses (the observation-free form)."""
    from scipy.spatial.transform import Rotation

    T = env.world.sim_world.sim.tool_pose()
    G = env.T_pre if env.phase == 0 else env.T_cut
    rv = Rotation.from_matrix(G[:3, :3] @ T[:3, :3].T).as_rotvec()
    a = np.concatenate([np.clip((G[:3, 3] - T[:3, 3]) * 50, -1, 1), np.clip(rv * 12, -1, 1)])
    if env.phase == 1:
        a[:3] = np.clip(a[:3], -0.3, 0.3)
    return a


def test_the_scripted_twist_from_the_observation_is_the_one_from_the_poses():
    env = ApproachCutEnv(time_limit_s=1.0)
    obs, _ = env.reset(seed=0)
    phases = set()
    for _ in range(50):
        np.testing.assert_allclose(scripted_twist(obs), _pose_based_twist(env), atol=1e-5)
        phases.add(env.phase)
        obs, _, term, trunc, _ = env.step(scripted_twist(obs))
        if term or trunc:
            break
    assert phases == {0, 1}


def test_a_trials_observation_from_the_kinematic_model_agrees_with_the_environments_within_1_mm():
    # The environment reads the tool from MuJoCo, a trial from the measured joints through Pinocchio (as a
    # real arm would): they differ by the platform's and the joints' small give (~0.2 mm), not in kind.
    env = ApproachCutEnv(time_limit_s=1.0)
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        obs, *_ = env.step(scripted_twist(obs))
    q, dq = env.world.sim_world.sim.read()
    T = env.world_from_base @ env.robot.tool_pose(q)
    mine = state_observation(q, dq, T, env.T_cut, env.T_pre, env.phase, 2.0 * env.robot.v_max)
    for k, v in mine.items():
        np.testing.assert_allclose(v, obs[k], atol=1e-3, err_msg=k)


def test_many_vines_draws_vines_and_episodes_from_its_own_generator():
    a, b = ManyVines(range(0, 2), {"time_limit_s": 0.2}), ManyVines(range(0, 2), {"time_limit_s": 0.2})
    draws = []
    for env in (a, b):
        env.reset(seed=5)
        draws.append([(env.reset()[1]["vine_seed"], env.current.cut.target.id) for _ in range(6)])
    assert draws[0] == draws[1] and {v for v, _ in draws[0]} == {0, 1}
    obs_a, _ = a.reset(seed=9)
    obs_b, _ = b.reset(seed=9)
    for k in obs_a:
        np.testing.assert_array_equal(obs_a[k], obs_b[k])


def test_the_environments_plan_with_the_trials_checks_closing_sweep_included():
    """The environments' cut poses pass the trial's checks (``vinebench.sim_execution.planner_checks``): on the
    small vine of seed 0 a check without the closing blade's sweep accepts a cut pose whose closing blade
    would strike kept wood; the environment's own plan has none, and every cut it plans passes."""
    from control.planner import Planner
    from sim.robot import collision_checker
    from vinebench.envs.cut_world import cut_targets
    from vinebench.sim_execution import CLOSING, jaw_clear_check

    env = ApproachCutEnv(vine_seed=0)
    w = env.world
    check = w.checks["collision_check"]
    assert all(check(c.q_cut, c.base_x, c.target) is None for c in env.cuts)
    _, targets = cut_targets(env.vine)
    no_sweep = jaw_clear_check(w.sim_world, collision_checker(w.sim_world.sim, scene=w.sim_world.scene))
    plan = Planner(env.robot, collision_check=no_sweep, rng=np.random.default_rng(0)).plan(targets, w.base_x)
    struck = [check(c.q_cut, c.base_x, c.target) for c in plan.cuts]
    assert any(v is not None and v.startswith(CLOSING) and "would touch vine/" in v for v in struck), struck
    env.close()
