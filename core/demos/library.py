"""Demonstration segments and libraries, stored as HDF5 (docs/design.md §5).

Index letters: n = cloud point, k = rope node, l = rope link (capsule), t = trajectory frame.

File layout (compatible in spirit with the original ``actions.h5``): one group per segment,
named ``demo{K}-seg{NN}`` or ``recovery{K}-seg{NN}``, holding

- ``cloud_xyz`` (n, 3) observed start cloud, ``rope_nodes`` (k, 3) true start polyline,
  ``rope_state`` (l, 13) exact start state (position, xyzw quaternion, linear, angular velocity),
- ``{l,r}_gripper_tool_frame/hmat`` (t, 4, 4) and ``{l,r}_gripper_joint`` (t,) finger gap,
- attrs ``task``, ``step``, ``demo``, ``kind`` (demo | recovery), ``seed``;

root attrs ``format_version``, ``task``, ``seed``, ``generator`` (JSON of the generator's
parameters), ``git_revision``, ``created``. Trajectories and clouds are stored as float32 (what
is stored is what is replayed); states as float64, so that replays are exact.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np

from core.demos.trajectory import GRIPPERS, BimanualTrajectory, GripperTrajectory
from core.sim.params import DEFAULT_GRIPPER, FIGURE_EIGHT_GRIPPER, GripperParams

FORMAT_VERSION = 1
SegmentKind = Literal["demo", "recovery"]
_NAME_RE = re.compile(r"^(demo|recovery)(\d+)-seg(\d+)$")


def segment_name(kind: SegmentKind, demo: int, step: int) -> str:
    return f"{kind}{demo}-seg{step:02d}"


def parse_segment_name(name: str) -> tuple[SegmentKind, int, int]:
    """``"demo3-seg01"`` -> ``("demo", 3, 1)``."""
    match = _NAME_RE.match(name)
    if match is None:
        raise ValueError(f"not a segment name: {name!r} (expected demo{{K}}-seg{{NN}} or recovery{{K}}-seg{{NN}})")
    kind: SegmentKind = "demo" if match.group(1) == "demo" else "recovery"
    return kind, int(match.group(2)), int(match.group(3))


@dataclass(frozen=True)
class Segment:
    """One demonstration step: the rope it started from and what the grippers did."""

    name: str
    task: str
    step: int
    demo: int
    kind: SegmentKind
    seed: int
    cloud_n3: np.ndarray
    rope_nodes_k3: np.ndarray
    rope_state_l13: np.ndarray
    trajectory: BimanualTrajectory

    def __post_init__(self) -> None:
        parse_segment_name(self.name)
        for label, array, width in (("cloud_n3", self.cloud_n3, 3), ("rope_nodes_k3", self.rope_nodes_k3, 3),
                                    ("rope_state_l13", self.rope_state_l13, 13)):
            if array.ndim != 2 or array.shape[1] != width:
                raise ValueError(f"segment {self.name}: {label} must have shape (*, {width}), got {array.shape}")


@dataclass
class DemoLibrary:
    """An ordered collection of segments for one task, plus how it was made."""

    task: str
    segments: list[Segment]
    seed: int = 0
    generator: dict[str, Any] = field(default_factory=dict)
    git_revision: str = ""
    created: str = ""

    def __post_init__(self) -> None:
        names = [s.name for s in self.segments]
        if len(set(names)) != len(names):
            raise ValueError("segment names in a library must be unique")
        self._index = {name: i for i, name in enumerate(names)}

    def __len__(self) -> int:
        return len(self.segments)

    def __iter__(self) -> Iterator[Segment]:
        return iter(self.segments)

    def __getitem__(self, key: int | str) -> Segment:
        return self.segments[self._index[key]] if isinstance(key, str) else self.segments[key]

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.segments]

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"library has no segment {name!r}") from None

    @property
    def clouds(self) -> list[np.ndarray]:
        return [s.cloud_n3 for s in self.segments]

    @property
    def gripper(self) -> GripperParams:
        """The grip the demonstrations were recorded with (``generator_gripper``)."""
        return generator_gripper(self.task, self.generator)

    def counts_by_step(self) -> dict[tuple[str, int], int]:
        """Number of segments per (kind, step)."""
        counts: dict[tuple[str, int], int] = {}
        for s in self.segments:
            counts[(s.kind, s.step)] = counts.get((s.kind, s.step), 0) + 1
        return dict(sorted(counts.items()))


# HDF5 1.10 object headers and chunk indexes: half the file size of the 1.8 defaults for hundreds of
# small groups (5.8 -> 2.8 MB for the overhand library); any HDF5 >= 1.10 reads them.
HDF5_LIBVER = ("v110", "latest")


def generator_gripper(task: str, generator: dict[str, Any]) -> GripperParams:
    """The grip a library's ``generator`` attribute says it was made with: its spec's (generator 5 on), else
    that of its generator (4: the figure-eight's per-link grip, unrecorded; before: the shared grip)."""
    recorded = generator.get("spec", {}).get("gripper")
    if recorded is not None:
        return GripperParams(**recorded)
    if generator.get("version") == 4 and task == "figure_eight":
        return FIGURE_EIGHT_GRIPPER
    return DEFAULT_GRIPPER


def read_library_gripper(path: str | Path) -> GripperParams:
    """``read_library(path).gripper`` without reading the segments."""
    with h5py.File(path, "r") as f:
        return generator_gripper(str(f.attrs["task"]), json.loads(f.attrs["generator"]))


def write_library(library: DemoLibrary, path: str | Path) -> None:
    """Write ``library`` to ``path`` (overwritten), compressed."""
    opts: dict[str, Any] = {"compression": "gzip", "compression_opts": 6, "shuffle": True}
    with h5py.File(path, "w", libver=HDF5_LIBVER) as f:
        f.attrs.update(format_version=FORMAT_VERSION, task=library.task, seed=library.seed,
                       generator=json.dumps(library.generator, sort_keys=True),
                       git_revision=library.git_revision, created=library.created)
        f.attrs["segment_order"] = json.dumps(library.names)
        for s in library.segments:
            g = f.create_group(s.name)
            g.attrs.update(task=s.task, step=s.step, demo=s.demo, kind=s.kind, seed=s.seed)
            g.create_dataset("cloud_xyz", data=s.cloud_n3.astype(np.float32), **opts)
            g.create_dataset("rope_nodes", data=s.rope_nodes_k3.astype(np.float64), **opts)
            g.create_dataset("rope_state", data=s.rope_state_l13.astype(np.float64), **opts)
            for name in GRIPPERS:
                arm = s.trajectory.gripper(name)
                g.create_dataset(f"{name}_gripper_tool_frame/hmat", data=arm.hmat_t44.astype(np.float32), **opts)
                g.create_dataset(f"{name}_gripper_joint", data=arm.opening_t.astype(np.float32), **opts)


def stored(array: np.ndarray) -> np.ndarray:
    """``array`` as it reads back from a library file (trajectories and clouds are float32)."""
    return np.asarray(array, dtype=np.float32).astype(np.float64)


def read_library(path: str | Path) -> DemoLibrary:
    """Read a library written by :func:`write_library`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no library file at {path}")
    with h5py.File(path, "r") as f:
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise ValueError(f"{path}: library format version {version}, this knotlab reads {FORMAT_VERSION}")
        order: Sequence[str] = json.loads(f.attrs["segment_order"])
        segments = [_read_segment(name, f[name]) for name in order]
        return DemoLibrary(
            task=str(f.attrs["task"]), segments=segments, seed=int(f.attrs["seed"]),
            generator=json.loads(f.attrs["generator"]), git_revision=str(f.attrs["git_revision"]),
            created=str(f.attrs["created"]),
        )


def _read_segment(name: str, g: h5py.Group) -> Segment:
    arms = {
        arm: GripperTrajectory(np.asarray(g[f"{arm}_gripper_tool_frame/hmat"], np.float64),
                               np.asarray(g[f"{arm}_gripper_joint"], np.float64))
        for arm in GRIPPERS
    }
    kind, _, _ = parse_segment_name(name)
    return Segment(
        name=name, task=str(g.attrs["task"]), step=int(g.attrs["step"]), demo=int(g.attrs["demo"]),
        kind=kind, seed=int(g.attrs["seed"]),
        cloud_n3=np.asarray(g["cloud_xyz"], np.float64), rope_nodes_k3=np.asarray(g["rope_nodes"], np.float64),
        rope_state_l13=np.asarray(g["rope_state"], np.float64),
        trajectory=BimanualTrajectory(l=arms["l"], r=arms["r"]),
    )
