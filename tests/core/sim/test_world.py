"""RopeWorld in the real simulator: state, isolation, grasping, off-table, stability, observation."""

import numpy as np
import pytest

from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN, BimanualTrajectory, GripperTrajectory
from core.sim.motions import MotionPlan, park, pick_and_place, top_down
from core.sim.params import FIGURE_EIGHT_ROPE, OVERHAND_ROPE, TABLE
from core.sim.state import RopeState
from core.sim.world import RopeWorld


@pytest.fixture(scope="module")
def settled() -> RopeState:
    with RopeWorld(OVERHAND_ROPE) as w:
        w.settle()
        return w.state()


def _pick_place(nodes: np.ndarray, k: int, offset: tuple[float, float, float], *,
                lift: float = 0.08) -> BimanualTrajectory:
    plan = MotionPlan(park("l"), top_down(nodes[k] + [0, 0, 0.05]))
    plan.move("r", pick_and_place(nodes[k], nodes[k] + np.asarray(offset), lift=lift))
    return plan.trajectory()


def test_straight_rope_settles_quickly_on_the_table(settled: RopeState) -> None:
    nodes = settled.nodes()
    assert nodes.shape == (71, 3)
    assert np.allclose(nodes[:, 2], OVERHAND_ROPE.radius, atol=5e-4)
    assert np.allclose(nodes[[0, -1], 0], [-0.7, 0.7], atol=2e-3)
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        assert w.settle() <= 20


def test_reset_is_exact_and_rebuilds_the_world(settled: RopeState) -> None:
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        w.step(37)  # some motion, then a state read back from pybullet
        s = w.state()
        w.reset(s)
        assert w.state() == s
        pos, quat, lin, ang = w._read_full()
        assert np.array_equal(pos, s.position_l3) and np.array_equal(lin, s.linear_velocity_l3)
        assert np.array_equal(ang, s.angular_velocity_l3)
        assert np.allclose(np.abs(np.sum(quat * s.quaternion_l4, axis=1)), 1.0, atol=1e-15)
        # the same state twice: bit-identical futures (nothing survives a reset)
        w.step(60)
        a = w.state()
        w.reset(s)
        w.step(60)
        assert w.state() == a
    with RopeWorld(OVERHAND_ROPE, state=s) as fresh:
        fresh.step(60)
        assert fresh.state() == a


def test_two_worlds_in_one_process_do_not_interfere(settled: RopeState) -> None:
    traj = _pick_place(settled.nodes(), 60, (-0.2, 0.2, 0.0))
    with RopeWorld(OVERHAND_ROPE, state=settled) as alone:
        ref = alone.execute(traj).final_state
    a = RopeWorld(OVERHAND_ROPE, state=settled)
    b = RopeWorld(FIGURE_EIGHT_ROPE)  # a different rope stepping in between
    try:
        a.execute(traj)
        b.step(50)
        assert a.state() == ref
        a.reset(settled)
        for _ in range(40):  # interleaved stepping
            a.step(3)
            b.step(2)
        c = RopeWorld(OVERHAND_ROPE, state=settled)
        c.step(120)
        assert c.state() == a.state()
        c.close()
    finally:
        a.close()
        b.close()
    with pytest.raises(RuntimeError):
        a.state()


def test_pick_and_place_grasps_moves_and_releases(settled: RopeState) -> None:
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        nodes = settled.nodes()
        res = w.execute(_pick_place(nodes, 60, (-0.2, 0.2, 0.0)), record_every=5)
        assert len(res.grasps) == 1 and res.grasps[0].gripper == "r" and not res.misgrasp
        assert set(res.grasps[0].capsules) & {59, 60}
        assert res.held_at_end == () and not res.slips
        w.settle()
        after = w.nodes()
        assert np.linalg.norm(after[60, :2] - (nodes[60, :2] + [-0.2, 0.2])) < 0.02  # carried there
        assert after[:, 2].max() < 0.02 and np.median(after[:, 2]) < 0.0052  # released: back on the table
        assert np.linalg.norm(after[20] - nodes[20]) < 0.01  # the far part stayed
        d = res.diagnostics
        assert not d.exploded and not d.left_table and d.max_joint_gap < 3e-3 and d.max_penetration < 3e-3, d
        # recorded frames: first, every 5th, last; gripper poses and openings match the trajectory
        assert res.frame_index_f[0] == 0 and np.all(res.frame_index_f[1:-1] % 5 == 0)
        assert res.nodes_fn3.shape == (len(res.frame_index_f), 71, 3) and res.hmat_fg44.shape[1:] == (2, 4, 4)
        assert res.opening_fg.shape == (len(res.frame_index_f), 2)


