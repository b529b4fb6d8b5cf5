"""What runs inside the candidate-simulation worker processes (spawned: no state from the server).

Index letters: t = kept replay frame, f = recorded frame, k = rope node, g = gripper (0 = l, 1 = r),
l = rope link. Each process keeps one ``core.benchmark.mdp.Transition`` per set of MDP parameters (its world
is rebuilt for every action, so results do not depend on what ran before: same state + segment ->
same outcome). Everything here is a module-level function of picklable arguments.

The pull test. A candidate is executed as a benchmark episode executes it (``Transition``), except
that the worker runs the pull test itself, on the same condition and in the same world as
``core.benchmark.mdp.execute_trajectory`` does (``MDPParams.pulls`` of the loose knot, nothing
failed), so that it can record the pull's rope frames (``pull_test(on_step=...)``) for the replay:
the verdict is the same (the pull rebuilds the world from the settled state either way). The
replay then holds the action's frames and, from index ``replay_pull_from`` on, at most
``max_pull_frames`` frames of the pull, ``PULL_GAP`` seconds after the action's last frame (the
settling in between is not recorded).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from core.benchmark.mdp import MDPParams, Transition
from core.demos.library import Segment
from core.demos.trajectory import FRAME_DT
from core.knots import KnotType
from core.sim.geometry import nodes_from_poses
from core.sim.pull import PullParams, PullVerdict, plan_pull, pull_test
from core.sim.state import RopeState

if TYPE_CHECKING:
    from core.sim.world import RopeWorld

_TRANSITIONS: dict[MDPParams, Transition] = {}
PULL_GAP = 0.5  # s: between the action's last replay frame and the pull's first (the settling)


@dataclass(frozen=True)
class SimJob:
    mdp: MDPParams
    state_l13: np.ndarray
    segment: Segment
    max_frames: int
    max_pull_frames: int = 30


@dataclass(frozen=True)
class SimOutput:
    knot_type: str
    n_crossings: int
    failure: str | None
    registration_cost: float
    outcome_state_l13: np.ndarray
    replay_rope_tk3: np.ndarray | None  # float32
    replay_grippers_tg44: np.ndarray | None  # float32
    replay_opening_tg: np.ndarray | None  # float32
    replay_time_t: np.ndarray | None  # float32, seconds since the start of the segment
    sim_seconds: float
    pid: int
    pull_verdict: dict[str, Any] | None = None  # PullVerdict.to_dict(); None: not pulled
    replay_pull_from: int | None = None  # first replay frame of the pull (None: the replay has none)


def _transition(params: MDPParams) -> Transition:
    """A transition that executes and judges the loose knot only: ``simulate`` pulls (see the module
    docstring). One per process and rope, whatever the pull parameters."""
    key = replace(params, pull=None)
    transition = _TRANSITIONS.get(key)
    if transition is None:
        transition = _TRANSITIONS[key] = Transition(key)
    return transition


@dataclass(frozen=True)
class PullReplay:
    """The pull's recorded frames (f = trajectory frame of the pull): rope nodes, gripper tool frames
    and openings, and each frame's index in the pull trajectory."""

    frame_index_f: np.ndarray
    nodes_fk3: np.ndarray
    hmat_fg44: np.ndarray
    opening_fg: np.ndarray


