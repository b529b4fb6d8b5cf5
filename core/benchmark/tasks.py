"""Benchmark tasks: task specifications, the initial-state perturbation and the shipped state sets.

Index letters: n = rope node, l = rope link (capsule), p = perturbation point, s = state in a set.

Perturbation (docs/design.md §8, paper §VI-A): choose ``n_points`` evenly spaced points along the rope (at
arc-length fractions (p + 1/2) / n_points), push each ``distance`` in a uniformly random horizontal
direction with a *tent* profile that is 1 at the point and falls linearly to 0 halfway to the
neighbouring points (the pushes add up), redraw until the pushed rope does not cross itself in
projection, restore the original length (resample at equal arc length, scale about the middle node so
that chords are one link long, rebuild the capsules), settle in the simulator; redraw if the settled
rope crosses itself or is not on the table. Each draw is a pure function of the generator's state, so
a state set is reproducible from its seed.

State-set file (HDF5): groups ``eval`` and ``holdout`` (or any name), each with ``rope_state``
(S, L, 13) float64 settled states, ``source_segment`` (S,) names of the library demonstrations whose
start states were perturbed and ``draw_seed`` (S,) the seed of each state's own generator; group attrs
``seed``, ``n``; root attrs ``format_version``, ``task``, ``library`` (file name), ``perturbation``
(JSON), ``git_revision``, ``created``.
"""

from __future__ import annotations

import datetime
import functools
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from core.demos.library import HDF5_LIBVER
from core.knots import KnotType, crossing_count
from core.provenance import git_revision
from core.sim.params import FIGURE_EIGHT_ROPE, OVERHAND_ROPE, TABLE, GripperParams, RopeParams, TableParams
from core.sim.pull import DEFAULT_PULL, PullParams
from core.sim.state import RopeState, state_from_nodes

if TYPE_CHECKING:
    from core.demos.library import DemoLibrary
    from core.sim.world import RopeWorld

STATES_FORMAT_VERSION = 1
EVAL_SEED = 1000
HOLDOUT_SEED = 2000
SET_SIZE = 100


@dataclass(frozen=True)
class TaskSpec:
    """A benchmark task: tie ``goal`` within ``max_actions`` actions with a rope of ``rope``. A knot
    counts when it survives the pull test ``pull`` (``core.sim.pull``): the classifier sees ``goal``
    in the settled rope, and again, closed over and under everything, after both ends were pulled
    apart."""

    name: str
    goal: KnotType
    max_actions: int
    rope: RopeParams
    library_file: str
    states_file: str
    pull: PullParams = DEFAULT_PULL

    @property
    def gripper(self) -> GripperParams:
        """The robot's grip: the one the task's library was recorded with (its demonstrations replay only
        on that), so a library built with another grip (``knotlab library build --gripper``) brings it."""
        from core.datasets import data_path

        path = data_path(self.library_file)
        return _library_gripper(str(path), path.stat().st_mtime_ns)


# The figure-eight pull goes faster: its 80-link rope costs 1.6 s CPU per pull at 0.1 m/s (2.1 s at
# most), 1.1 s at 0.15 m/s with the same verdicts and overlaps (benchmarks/pull_test_cost.py).
TASKS: dict[str, TaskSpec] = {
    "overhand": TaskSpec("overhand", "overhand", 5, OVERHAND_ROPE, "overhand_library.h5", "overhand_states.h5"),
    "figure_eight": TaskSpec("figure_eight", "figure_eight", 6, FIGURE_EIGHT_ROPE, "figure_eight_library.h5",
                             "figure_eight_states.h5", PullParams(speed=0.15)),
}


@functools.lru_cache(maxsize=8)
def _library_gripper(path: str, mtime_ns: int) -> GripperParams:
    from core.demos.library import read_library_gripper

    return read_library_gripper(path)


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known: {list(TASKS)}") from None


@dataclass(frozen=True)
class PerturbParams:
    """See the module docstring. ``max_tries``: draws before giving up (a ValueError)."""

    n_points: int = 5
    distance: float = 0.10
    max_tries: int = 100

    def __post_init__(self) -> None:
        if self.n_points < 1 or not self.distance >= 0 or self.max_tries < 1:
            raise ValueError("n_points and max_tries must be >= 1, distance >= 0")


PROTOCOL = PerturbParams()


# ----------------------------------------------------------------------------------------------
# Geometry (pure)


def _arc(nodes_n3: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(nodes_n3, axis=0), axis=1))])


