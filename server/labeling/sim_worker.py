"""What runs inside the candidate-simulation worker processes (spawned: no state from the server).

Index letters: t = kept replay frame, f = recorded frame, k = rope node, g = gripper (0 = l, 1 = r),
l = rope link. Each process keeps one ``core.benchmark.mdp.Transition`` per set of MDP parameters (its world
is rebuilt for every action, so results do not depend on what ran before: same state + segment ->
same outcome). Everything here is a module-level function of picklable arguments.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from core.benchmark.mdp import MDPParams, Transition
from core.demos.library import Segment
from core.demos.trajectory import FRAME_DT
from core.sim.state import RopeState

_TRANSITIONS: dict[MDPParams, Transition] = {}


@dataclass(frozen=True)
class SimJob:
    mdp: MDPParams
    state_l13: np.ndarray
    segment: Segment
    max_frames: int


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


def _transition(params: MDPParams) -> Transition:
    transition = _TRANSITIONS.get(params)
    if transition is None:
        transition = _TRANSITIONS[params] = Transition(params)
    return transition


def keep_frames(n_frames: int, max_frames: int) -> np.ndarray:
    """Indices of at most ``max_frames`` evenly spread frames of ``n_frames``, first and last kept."""
    if n_frames <= max_frames:
        return np.arange(n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, max_frames)).astype(np.int64))


def simulate(job: SimJob) -> SimOutput:
    t0 = time.perf_counter()
    params = job.mdp
    state = RopeState.from_array(job.state_l13, link_length=params.rope.link_length)
    outcome = _transition(params)(state, job.segment)
    replay: list[np.ndarray | None] = [None, None, None, None]
    if outcome.execution is not None:
        result = outcome.execution
        keep = keep_frames(len(result.frame_index_f), job.max_frames)
        replay = [
            result.nodes_fn3[keep].astype(np.float32),
            result.hmat_fg44[keep].astype(np.float32),
            result.opening_fg[keep].astype(np.float32),
            (result.frame_index_f[keep] * FRAME_DT).astype(np.float32),
        ]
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
