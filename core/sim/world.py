"""The PyBullet rope world: a capsule rope on a table, two floating grippers, clouds, exact state.

Index letters: l = capsule, n = node (l + 1), f = recorded frame, t = trajectory frame, g = gripper.

Design (see core/sim/params.py for the measured reasons):

* Each world owns one ``p.connect(p.DIRECT)`` client and passes ``physicsClientId`` on every call,
  so several worlds in one process do not interfere.
* The rope is ``n_links`` capsule multibody bases (local z = capsule axis) joined by a
  ``JOINT_POINT2POINT`` at each shared end point plus a force-limited ``JOINT_FIXED`` (bending and
  twist resistance). For the default plastic rope its rest pose is re-set to the current bend every
  ``sim.substeps`` physics steps (at trajectory frame boundaries; in ``execute`` with the poses read
  for the diagnostics anyway). Neighbours do not collide, all other pairs do.
* Solver settings switch per frame between the cheap default and "contact mode" (many iterations)
  when a gripper holds the rope and the rope touches itself or is pulled hard (see ``SimParams``).
* Grippers are kinematic tool frames without collision geometry: they never push the rope, they only
  hold it. Closing attaches every capsule whose centre or an end point lies between the fingers with
  a force-limited ``JOINT_FIXED`` constraint to the world whose target follows the gripper; opening
  removes them.
* ``reset(state)`` rebuilds the simulation from scratch (``resetSimulation``), so no contact cache or
  solver warm start survives; ``execute`` always starts with such a rebuild from ``state()``. The
  outcome of an execution is therefore a function of (state, trajectory, parameters) only, bit for bit,
  in any process.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as p

from core.demos.trajectory import GRIPPER_OPEN, GRIPPER_THRESHOLD, GRIPPERS, BimanualTrajectory
from core.sim.cloud import DEFAULT_CLOUD, CloudParams, observe_rope
from core.sim.geometry import (
    matrix_to_quat,
    nodes_from_poses,
    quat_multiply,
    quat_to_matrix,
    slerp,
)
from core.sim.grasp import capsules_in_grasp_region
from core.sim.params import (
    DEFAULT_GRIPPER,
    DEFAULT_SIM,
    OVERHAND_ROPE,
    TABLE,
    GripperParams,
    RopeParams,
    SimParams,
    TableParams,
)
from core.sim.recorder import ExecutionRecorder, nodes_on_table
from core.sim.result import ExecutionResult, GraspEvent, SlipEvent
from core.sim.state import RopeState, state_from_nodes, straight_nodes

# Called after every physics step of ``RopeWorld.execute`` with (step, capsule positions (L, 3), xyzw
# quaternions (L, 4)): for checks at physics-step resolution (e.g. that no strand passes through).
StepObserver = Callable[[int, np.ndarray, np.ndarray], None]


@dataclass
class _Hold:
    constraint: int
    capsule: int
    max_force: float  # this attachment's share of the gripper's force
    rel_44: np.ndarray  # capsule pose in the gripper's tool frame at grasp time
    rel_quat_4: np.ndarray  # its rotation as an xyzw quaternion


class RopeWorld:
    """A rope on a table in its own PyBullet client.

    ``state`` defaults to a straight rope along world x centred on the table. Use as a context
    manager or call ``close()``.
    """

    def __init__(
        self,
        rope: RopeParams = OVERHAND_ROPE,
        *,
        sim: SimParams = DEFAULT_SIM,
        gripper: GripperParams = DEFAULT_GRIPPER,
        table: TableParams = TABLE,
        cloud: CloudParams = DEFAULT_CLOUD,
        state: RopeState | None = None,
    ) -> None:
        self.rope = rope
        self.sim = sim
        self.gripper = gripper
        self.table = table
        self.cloud = cloud
        self._cid = p.connect(p.DIRECT)
        if self._cid < 0:
            raise RuntimeError("could not connect to a PyBullet DIRECT server")
        self._closed = False
        self._bodies: list[int] = []
        self._bends: list[int] = []
        self._steps_since_build = 0
        self._contact_mode = False
        self._table_body = -1
        self.last_rebuild_seconds = 0.0
        if state is None:
            state = state_from_nodes(
                straight_nodes(n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius,
                               table_top=table.top),
                n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius, table_top=table.top,
            )
        self.reset(state)

    @classmethod
    def from_nodes(
        cls,
        rope: RopeParams,
        nodes_n3: np.ndarray,
        *,
        sim: SimParams = DEFAULT_SIM,
        gripper: GripperParams = DEFAULT_GRIPPER,
        table: TableParams = TABLE,
        cloud: CloudParams = DEFAULT_CLOUD,
    ) -> RopeWorld:
        """A world whose rope lies (at rest, unsettled) along the polyline ``nodes_n3`` (N, 3),
        resampled at the link length from its first node; see ``state_from_nodes``."""
        state = state_from_nodes(nodes_n3, n_links=rope.n_links, link_length=rope.link_length,
                                 radius=rope.radius, table_top=table.top)
        return cls(rope, sim=sim, gripper=gripper, table=table, cloud=cloud, state=state)

    # ----------------------------------------------------------------------------------------------
    # lifecycle

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            with contextlib.suppress(p.error):  # already gone (e.g. at interpreter shutdown)
                p.disconnect(physicsClientId=self._cid)

    def __enter__(self) -> RopeWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # never raise from a finaliser
            self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this RopeWorld is closed")

    # ----------------------------------------------------------------------------------------------
    # state

    def reset(self, state: RopeState) -> None:
        """Rebuild the whole simulation with the rope in ``state`` (exactly; no cached solver data)."""
        self._check_open()
        if state.n_links != self.rope.n_links:
            raise ValueError(f"state has {state.n_links} links, the rope has {self.rope.n_links}")
        if state.link_length != self.rope.link_length:
            raise ValueError(f"state link length {state.link_length} != rope's {self.rope.link_length}")
        t0 = time.perf_counter()
        self._build(state)
        self.last_rebuild_seconds = time.perf_counter() - t0
        self._state: RopeState | None = state  # clean: nothing stepped since the rebuild

    def state(self) -> RopeState:
        """The rope's current state. Right after ``reset(s)`` this is ``s`` itself (bit for bit)."""
        self._check_open()
        if self._state is None:
            pos, quat, lin, ang = self._read_full()
            self._state = RopeState(pos, quat, lin, ang, self.rope.link_length)
        return self._state

    def nodes(self) -> np.ndarray:
        """Rope polyline (L + 1, 3)."""
        if self._state is not None:
            return self._state.nodes()
        pos, quat = self._read_poses()
        return nodes_from_poses(pos, quat, self.rope.link_length)

    def observe(self, *, noise_std: float = 0.0, seed: int | None = None) -> np.ndarray:
        """Point cloud (M, 3), M <= ``cloud.max_points``, of the rope's visible upper surface."""
        st = self.state()
        return observe_rope(st.position_l3, st.quaternion_l4, link_length=self.rope.link_length,
                            radius=self.rope.radius, table_top=self.table.top, noise_std=noise_std,
                            seed=seed, params=self.cloud)

    def on_table(self) -> bool:
        """All nodes above the table's rectangle and not fallen below its top."""
        nodes = self.nodes()
        return nodes_on_table(nodes, self.table, self.rope.radius)

    # ----------------------------------------------------------------------------------------------
    # stepping

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with no gripper attached."""
        self._check_open()
        for _ in range(n):
            self._physics_step()

    def _physics_step(self, *, reanchor: bool = True) -> None:
        """One physics step; a plastic rope adopts its current bends as rest shape every
        ``sim.substeps`` steps (counted from the last rebuild), i.e. at trajectory frame boundaries
        (``execute`` does that itself, with the poses it reads anyway)."""
        p.stepSimulation(physicsClientId=self._cid)
        self._state = None
        self._steps_since_build += 1
        if (reanchor and self._bends and self.rope.bend_model == "plastic"
                and self._steps_since_build % self.sim.substeps == 0):
            self._reanchor()

    def _set_contact_mode(self, on: bool, contact_iterations: int | None = None) -> None:
        if on == self._contact_mode:
            return
        self._contact_mode = on
        sim = self.sim
        contact = sim.contact_solver_iterations if contact_iterations is None else contact_iterations
        p.setPhysicsEngineParameter(
            numSolverIterations=contact if on else sim.solver_iterations,
            numNonContactInnerIterations=sim.contact_joint_inner_iterations if on else sim.joint_inner_iterations,
            physicsClientId=self._cid,
        )

    def _reanchor(self, quat_l4: np.ndarray | None = None) -> None:
        if quat_l4 is None:
            quat_l4 = self._read_poses()[1]
        rest_l4 = _bend_rest(quat_l4).tolist()
        cid = self._cid
        for k, rest in zip(self._bends, rest_l4, strict=True):
            p.changeConstraint(k, jointChildFrameOrientation=rest, physicsClientId=cid)

    def settle(self, max_steps: int | None = None) -> int:
        """Step until no node moved more than ``sim.settle_tolerance`` over ``sim.settle_window``
        steps, or ``max_steps`` (default ``sim.settle_max_steps``) steps; returns the steps taken."""
        self._check_open()
        cap = self.sim.settle_max_steps if max_steps is None else max_steps
        window = self.sim.settle_window
        prev = self.nodes()
        taken = 0
        while taken < cap:
            k = min(window, cap - taken)
            self.step(k)
            taken += k
            cur = self.nodes()
            if k == window and float(np.max(np.linalg.norm(cur - prev, axis=1))) <= self.sim.settle_tolerance:
                break
            prev = cur
        return taken

    # ----------------------------------------------------------------------------------------------
    # execution

    def execute(self, traj: BimanualTrajectory, *, record_every: int = 1, gripper: GripperParams | None = None,
                grasp_only: tuple[Collection[int] | None, Collection[int] | None] = (None, None),
                contact_solver_iterations: int | None = None, on_step: StepObserver | None = None
                ) -> ExecutionResult:
        """Run a bimanual gripper trajectory from a fresh rebuild of ``state()``.

        Between trajectory frames t and t + 1 the tool poses are interpolated (linear position, slerped
        orientation) over ``sim.substeps`` physics steps. A gripper closing between t and t + 1 grasps
        with its pose and opening at frame t; one opening releases at frame t. Grippers still closed at
        the last frame release the rope at the end (listed in ``held_at_end``). Frames 0, every
        ``record_every``-th and the last are recorded; diagnostics are computed at every frame.
        ``gripper``: grasp strength and geometry for this execution only (default: the world's).
        ``grasp_only``: per gripper ("l", "r"), the capsules it may grasp (None: any between its
        fingers), e.g. only a rope end, not a strand the end lies on. ``contact_solver_iterations``:
        solver iterations in contact mode for this execution only (default ``sim``'s). ``on_step``:
        called after every physics step (reads the poses each step: slower).
        """
        self._check_open()
        if record_every < 1:
            raise ValueError(f"record_every must be >= 1, got {record_every}")
        if contact_solver_iterations is not None and contact_solver_iterations < 1:
            raise ValueError(f"contact_solver_iterations must be >= 1, got {contact_solver_iterations}")
        grip = self.gripper if gripper is None else gripper
        allowed = [None if c is None else frozenset(int(i) for i in c) for c in grasp_only]
        self.reset(self.state())
        cid = self._cid
        n_frames = len(traj)
        hmat_gt44 = np.stack([traj.l.hmat_t44, traj.r.hmat_t44])
        opening_gt = np.stack([traj.l.opening_t, traj.r.opening_t])
        closed_gt = opening_gt < GRIPPER_THRESHOLD
        quat_gt4 = np.stack([matrix_to_quat(h[:, :3, :3]) for h in hmat_gt44])
        holds: list[list[_Hold]] = [[], []]
        grasps: list[GraspEvent] = []
        slips: list[SlipEvent] = []
        rec = ExecutionRecorder(self.rope, self.table)

        pos, quat = self._read_poses()
        rec.frame(0, pos, quat, hmat_gt44[:, 0], opening_gt[:, 0], record=True)
        for g in range(2):
            if closed_gt[g, 0]:  # closed from the start: grasp with the default open gap
                grasps.append(self._grasp(g, 0, hmat_gt44[g, 0], GRIPPER_OPEN, pos, quat, holds, grip, allowed[g]))

        n_steps = 0
        sub = self.sim.substeps
        u_s = np.arange(1, sub + 1) / sub
        contact_distance = 2.0 * self.rope.radius + self.sim.contact_mode_margin
        for t in range(n_frames - 1):
            for g in range(2):
                if not closed_gt[g, t] and closed_gt[g, t + 1]:
                    grasps.append(self._grasp(g, t, hmat_gt44[g, t], float(opening_gt[g, t]), pos, quat, holds,
                                              grip, allowed[g]))
                elif closed_gt[g, t] and not closed_gt[g, t + 1]:
                    self._release(holds[g])
            active = [g for g in range(2) if holds[g]]
            # constraint targets for every substep of this frame interval
            plans = []
            for g in active:
                gpos_s3, gquat_s4 = self._interpolate(hmat_gt44[g, t], hmat_gt44[g, t + 1], quat_gt4[g, t],
                                                      quat_gt4[g, t + 1], u_s)
                grot_s33 = quat_to_matrix(gquat_s4)
                for h in holds[g]:
                    tp_s3 = gpos_s3 + grot_s33 @ h.rel_44[:3, 3]
                    tq_s4 = quat_multiply(gquat_s4, h.rel_quat_4[None])
                    plans.append((h.constraint, tp_s3.tolist(), tq_s4.tolist(), h.max_force))
            for s in range(sub):
                for constraint, tp, tq, force in plans:
                    p.changeConstraint(constraint, jointChildPivot=tp[s], jointChildFrameOrientation=tq[s],
                                       maxForce=force, physicsClientId=cid)
                self._physics_step(reanchor=False)
                n_steps += 1
                if on_step is not None:
                    on_step(n_steps, *self._read_poses())
            pos, quat = self._read_poses()
            record = (t + 1) % record_every == 0 or t + 1 == n_frames - 1
            if not rec.frame(t + 1, pos, quat, hmat_gt44[:, t + 1], opening_gt[:, t + 1], record=record):
                break  # exploded
            if self._bends and self.rope.bend_model == "plastic":
                self._reanchor(quat)
            max_lag = 0.0
            for g in active:
                for h in list(holds[g]):
                    target = hmat_gt44[g, t + 1] @ h.rel_44
                    lag = float(np.linalg.norm(pos[h.capsule] - target[:3, 3]))
                    if lag > grip.slip_distance:
                        p.removeConstraint(h.constraint, physicsClientId=cid)
                        holds[g].remove(h)
                        slips.append(SlipEvent(GRIPPERS[g], t + 1, h.capsule))
                    else:
                        max_lag = max(max_lag, lag)
            # Spend solver iterations where strands can be forced through each other: while the rope
            # is held and either touches itself or is pulled hard (its held capsules lag behind).
            holding = any(holds[g] for g in range(2))
            self._set_contact_mode(holding and (rec.last_distance < contact_distance
                                                or max_lag > self.sim.contact_mode_lag), contact_solver_iterations)
            rec.contact_mode_frames += int(self._contact_mode)
        held_at_end = tuple(GRIPPERS[g] for g in range(2) if holds[g])
        for g in range(2):
            self._release(holds[g])
        self._set_contact_mode(False)
        if rec.exploded:
            # keep the world usable: back to the last finite poses, at rest
            final = RopeState.at_rest(rec.last_pos, rec.last_quat, link_length=self.rope.link_length)
            self.reset(final)
        else:
            final = self.state()
        return ExecutionResult(
            grasps=tuple(grasps),
            slips=tuple(slips),
            frame_index_f=np.asarray(rec.frames, dtype=np.int64),
            nodes_fn3=np.asarray(rec.nodes),
            hmat_fg44=np.asarray(rec.hmats),
            opening_fg=np.asarray(rec.openings),
            diagnostics=rec.diagnostics(final.nodes()),
            final_state=final,
            n_steps=n_steps,
            held_at_end=held_at_end,
        )

    # ----------------------------------------------------------------------------------------------
    # grasping

    def capsules_between_fingers(self, hmat_44: np.ndarray, gap: float,
                                 pos_l3: np.ndarray | None = None, quat_l4: np.ndarray | None = None) -> list[int]:
        """Indices of capsules whose centre or an end point lies in the region between the fingers of a
        gripper at tool pose ``hmat_44`` with finger gap ``gap`` (see ``GripperParams``)."""
        if pos_l3 is None or quat_l4 is None:
            pos_l3, quat_l4 = self._read_poses()
        return capsules_in_grasp_region(pos_l3, quat_l4, self.rope.link_length, hmat_44, gap, self.gripper)

    def _grasp(self, g: int, frame: int, hmat_44: np.ndarray, gap: float, pos_l3: np.ndarray,
               quat_l4: np.ndarray, holds: list[list[_Hold]], grip: GripperParams,
               allowed: frozenset[int] | None) -> GraspEvent:
        self._release(holds[g])
        picked = capsules_in_grasp_region(pos_l3, quat_l4, self.rope.link_length, hmat_44, gap, grip)
        if allowed is not None:
            picked = [i for i in picked if i in allowed]
        inv = np.linalg.inv(hmat_44)
        rot_l33 = quat_to_matrix(quat_l4[picked]) if picked else np.zeros((0, 3, 3))
        share = grip.capsule_force(len(picked))
        for k, idx in enumerate(picked):
            cap = np.eye(4)
            cap[:3, :3] = rot_l33[k]
            cap[:3, 3] = pos_l3[idx]
            cid = p.createConstraint(self._bodies[idx], -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                     pos_l3[idx].tolist(), [0, 0, 0, 1], quat_l4[idx].tolist(),
                                     physicsClientId=self._cid)
            p.changeConstraint(cid, maxForce=share, physicsClientId=self._cid)
            rel = inv @ cap
            holds[g].append(_Hold(cid, idx, share, rel, matrix_to_quat(rel[None, :3, :3])[0]))
        return GraspEvent(GRIPPERS[g], frame, tuple(picked))

    def _release(self, holds: list[_Hold]) -> None:
        for h in holds:
            p.removeConstraint(h.constraint, physicsClientId=self._cid)
        holds.clear()

    @staticmethod
    def _interpolate(h0: np.ndarray, h1: np.ndarray, q0: np.ndarray, q1: np.ndarray,
                     u_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos_s3 = h0[None, :3, 3] + u_s[:, None] * (h1[:3, 3] - h0[:3, 3])[None]
        quat_s4 = slerp(q0, q1, u_s)
        return pos_s3, quat_s4

    # ----------------------------------------------------------------------------------------------
    # building and reading

    def _build(self, state: RopeState) -> None:
        cid = self._cid
        rope, sim, table = self.rope, self.sim, self.table
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=sim.dt,
            numSubSteps=0,
            numSolverIterations=sim.solver_iterations,
            numNonContactInnerIterations=sim.joint_inner_iterations,
            erp=sim.joint_erp,
            contactERP=sim.contact_erp,
            enableConeFriction=int(sim.cone_friction),
            deterministicOverlappingPairs=1,
            contactBreakingThreshold=sim.contact_breaking_threshold,
            physicsClientId=cid,
        )
        p.setGravity(0.0, 0.0, -sim.gravity, physicsClientId=cid)
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(table.half_extents), physicsClientId=cid)
        self._table_body = p.createMultiBody(0.0, box, basePosition=[0.0, 0.0, table.top - 0.5 * table.thickness],
                                             physicsClientId=cid)
        p.changeDynamics(self._table_body, -1, lateralFriction=table.friction, physicsClientId=cid)
        shape = p.createCollisionShape(p.GEOM_CAPSULE, radius=rope.radius, height=rope.link_length,
                                       physicsClientId=cid)
        bodies = []
        pos_l3, quat_l4 = state.position_l3, state.quaternion_l4
        lin_l3, ang_l3 = state.linear_velocity_l3, state.angular_velocity_l3
        for i in range(rope.n_links):
            b = p.createMultiBody(rope.link_mass, shape, basePosition=pos_l3[i].tolist(),
                                  baseOrientation=quat_l4[i].tolist(), physicsClientId=cid)
            p.changeDynamics(b, -1, lateralFriction=rope.friction, rollingFriction=rope.rolling_friction,
                             linearDamping=rope.linear_damping,
                             angularDamping=rope.angular_damping,
                             activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=cid)
            p.resetBaseVelocity(b, lin_l3[i].tolist(), ang_l3[i].tolist(), physicsClientId=cid)
            bodies.append(b)
        half = 0.5 * rope.link_length
        bends: list[int] = []
        rest_l4 = _bend_rest(quat_l4) if rope.bend_model == "plastic" else None
        for i in range(rope.n_links - 1):
            a, b = bodies[i], bodies[i + 1]
            j = p.createConstraint(a, -1, b, -1, p.JOINT_POINT2POINT, [0, 0, 0], [0, 0, half], [0, 0, -half],
                                   physicsClientId=cid)
            p.changeConstraint(j, maxForce=rope.joint_max_force, physicsClientId=cid)
            if rope.bend_max_force > 0:
                # rest orientation: straight (elastic) or the current bend (plastic)
                rest = rest_l4[i].tolist() if rest_l4 is not None else [0.0, 0.0, 0.0, 1.0]
                k = p.createConstraint(a, -1, b, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, half], [0, 0, -half],
                                       [0, 0, 0, 1], rest, physicsClientId=cid)
                p.changeConstraint(k, maxForce=rope.bend_max_force, physicsClientId=cid)
                bends.append(k)
            p.setCollisionFilterPair(a, b, -1, -1, 0, physicsClientId=cid)
        self._bodies = bodies
        self._bends = bends
        self._steps_since_build = 0
        self._contact_mode = False

    def _read_poses(self) -> tuple[np.ndarray, np.ndarray]:
        cid = self._cid
        get = p.getBasePositionAndOrientation
        poses = [get(b, physicsClientId=cid) for b in self._bodies]
        return np.array([q[0] for q in poses]), np.array([q[1] for q in poses])

    def _read_full(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        pos, quat = self._read_poses()
        cid = self._cid
        vel = [p.getBaseVelocity(b, physicsClientId=cid) for b in self._bodies]
        return pos, quat, np.array([v[0] for v in vel]), np.array([v[1] for v in vel])

    @property
    def client_id(self) -> int:
        return self._cid

    @property
    def body_ids(self) -> tuple[int, ...]:
        return tuple(self._bodies)

    def debug_info(self) -> dict[str, Any]:
        """Counts useful when profiling: bodies, constraints, contact points now."""
        cid = self._cid
        return {
            "bodies": p.getNumBodies(physicsClientId=cid),
            "constraints": p.getNumConstraints(physicsClientId=cid),
            "contacts": len(p.getContactPoints(physicsClientId=cid)),
        }


def _bend_rest(quat_l4: np.ndarray) -> np.ndarray:
    """Child-frame orientations (L - 1, 4) that make each bending constraint's rest pose the current
    relative orientation of capsules l and l + 1 (pybullet: R_parent == R_child * child_frame)."""
    q = np.asarray(quat_l4, float)
    inv_child = q[1:] * np.array([-1.0, -1.0, -1.0, 1.0])
    return quat_multiply(inv_child, q[:-1])