def test_closing_away_from_the_rope_is_a_misgrasp(settled: RopeState) -> None:
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        miss = settled.nodes()[35] + [0.0, 0.08, 0.0]  # 8 cm beside the rope
        plan = MotionPlan(top_down(miss + [0, 0, 0.05]), park("r"))
        plan.move("l", [top_down(miss), top_down(miss, 0, GRIPPER_CLOSED, dwell=3),
                        top_down(miss + [0, 0, 0.1], 0, GRIPPER_CLOSED)])
        res = w.execute(plan.trajectory())
        assert res.misgrasp and res.misgrasps("l") and not res.misgrasps("r")
        assert res.grasps[0].capsules == ()
        assert np.max(np.abs(res.final_nodes - settled.nodes())) < 2e-3


def test_a_gripper_closed_at_the_end_still_lets_go(settled: RopeState) -> None:
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        k = settled.nodes()[60]
        plan = MotionPlan(park("l"), top_down(k + [0, 0, 0.03]))
        plan.move("r", [top_down(k), top_down(k, 0, GRIPPER_CLOSED, dwell=3),
                        top_down(k + [0, 0, 0.1], 0, GRIPPER_CLOSED)])
        res = w.execute(plan.trajectory())
        assert res.held_at_end == ("r",)
        w.step(1200)  # the plastic rope slumps slowly (a few seconds), but it does come down
        assert w.nodes()[:, 2].max() < 0.012


def test_dragging_the_rope_off_the_table_is_reported(settled: RopeState) -> None:
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        nodes = settled.nodes()
        edge = TABLE.size_x / 2
        res = w.execute(_pick_place(nodes, 68, (edge - nodes[68, 0] + 0.25, 0.0, 0.0), lift=0.02))
        assert res.diagnostics.left_table
        w.settle()
        assert not w.on_table()
        still = BimanualTrajectory(GripperTrajectory.still(park("l").hmat, 2),
                                   GripperTrajectory.still(park("r").hmat, 2))
        res2 = w.execute(still)
        assert res2.diagnostics.left_table  # still off at the end


def test_lift_drag_and_drop_stay_stable(settled: RopeState) -> None:
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        mid = settled.nodes()[35]
        plan = MotionPlan(top_down(mid + [0, 0, 0.05]), park("r"))
        # lift the middle 30 cm (the rope hangs in a U), swing it over, and drop it from 10 cm
        drop = mid + [0.1, 0.25, 0.12]
        plan.move("l", [top_down(mid), top_down(mid, 0, GRIPPER_CLOSED, dwell=3),
                        top_down(mid + [0, 0, 0.3], 0, GRIPPER_CLOSED), top_down(drop, 0.8, GRIPPER_CLOSED),
                        top_down(drop, 0.8, GRIPPER_OPEN), top_down(drop + [0, 0, 0.2], 0.8, GRIPPER_OPEN)])
        res = w.execute(plan.trajectory(), record_every=10)
        d = res.diagnostics
        assert not d.exploded and not d.left_table and not res.misgrasp
        assert d.max_joint_gap < 3e-3, d
        assert np.all(np.isfinite(res.nodes_fn3))
        assert res.nodes_fn3[:, :, 2].max() > 0.25  # it was lifted
        w.step(1200)
        st = w.state()
        assert st.max_joint_gap() < 1e-3 and np.max(np.abs(st.linear_velocity_l3)) < 0.05
        assert np.allclose(st.nodes()[:, 2], OVERHAND_ROPE.radius, atol=2e-3)


def test_observation_of_the_world(settled: RopeState) -> None:
    with RopeWorld(OVERHAND_ROPE, state=settled) as w:
        cloud = w.observe()
        assert 20 <= len(cloud) <= 150
        assert np.array_equal(w.observe(noise_std=0.001, seed=3), w.observe(noise_std=0.001, seed=3))
        nodes = w.nodes()
        assert np.all(np.min(np.linalg.norm(cloud[:, None] - nodes[None], axis=2), axis=1) < 0.02)


def test_from_nodes_builds_along_a_curve_and_keeps_its_shape() -> None:
    s = np.linspace(0, 1, 200)
    curve = np.stack([0.5 * np.cos(3 * s), 0.5 * np.sin(3 * s) - 0.2, np.zeros_like(s)], axis=1)
    with RopeWorld.from_nodes(OVERHAND_ROPE, curve) as w:
        before = w.nodes()
        assert np.allclose(np.linalg.norm(before[:, :2] - [0, -0.2], axis=1), 0.5, atol=2e-3)
        w.settle()
        assert np.max(np.linalg.norm(w.nodes() - before, axis=1)) < 5e-3  # plastic rope: no springback