def tent_weights(nodes_n3: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Push points (P,) node indices and tent weights (P, N): 1 at point p, 0 from halfway to its
    neighbours on (points are 1/P of the length apart, so the half-width is 1/(2P) of the length)."""
    s_n = _arc(np.asarray(nodes_n3, float))
    length = s_n[-1]
    centres_p = (np.arange(n_points) + 0.5) / n_points * length
    half = 0.5 * length / n_points
    w_pn = np.clip(1.0 - np.abs(s_n[None, :] - centres_p[:, None]) / half, 0.0, 1.0)
    idx_p = np.array([int(np.argmin(np.abs(s_n - c))) for c in centres_p])
    return idx_p, w_pn


def push(nodes_n3: np.ndarray, rng: np.random.Generator, *, params: PerturbParams = PROTOCOL) -> np.ndarray:
    """The pushed polyline (N, 3) before length restoration: each node moved by the sum of the tents
    times a random horizontal ``distance`` push per point (draws ``n_points`` angles from ``rng``)."""
    nodes = np.asarray(nodes_n3, float)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or len(nodes) < 2:
        raise ValueError(f"nodes_n3 must have shape (N >= 2, 3), got {nodes.shape}")
    _, w_pn = tent_weights(nodes, params.n_points)
    ang_p = rng.uniform(0.0, 2.0 * np.pi, params.n_points)
    d_p3 = params.distance * np.stack([np.cos(ang_p), np.sin(ang_p), np.zeros_like(ang_p)], axis=1)
    return nodes + w_pn.T @ d_p3


def restore_length(nodes_n3: np.ndarray, *, n_links: int, link_length: float) -> np.ndarray:
    """Nodes (n_links + 1, 3) at equal arc-length spacing along ``nodes_n3``, scaled in xy about the
    middle node so the rope is ``n_links * link_length`` long (chords then are ~one link)."""
    nodes = np.asarray(nodes_n3, float)
    s = _arc(nodes)
    t = np.linspace(0.0, s[-1], n_links + 1)
    out = np.stack([np.interp(t, s, nodes[:, k]) for k in range(3)], axis=1)
    chord = float(np.linalg.norm(np.diff(out, axis=0), axis=1).sum())
    mid = out[len(out) // 2, :2].copy()
    out[:, :2] = mid + (out[:, :2] - mid) * (n_links * link_length / chord)
    return out


# ----------------------------------------------------------------------------------------------
# With the simulator


def settle_state(world: RopeWorld, state: RopeState) -> RopeState:
    """``state`` after settling in ``world`` (rebuilt from it)."""
    world.reset(state)
    world.settle()
    return world.state()


def perturb(state: RopeState, rng: np.random.Generator, world: RopeWorld, *,
            params: PerturbParams = PROTOCOL, table: TableParams = TABLE, keep_crossings: bool = False,
            accept: Callable[[np.ndarray], bool] | None = None) -> RopeState:
    """A settled perturbation of ``state`` (see the module docstring), drawn from ``rng``.
    ``keep_crossings``: instead of no crossing, require as many crossings as ``state`` has (for
    perturbing intermediate states of a knot, e.g. a rope with a loop). ``accept``: also redraw until
    it holds for the settled nodes (N, 3): the same count can be another structure."""
    rope = world.rope
    base = state.nodes()
    want = crossing_count(base) if keep_crossings else 0
    for _ in range(params.max_tries):
        pushed = push(base, rng, params=params)
        if crossing_count(pushed) != want:
            continue
        nodes = restore_length(pushed, n_links=rope.n_links, link_length=rope.link_length)
        if accept is not None and not accept(nodes):  # cheaper before settling; settling can still change it
            continue
        new = state_from_nodes(nodes, n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius,
                               table_top=table.top)
        settled = settle_state(world, new)
        settled_nodes = settled.nodes()
        if world.on_table() and crossing_count(settled_nodes) == want and (accept is None or accept(settled_nodes)):
            return settled
    raise ValueError(f"no valid perturbation in {params.max_tries} draws")


def straight_state(rope: RopeParams, *, centre_xy: tuple[float, float] = (0.0, 0.0), angle: float = 0.0,
                   table: TableParams = TABLE) -> RopeState:
    """A straight rope at rest on the table (not settled)."""
    from core.sim.state import straight_nodes

    nodes = straight_nodes(n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius,
                           table_top=table.top, centre_xy=centre_xy, angle=angle)
    return state_from_nodes(nodes, n_links=rope.n_links, link_length=rope.link_length, radius=rope.radius,
                            table_top=table.top)


# ----------------------------------------------------------------------------------------------
# State sets


@dataclass(frozen=True, eq=False)
class StateSet:
    """Initial states of one benchmark split: ``states`` drawn with seed ``seed`` by perturbing the
    start states of the library segments ``sources``; ``draw_seeds[s]`` regenerates state s."""

    task: str
    name: str
    seed: int
    states: list[RopeState]
    sources: list[str]
    draw_seeds: list[int]

    def __len__(self) -> int:
        return len(self.states)


def draw_seeds(seed: int, n: int) -> list[int]:
    """Per-state seeds of a set: state s depends only on (seed, s), so prefixes of sets agree."""
    return [int(x) for x in np.random.SeedSequence(seed).generate_state(n, dtype=np.uint32)]


def build_state_set(task: str, seed: int, n: int, *, library: DemoLibrary | None = None, name: str = "eval",
                    params: PerturbParams = PROTOCOL, world: RopeWorld | None = None,
                    progress: bool = False) -> StateSet:
    """``n`` benchmark initial states of ``task`` from ``seed``: state s perturbs the start state of a
    random step-0 demonstration of ``library`` (default: the shipped library), with a generator
    seeded by ``draw_seeds(seed, n)[s]``."""
    from core.demos.library import read_library
    from core.sim.world import RopeWorld

    spec = get_task(task)
    if library is None:
        from core.datasets import data_path

        library = read_library(data_path(spec.library_file))
    starts = [s for s in library if s.kind == "demo" and s.step == 0]
    if not starts:
        raise ValueError("the library has no step-0 demonstration segments to perturb")
    own = world is None
    w = RopeWorld(spec.rope, gripper=spec.gripper) if world is None else world
    states: list[RopeState] = []
    sources: list[str] = []
    seeds = draw_seeds(seed, n)
    iterator: Any = range(n)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"{task} {name} states", unit="state")
    try:
        for s in iterator:
            rng = np.random.default_rng(seeds[s])
            src = starts[int(rng.integers(len(starts)))]
            start = RopeState.from_array(src.rope_state_l13, link_length=spec.rope.link_length)
            states.append(perturb(start, rng, w, params=params))
            sources.append(src.name)
    finally:
        if own:
            w.close()
    return StateSet(task, name, seed, states, sources, seeds)


def write_state_sets(sets: Sequence[StateSet], path: str | Path, *, library_file: str = "",
                     params: PerturbParams = PROTOCOL) -> None:
    if not sets:
        raise ValueError("no state sets to write")
    task = sets[0].task
    if any(s.task != task for s in sets):
        raise ValueError("all state sets in one file must be of one task")
    with h5py.File(path, "w", libver=HDF5_LIBVER) as f:
        f.attrs.update(format_version=STATES_FORMAT_VERSION, task=task, library=library_file,
                       perturbation=json.dumps(asdict(params), sort_keys=True), git_revision=git_revision(),
                       created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"))
        for s in sets:
            g = f.create_group(s.name)
            g.attrs.update(seed=s.seed, n=len(s))
            g.create_dataset("rope_state", data=np.stack([x.to_array() for x in s.states]), compression="gzip",
                             compression_opts=6, shuffle=True)
            g.create_dataset("source_segment", data=np.array(s.sources, dtype=h5py.string_dtype()))
            g.create_dataset("draw_seed", data=np.array(s.draw_seeds, dtype=np.uint32))


def read_state_sets(path: str | Path) -> dict[str, StateSet]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no state-set file at {path}")
    with h5py.File(path, "r") as f:
        version = int(f.attrs.get("format_version", -1))
        if version != STATES_FORMAT_VERSION:
            raise ValueError(f"{path}: state-set format version {version}, this knotlab reads {STATES_FORMAT_VERSION}")
        task = str(f.attrs["task"])
        link = get_task(task).rope.link_length
        out = {}
        for name, g in f.items():
            arr = np.asarray(g["rope_state"], np.float64)
            out[name] = StateSet(task, name, int(g.attrs["seed"]),
                                 [RopeState.from_array(a, link_length=link) for a in arr],
                                 [x.decode() if isinstance(x, bytes) else str(x) for x in g["source_segment"][()]],
                                 [int(x) for x in g["draw_seed"][()]])
        return out


def load_states(task: str, which: str = "eval") -> StateSet:
    """A shipped benchmark split of ``task``: ``"eval"`` or ``"holdout"``."""
    from core.datasets import data_path

    sets = read_state_sets(data_path(get_task(task).states_file))
    if which not in sets:
        raise KeyError(f"{task} state file has splits {sorted(sets)}, not {which!r}")
    return sets[which]
