"""What a trajectory-transfer expert looks at beside the rope (as the original lfd viewer showed it):
the chosen candidate's demonstration cloud, the current cloud, the demo cloud warped onto the current
rope, and the warped gripper paths.

The warp is recomputed here rather than stored: the registration of a demo cloud onto a step's cloud
is deterministic (``MDPParams.registration``, as ``core.benchmark.mdp.Transition`` runs it in the
simulation worker), so the paths drawn are the poses the simulation executed. It runs in the server
process through the registration kernel its library ranking has already loaded (one demo: one core),
~0.1 s, and is cached in memory per (execution, step, candidate, state digest): a resampled step never
reuses its old warp.

Index letters: n = demo cloud point, t = trajectory frame, g = gripper (0 = l, 1 = r).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from core.benchmark.mdp import MDPParams
from core.demos.library import Segment
from core.demos.trajectory import GRIPPERS
from core.registration.registrar import register
from core.registration.transfer import transfer_trajectory

LayerName = Literal["current_cloud", "demo_cloud", "warped_cloud", "warped_paths"]
LAYER_NAMES: tuple[LayerName, ...] = get_args(LayerName)
DEFAULT_VISIBLE: dict[LayerName, bool] = {"current_cloud": True, "demo_cloud": False, "warped_cloud": False,
                                          "warped_paths": True}


@dataclass(frozen=True, eq=False)
class CandidateLayers:
    """A candidate's demo cloud, where its warp puts it, and the warped tool-point paths."""

    segment: str
    demo_cloud_n3: np.ndarray
    warped_cloud_n3: np.ndarray
    paths_gt3: tuple[np.ndarray, np.ndarray]  # l, r tool points of the transferred trajectory


def candidate_layers(segment: Segment, scene_cloud_n3: np.ndarray, mdp: MDPParams) -> CandidateLayers:
    """Register ``segment``'s demo cloud onto the scene cloud and transfer its trajectory (core only)."""
    reg = register(segment.cloud_n3, np.asarray(scene_cloud_n3, np.float64), params=mdp.registration,
                   keep_corr=False)
    warped = transfer_trajectory(segment.trajectory, reg, params=mdp.transfer).trajectory
    paths = tuple(warped.gripper(name).positions_t3.copy() for name in GRIPPERS)
    return CandidateLayers(segment.name, np.asarray(segment.cloud_n3, np.float64),
                           np.asarray(reg.transform_points(segment.cloud_n3), np.float64),
                           (paths[0], paths[1]))


LayerKey = tuple[int, int, str, str]  # execution id, step index, segment, state digest


class LayerCache:
    """The most recent ``size`` candidates' layers; computed once per key, even when asked twice at once."""

    def __init__(self, size: int = 64) -> None:
        self.size = size
        self._items: OrderedDict[LayerKey, CandidateLayers] = OrderedDict()
        self._lock = threading.Lock()
        self._key_locks: dict[LayerKey, threading.Lock] = {}

    def get(self, key: LayerKey, compute: Callable[[], CandidateLayers]) -> CandidateLayers:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
            key_lock = self._key_locks.setdefault(key, threading.Lock())
        with key_lock:
            with self._lock:
                if key in self._items:
                    return self._items[key]
            try:
                layers = compute()
            except BaseException:
                with self._lock:
                    self._key_locks.pop(key, None)
                raise
            with self._lock:  # stored before its lock goes: a later caller finds it
                self._items[key] = layers
                while len(self._items) > self.size:
                    self._items.popitem(last=False)
                self._key_locks.pop(key, None)
        return layers

    def __contains__(self, key: LayerKey) -> bool:
        with self._lock:
            return key in self._items
