"""Trajectory transfer: pose warping, gripper-event segmentation, closing poses, feasibility flags."""

import numpy as np
import pytest

from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN, BimanualTrajectory, GripperTrajectory
from core.registration.registrar import EXACT, register
from core.registration.tps import TPS, fit_tps
from core.registration.transfer import (
    TransferParams,
    closing_poses,
    closing_positions,
    split_at_gripper_events,
    transfer_trajectory,
    warped_closing_positions,
)
from tests.core.synthetic_ropes import perturbed_scene, rigid_warp, rope_cloud, tps_warp

T = 60


def _grasp_from_above(position):
    """Tool frame pointing down (z = -world z), fingers closing along world y."""
    hmat = np.eye(4)
    hmat[:3, :3] = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
    hmat[:3, 3] = position
    return hmat


def _arm(start, end, closed_frames, *, lift=0.1):
    """Move from above ``start`` down, along to ``end`` and up; closed during ``closed_frames``."""
    s = np.linspace(0.0, 1.0, T)
    pos = start[None] * (1 - s)[:, None] + end[None] * s[:, None]
    pos[:, 2] += lift * np.abs(np.cos(np.pi * s))
    hmat = np.stack([_grasp_from_above(p) for p in pos])
    opening = np.full(T, GRIPPER_OPEN)
    opening[closed_frames] = GRIPPER_CLOSED
    return GripperTrajectory(hmat, opening)


def _trajectory(rope):
    return BimanualTrajectory(
        l=_arm(rope[5], rope[5] + [0.1, 0.05, 0.0], slice(10, 30)),
        r=_arm(rope[-6], rope[-6] + [-0.05, 0.1, 0.0], slice(20, 50)),
    )


def test_split_at_gripper_events_and_closing_poses():
    traj = _trajectory(rope_cloud(0))
    # l closes after frame 9 and opens after 29; r closes after 19 and opens after 49
    assert split_at_gripper_events(traj) == [(0, 10), (10, 20), (20, 30), (30, 50), (50, T)]
    np.testing.assert_allclose(closing_poses(traj, "l"), traj.l.hmat_t44[[9]])
    np.testing.assert_allclose(closing_poses(traj, "r"), traj.r.hmat_t44[[19]])
    still = BimanualTrajectory(l=GripperTrajectory.still(np.eye(4), 5), r=GripperTrajectory.still(np.eye(4), 5))
    assert split_at_gripper_events(still) == [(0, 5)]
    assert closing_poses(still, "l").shape == (0, 4, 4)


def test_closing_positions_first_last_and_never():
    arm = _arm(np.zeros(3), np.ones(3) * 0.1, slice(10, 20))
    opening = arm.opening_t.copy()
    opening[40:50] = GRIPPER_CLOSED
    twice = GripperTrajectory(arm.hmat_t44, opening)
    never = GripperTrajectory.still(np.eye(4), T)
    traj = BimanualTrajectory(l=twice, r=never)
    first, last = closing_positions(traj), closing_positions(traj, which="last")
    np.testing.assert_allclose(first["l"], twice.hmat_t44[9, :3, 3])
    np.testing.assert_allclose(last["l"], twice.hmat_t44[39, :3, 3])
    assert first["r"] is None and last["r"] is None


def test_identity_and_rigid_warps_move_poses_exactly():
    rope = rope_cloud(1)
    traj = _trajectory(rope)
    same = transfer_trajectory(traj, TPS.identity())
    np.testing.assert_allclose(same.trajectory.l.hmat_t44, traj.l.hmat_t44, atol=1e-12)
    np.testing.assert_array_equal(same.trajectory.r.opening_t, traj.r.opening_t)
    assert same.feasible

    angle, shift = 0.3, np.array([0.1, -0.2, 0.0])
    moved = rigid_warp(angle, (0.1, -0.2))
    # a rigid TPS (the tiny rotation regulariser only fixes the z row for the flat rope)
    rigid = fit_tps(rope, moved(rope), bend_coef=0.1, rot_coef=1e-10)
    out = transfer_trajectory(traj, rigid)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    for name in ("l", "r"):
        want = traj.gripper(name).hmat_t44.copy()
        want[:, :3, :3] = rot @ want[:, :3, :3]
        want[:, :3, 3] = want[:, :3, 3] @ rot.T + shift
        np.testing.assert_allclose(out.trajectory.gripper(name).hmat_t44, want, atol=1e-6)
        np.testing.assert_allclose(out.closing_poses[name], closing_poses(out.trajectory, name))


def test_transfer_through_a_registration_gives_proper_rotations_near_the_scene_rope():
    rope = rope_cloud(2)
    truth = tps_warp(5, 0.06)
    scene = perturbed_scene(truth(rope), 3, noise=0.001)
    reg = register(rope, scene, params=EXACT)
    traj = _trajectory(rope)
    out = transfer_trajectory(traj, reg)
    for name in ("l", "r"):
        hmat = out.trajectory.gripper(name).hmat_t44
        rot = hmat[:, :3, :3]
        np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-10)
        np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-10)
        grasp = closing_positions(out.trajectory)[name]
        assert grasp is not None
        want = truth(closing_poses(traj, name)[:, :3, 3])[0]
        assert np.linalg.norm(grasp - want) < 0.01
        direct = warped_closing_positions(traj, reg)[name]
        assert direct is not None
        np.testing.assert_allclose(direct, grasp, atol=1e-12)
    never = BimanualTrajectory(l=traj.l, r=GripperTrajectory.still(np.eye(4), T))
    assert warped_closing_positions(never, reg)["r"] is None


def test_below_table_and_out_of_reach_flags():
    rope = rope_cloud(3)
    traj = _trajectory(rope)
    sink = TPS(np.zeros((0, 3)), np.zeros((0, 3)), np.eye(3), np.array([0.0, 0.0, -0.05]))
    low = transfer_trajectory(traj, sink)
    assert low.below_table and not low.out_of_reach and not low.feasible
    lowest = min(traj.l.positions_t3[:, 2].min(), traj.r.positions_t3[:, 2].min())
    assert low.min_tool_z == pytest.approx(lowest - 0.05)
    assert transfer_trajectory(traj, sink, params=TransferParams(min_tool_z=-0.1)).feasible
    assert not transfer_trajectory(traj, TPS.identity()).below_table
    strict = TransferParams(min_tool_z=0.05)
    assert transfer_trajectory(traj, TPS.identity(), params=strict).below_table

    away = TPS(np.zeros((0, 3)), np.zeros((0, 3)), np.eye(3), np.array([1.5, 0.0, 0.0]))
    far = transfer_trajectory(traj, away)
    assert far.out_of_reach and not far.below_table and not far.feasible
    wide = TransferParams(workspace_min=(-3.0, -3.0, -1.0), workspace_max=(3.0, 3.0, 2.0))
    assert transfer_trajectory(traj, away, params=wide).feasible
    with pytest.raises(ValueError, match="workspace"):
        TransferParams(workspace_min=(0.0, 0.0, 0.0), workspace_max=(1.0, -1.0, 1.0))
