"""The limits record of a motion (control.limits): torque ratios, joint margins, self-collisions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from control.limits import HOLD_TORQUE_SHARE, JointLimits, LimitWatch, holding_force_n
from control.model import load_robot_model
from control.self_collision import SelfCollision
from vinebench.attempts import CutAttempt, TargetRecord


@pytest.fixture(scope="module")
def panda():
    return load_robot_model("panda")


def test_limits_are_the_urdf_effort_and_position_limits_of_the_arm_joints(panda):
    lim = JointLimits.of(panda)
    assert len(lim.effort_nm) == panda.nq == len(panda.joint_names)
    np.testing.assert_array_equal(lim.effort_nm, panda.model.effortLimit)
    np.testing.assert_array_equal(lim.lower_rad, panda.model.lowerPositionLimit)
    assert lim.margin_rad(panda.q_home) > 0
    q = panda.q_home.copy()
    q[0] = panda.q_upper[0] + 0.1
    assert lim.margin_rad(q) == pytest.approx(-0.1)


def test_the_watch_keeps_the_peak_ratio_smallest_margin_and_self_collision_steps(panda):
    lim = JointLimits.of(panda)
    sc = SelfCollision(panda)
    watch = LimitWatch(lim, sc.check)
    tau = np.zeros(panda.nq)
    tau[1] = 2.0 * lim.effort_nm[1]
    watch.step(panda.q_home, tau)
    watch.step(panda.q_home, -0.5 * tau)
    rec = watch.take()
    assert rec.peak_torque_ratio[1] == 2.0 and rec.self_collisions == 0 and rec.violated
    assert rec.min_joint_margin_rad == pytest.approx(lim.margin_rad(panda.q_home), abs=1e-5)
    assert watch.take().peak_torque_ratio[1] == 0.0  # taken: a fresh record
    calm = LimitWatch(lim, lambda q: "self-collision: a touches b")
    calm.step(panda.q_home, np.zeros(panda.nq))
    assert calm.take().self_collisions == 1


def test_the_holding_force_brings_the_most_loaded_joint_to_its_share_of_the_limit(panda):
    """tau = g - J^T F: at the holding force one joint is at exactly the share, a tenth more goes over it."""
    q = panda.q_home
    g = panda.inverse_dynamics(q, np.zeros(panda.nq), np.zeros(panda.nq))
    J = panda.jacobian(q)[:3]
    for direction in np.eye(3):
        f = holding_force_n(panda, q, direction)
        assert 0.0 < f < np.inf
        ratio = np.abs(g - J.T @ (f * direction)) / panda.tau_max
        assert ratio.max() == pytest.approx(HOLD_TORQUE_SHARE, rel=1e-9)
        assert (np.abs(g - J.T @ (1.1 * f * direction)) / panda.tau_max).max() > HOLD_TORQUE_SHARE
    # gravity alone over the share: nothing more is held
    assert holding_force_n(panda, q, np.eye(3)[2], share=0.5 * (np.abs(g) / panda.tau_max).max()) == 0.0


def test_ik_keeps_its_solutions_inside_the_joint_limits_by_the_margin(panda):
    """A pose whose exact solution has a joint at its limit is solved that joint's margin inside it:
    tracking a few mrad off the plan then stays within the URDF's range."""
    from control.ik import JOINT_MARGIN_RAD, solve_pose

    q = panda.q_home.copy()
    q[6] = panda.q_upper[6]  # the last joint at its limit: only it turns the tool about its axis
    T = panda.tool_pose(q)
    res = solve_pose(panda, T, panda.q_home, position_tol=1e-3, rotation_tol=0.05)
    assert res.success and res.q[6] <= panda.q_upper[6] - JOINT_MARGIN_RAD + 1e-9
    assert panda.within_limits(res.q, JOINT_MARGIN_RAD - 1e-9)
    assert panda.margin_model(JOINT_MARGIN_RAD).upperPositionLimit[6] == pytest.approx(panda.q_upper[6] - JOINT_MARGIN_RAD)
    assert panda.model.upperPositionLimit[6] == panda.q_upper[6]  # the arm's own model keeps its limits


def test_an_attempts_limits_round_trip_through_its_json():
    a = CutAttempt(3, TargetRecord("cut3", 2, (0.1, -0.2, 1.1), 0.006), "executed", base_x_m=0.0,
                   peak_torque_ratio=[0.2, 1.3], min_joint_margin_rad=0.05, self_collisions=0)
    d = json.loads(json.dumps(a.to_json()))
    assert d["peak_torque_ratio"] == [0.2, 1.3] and d["min_joint_margin_rad"] == 0.05 and d["self_collisions"] == 0
    back = CutAttempt.from_json(d)
    assert back == a and back.over_torque and back.limit_violation


def test_telemetry_samples_every_tenth_step_with_the_peaks_between_and_reads_back():
    from vinebench.telemetry import EVERY, Telemetry

    tel = Telemetry(("j1", "j2"), 0.002)
    for k in range(2 * EVERY + 3):
        tel.step(k * 0.002, "approach", lambda: 0.001, 3.0 if k == 4 else 0.0, np.array([0.1, 0.5 if k == 12 else 0.2]))
    d = json.loads(json.dumps(tel.to_json()))
    assert d["format"] == "vinebench.telemetry/1" and len(d["t_s"]) == 2
    assert d["contact_force_n"] == [3.0, 0.0] and d["torque_ratio"] == [[0.1, 0.2], [0.1, 0.5]]
    assert Telemetry.from_json(d).to_json() == d
    with pytest.raises(ValueError, match="format"):
        Telemetry.from_json({**d, "format": "x"})