def test_grasp_region_is_the_box_between_the_fingers() -> None:
    from core.sim.grasp import capsules_in_grasp_region
    from core.sim.params import DEFAULT_GRIPPER

    # capsules along world x at z = 0.005; a top-down gripper at x = 0 closing along y
    xs = np.arange(-0.1, 0.1001, 0.02)
    pos = np.stack([xs, np.zeros_like(xs), np.full_like(xs, 0.005)], axis=1)
    quat = np.tile([0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)], (len(xs), 1))  # capsule z -> world x
    tool = top_down([0.0, 0.0, 0.005], 0.0).hmat
    picked = capsules_in_grasp_region(pos, quat, 0.02, tool, 0.06, DEFAULT_GRIPPER)
    assert picked == [4, 5, 6]  # centre at x = 0 and its two neighbours (their end points touch x = +-0.01)
    beside = top_down([0.0, 0.05, 0.005], 0.0).hmat  # rope 5 cm away, beyond the 3 cm half gap
    assert capsules_in_grasp_region(pos, quat, 0.02, beside, 0.06, DEFAULT_GRIPPER) == []
    above = top_down([0.0, 0.0, 0.05], 0.0).hmat  # fingertips 4.5 cm above the rope (tip margin 1 cm)
    assert capsules_in_grasp_region(pos, quat, 0.02, above, 0.06, DEFAULT_GRIPPER) == []
    low = top_down([0.0, 0.0, -0.02], 0.0).hmat  # fingertips below the rope: it lies between the fingers
    assert capsules_in_grasp_region(pos, quat, 0.02, low, 0.06, DEFAULT_GRIPPER) == [4, 5, 6]


def test_thick_figure_eight_rope_is_stable_when_carried() -> None:
    from core.sim.params import GripperParams

    with RopeWorld(FIGURE_EIGHT_ROPE, gripper=GripperParams(max_force=1.5)) as w:
        w.settle()
        nodes = w.nodes()
        assert np.allclose(nodes[:, 2], FIGURE_EIGHT_ROPE.radius, atol=5e-4)
        res = w.execute(_pick_place(nodes, 60, (-0.25, 0.15, 0.0)), record_every=10)
        d = res.diagnostics
        # The 1.5 N grip carries the 1.6 m rope at some 3 mm of joint stretch (measured 3.2 mm).
        assert not res.misgrasp and not res.slips and not d.exploded and d.max_joint_gap < 4e-3, d
        w.settle()
        assert np.linalg.norm(w.nodes()[60, :2] - (nodes[60, :2] + [-0.25, 0.15])) < 0.03


def test_a_grasp_can_be_limited_to_chosen_capsules_with_its_own_strength() -> None:
    """The rope's first end lies across its own middle; a gripper closing on the end also holds the
    strand underneath unless ``grasp_only`` restricts it to the end's capsules. A per-execution
    ``gripper`` replaces the world's grasp force; ``on_step`` sees every physics step."""
    r = OVERHAND_ROPE.radius
    keys = np.array([(0.0, 0.03, 3 * r), (0.0, -0.1, r), (-0.3, -0.1, r), (-0.3, 0.0, r), (0.8, 0.0, r)])
    dense = np.concatenate([np.linspace(a, b, 30, endpoint=False) for a, b in zip(keys[:-1], keys[1:], strict=True)])
    with RopeWorld.from_nodes(OVERHAND_ROPE, np.concatenate([dense, keys[-1:]])) as w:
        w.settle()
        n = w.nodes()
        tool = n[1].copy()
        tool[2] = r  # fingertips at table level: the end and the strand it lies on are between the fingers
        plan = MotionPlan(top_down(tool, np.pi / 2, GRIPPER_CLOSED), park("r"))
        plan.move("l", [top_down(tool + [0, 0, 0.1], np.pi / 2, GRIPPER_CLOSED)])
        traj = plan.trajectory()
        start = w.state()
        everything = w.execute(traj).grasps[0].capsules
        assert {0, 1} <= set(everything) and max(everything) > 10  # the strand underneath too
        w.reset(start)
        steps: list[int] = []
        only_end = w.execute(traj, grasp_only=([0, 1, 2, 3], None), on_step=lambda k, pos, quat: steps.append(k))
        assert set(only_end.grasps[0].capsules) <= {0, 1, 2, 3} and only_end.grasps[0].capsules
        assert steps == list(range(1, only_end.n_steps + 1))
        assert only_end.held_at_end == ("l",) and not only_end.slips
        w.reset(start)
        from core.sim.params import GripperParams

        weak = w.execute(traj, grasp_only=([0, 1, 2, 3], None), gripper=GripperParams(max_force=0.01))
        assert weak.slips and weak.held_at_end == ()  # 10 mN cannot lift the end: it slips out
        assert w.gripper.max_force == 0.6  # the world's own gripper is unchanged


def test_a_per_link_grip_gives_every_held_capsule_half_the_force() -> None:
    """The shared grip splits ``max_force`` over the capsules held; the per-link grip gives each the share of
    a clean two-link grasp, however many the fingers close on."""
    from core.sim.params import FIGURE_EIGHT_GRIPPER, GripperParams

    shared = GripperParams(max_force=0.6)
    assert [shared.capsule_force(n) for n in (0, 1, 2, 4)] == [0.6, 0.6, 0.3, 0.15]
    assert [FIGURE_EIGHT_GRIPPER.capsule_force(n) for n in (1, 2, 4)] == [0.3, 0.3, 0.3]
    with pytest.raises(ValueError, match="force_model"):
        GripperParams(force_model="sum")  # type: ignore[arg-type]
