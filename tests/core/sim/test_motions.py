"""Waypoint trajectories (pure numpy)."""

import numpy as np
import pytest

from core.demos.trajectory import FRAME_DT, GRIPPER_CLOSED, GRIPPER_OPEN, closing_indices, opening_indices
from core.sim.motions import (
    MotionLimits,
    MotionPlan,
    Waypoint,
    concatenate,
    gripper_path,
    park,
    pick_and_place,
    top_down,
    top_down_quat,
)


def test_top_down_frame_points_down_and_closes_across_the_yaw_direction() -> None:
    h = top_down([0.1, 0.2, 0.3], yaw=0.5).hmat
    assert np.allclose(h[:3, 2], [0, 0, -1])
    assert np.allclose(h[:3, 0], [np.cos(0.5), np.sin(0.5), 0])
    assert np.isclose(h[:3, 1] @ [np.cos(0.5), np.sin(0.5), 0], 0) and np.allclose(h[:3, 3], [0.1, 0.2, 0.3])
    assert np.isclose(np.linalg.det(h[:3, :3]), 1.0)
    assert np.allclose(np.linalg.norm(top_down_quat(2.0)), 1.0)


@pytest.mark.parametrize("profile", ["linear", "smooth"])
def test_path_reaches_each_waypoint_within_the_speed_limit(profile: str) -> None:
    lim = MotionLimits(speed=0.2, profile=profile)  # type: ignore[arg-type]
    start = top_down([0, 0, 0.1])
    wps = [top_down([0.3, 0, 0.1], 1.0), top_down([0.3, 0.2, 0.05], 1.0, GRIPPER_CLOSED, dwell=4)]
    hmat, opening = gripper_path(start, wps, lim)
    pos = hmat[:, :3, 3]
    speed = np.linalg.norm(np.diff(np.concatenate([start.position[None], pos]), axis=0), axis=1) / FRAME_DT
    assert speed.max() <= 0.2 + 1e-9
    assert np.allclose(pos[-1], [0.3, 0.2, 0.05]) and opening[-1] == GRIPPER_CLOSED
    assert np.allclose(pos[-5:], pos[-1])  # dwell
    k = int(np.argmin(np.linalg.norm(pos - [0.3, 0, 0.1], axis=1)))
    assert np.allclose(pos[k], [0.3, 0, 0.1]) and np.allclose(hmat[k, :3, :3], wps[0].hmat[:3, :3])


def test_pick_and_place_closes_at_the_pick_and_opens_at_the_place() -> None:
    plan = MotionPlan(park("l"), park("r"))
    plan.move("r", pick_and_place([0.2, 0.0, 0.005], [0.0, 0.2, 0.005], pick_yaw=0.3, place_yaw=1.0))
    traj = plan.trajectory()
    (c,) = closing_indices(traj.r.opening_t)
    (o,) = opening_indices(traj.r.opening_t)
    assert np.allclose(traj.r.positions_t3[c], [0.2, 0.0, 0.005])
    assert np.allclose(traj.r.positions_t3[o], [0.0, 0.2, 0.005])
    assert np.allclose(traj.l.hmat_t44, park("l").hmat) and np.all(traj.l.opening_t == GRIPPER_OPEN)
    assert traj.r.positions_t3[(c + o) // 2, 2] > 0.05  # carried above the table


def test_move_both_synchronises_and_holds_the_faster_gripper() -> None:
    plan = MotionPlan(top_down([0, 0, 0.1]), top_down([0.5, 0, 0.1]), MotionLimits(speed=0.1, profile="linear"))
    plan.move_both(l=[top_down([0.1, 0, 0.1])], r=[top_down([0.5, 0.3, 0.1])])
    traj = plan.trajectory()
    assert len(traj) == 1 + 180  # 0.3 m at 0.1 m/s
    assert np.allclose(traj.l.positions_t3[60:], [0.1, 0, 0.1])
    assert np.allclose(traj.r.positions_t3[-1], [0.5, 0.3, 0.1])
    both = concatenate([traj, traj])
    assert len(both) == 2 * len(traj)


def test_waypoint_validation() -> None:
    with pytest.raises(ValueError):
        Waypoint(np.zeros(2), np.array([0, 0, 0, 1.0]))
    with pytest.raises(ValueError):
        Waypoint(np.zeros(3), np.zeros(4))
    w = Waypoint([0, 0, 0], [0, 0, 0, 2.0])
    assert np.allclose(w.quaternion, [0, 0, 0, 1]) and np.allclose(Waypoint.from_hmat(w.hmat).hmat, w.hmat)