def recorded_pull(world: RopeWorld, state: RopeState, *, goal: KnotType,
                  params: PullParams) -> tuple[PullVerdict, PullReplay]:
    """``core.sim.pull.pull_test`` of ``state``, recording the rope at every trajectory frame of the
    pull (the physics step that ends it); the grippers follow the pull's planned trajectory."""
    traj = plan_pull(state.nodes(), params=params).trajectory  # what pull_test executes
    substeps = world.sim.substeps
    link_length = world.rope.link_length
    frames, nodes = [0], [state.nodes()]

    def observe(n_step: int, position_l3: np.ndarray, quaternion_l4: np.ndarray) -> None:
        if n_step % substeps == 0:
            frames.append(n_step // substeps)
            nodes.append(nodes_from_poses(position_l3, quaternion_l4, link_length))

    verdict = pull_test(world, state, goal=goal, params=params, on_step=observe)
    index_f = np.asarray(frames, np.int64)
    hmat_fg44 = np.stack([traj.l.hmat_t44[index_f], traj.r.hmat_t44[index_f]], axis=1)
    opening_fg = np.stack([traj.l.opening_t[index_f], traj.r.opening_t[index_f]], axis=1)
    return verdict, PullReplay(index_f, np.stack(nodes), hmat_fg44, opening_fg)


def keep_frames(n_frames: int, max_frames: int) -> np.ndarray:
    """Indices of at most ``max_frames`` evenly spread frames of ``n_frames``, first and last kept."""
    if n_frames <= max_frames:
        return np.arange(n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, max_frames)).astype(np.int64))


def simulate(job: SimJob) -> SimOutput:
    t0 = time.perf_counter()
    params = job.mdp
    state = RopeState.from_array(job.state_l13, link_length=params.rope.link_length)
    transition = _transition(params)
    outcome = transition(state, job.segment)
    pull: PullReplay | None = None
    if outcome.failure is None and params.pull is not None and params.pulls(outcome.knot):
        world = transition.world()
        verdict, pull = recorded_pull(world, outcome.next_state, goal=outcome.knot, params=params.pull)
        world.reset(outcome.next_state)
        outcome = replace(outcome, pulled=verdict)
    replay: list[np.ndarray | None] = [None, None, None, None]
    pull_from = None
    if outcome.execution is not None:
        result = outcome.execution
        keep = keep_frames(len(result.frame_index_f), job.max_frames)
        rope, grippers, opening = result.nodes_fn3[keep], result.hmat_fg44[keep], result.opening_fg[keep]
        times = result.frame_index_f[keep] * FRAME_DT
        if pull is not None and len(pull.frame_index_f) >= 2:
            pull_from = len(keep)
            kept = keep_frames(len(pull.frame_index_f), job.max_pull_frames)
            rope = np.concatenate([rope, pull.nodes_fk3[kept]])
            grippers = np.concatenate([grippers, pull.hmat_fg44[kept]])
            opening = np.concatenate([opening, pull.opening_fg[kept]])
            times = np.concatenate([times, times[-1] + PULL_GAP + pull.frame_index_f[kept] * FRAME_DT])
        replay = [a.astype(np.float32) for a in (rope, grippers, opening, times)]
    return SimOutput(
        knot_type=str(outcome.knot),
        n_crossings=int(outcome.n_crossings),
        failure=outcome.failure,
        registration_cost=float(outcome.registration_cost),
        outcome_state_l13=outcome.next_state.to_array(),
        replay_rope_tk3=replay[0],
        replay_grippers_tg44=replay[1],
        replay_opening_tg=replay[2],
        replay_time_t=replay[3],
        sim_seconds=time.perf_counter() - t0,
        pid=os.getpid(),
        pull_verdict=None if outcome.pulled is None else outcome.pulled.to_dict(),
        replay_pull_from=pull_from,
    )


def perturbed_start(mdp: MDPParams, state_l13: np.ndarray, seed: int) -> np.ndarray:
    """The benchmark perturbation (``core.benchmark.tasks.perturb``) of a library start state, settled."""
    from core.benchmark.tasks import perturb

    world = _transition(mdp).world()
    state = RopeState.from_array(state_l13, link_length=mdp.rope.link_length)
    rng = np.random.default_rng(seed)
    return perturb(state, rng, world).to_array()


def warm_up(mdp: MDPParams) -> int:
    """Import the simulator and build a world, so that the first real candidate does not pay for it."""
    _transition(mdp).world()
    return os.getpid()
