"""Feature maps phi(s, a) of the demonstration MDP and the structured margin (paper §V, docs/design.md §7).

Index letters: a = action (library segment, A of them), m = feature, k = landmark (K), g = gripper
(0 = "l", 1 = "r"), t = sampled trajectory frame, n = cloud point.

Features, concatenated in this order (``FeatureExtractor.feature_names`` names every column):

- ``bias[a]`` (A): one-hot of the action.
- ``cost`` (1) + ``cost[a]`` (A): the cheap TPS-RPM registration cost r(s, a) (dimensionless,
  unit-box coordinates, ``core.registration.registrar``) as a shared column and in the action's own column.
- ``component[c]`` (4, feature set ``bias_cost_components``): the four terms of that cost
  (``core.registration.registrar.COMPONENT_NAMES``: forward and backward fit, the two bending energies)
  as shared columns, so that a model can weigh a bad fit against a strong bend (a task-independent
  extension of the paper's features; issue 22).
- ``ee`` (1, feature sets ``*_ee``): over both grippers, the largest distance (metres) from the
  warped *first* closing position of the demo trajectory to the nearest point of the state's cloud;
  a gripper that never closes contributes 0. First closing, as docs/design.md §6/§7 and the paper ("at the
  first time the gripper closes"); the authors' code used the last one.
- ``replay`` (1, feature set ``bias_cost_replay``): the action's replay rate, the share of perturbed
  copies of its own start from which its transfer does its step, less the mean rate of its step's
  segments (``core.learning.replay_rates``): a reliability known for every action, where labels
  cover few.
- ``cross_start`` (1, feature set ``bias_cost_cross_start``): the same from perturbed copies of *other*
  demonstrations' starts of the step (cross-start rates): how well the action transfers, not how well it
  repeats itself.
- ``landmark[k]`` (K, feature sets ``*_landmarks``): ``exp(-r(s, l_k) / bandwidth)`` for the cheap
  registration cost of landmark cloud l_k onto the state's cloud, normalised to sum 1, identical for
  every action (it cancels in margins but not in Bellman and failure constraints across states).
- ``landmark[k|a]`` (A K, feature set ``bias_cost_action_landmarks``, after the shared landmarks): the
  same vector in action a's own block, zero elsewhere: a state-dependent action bias (issue 22;
  docs/design.md §7). Since the vector sums to 1, a block of equal weights is the plain bias, and
  the norm penalty keeps a block near that unless labels show the action is better or worse in
  some states than in others.

Per state everything comes from one ``BatchRegistrar.register_all`` call against the library
(costs, and the warps for the EE feature and the margins) plus, with landmarks, one
``BatchRegistrar.costs`` call against the K landmark clouds. Results are cached per cloud.

Structured margin (``margins``): m(s, a*, a') = mean over the two grippers of the mean distance
from a''s warped gripper positions to the nearest of a*'s warped gripper positions (metres; each
trajectory subsampled to at most ``MarginParams.max_points`` frames per gripper). m(s, a*, a*) = 0.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.spatial import cKDTree

from core.demos.library import DemoLibrary
from core.demos.trajectory import GRIPPERS
from core.registration.registrar import CHEAP, COMPONENT_NAMES, BatchRegistrar, Registration, RegistrationParams
from core.registration.transfer import closing_positions

FeatureSetName = Literal["bias_cost", "bias_cost_components", "bias_cost_ee", "bias_cost_landmarks",
                         "bias_cost_action_landmarks", "bias_cost_replay", "bias_cost_cross_start", "all"]
Block = Literal["components", "ee", "landmarks", "action_landmarks", "replay", "cross_start"]
RATE_BLOCKS: dict[str, Literal["own", "others"]] = {"replay": "own", "cross_start": "others"}  # block -> starts
FEATURE_SETS: dict[str, frozenset[Block]] = {  # name -> the blocks after bias and cost
    "bias_cost": frozenset(),
    "bias_cost_components": frozenset({"components"}),
    "bias_cost_ee": frozenset({"ee"}),
    "bias_cost_landmarks": frozenset({"landmarks"}),
    "bias_cost_action_landmarks": frozenset({"landmarks", "action_landmarks"}),
    "bias_cost_replay": frozenset({"replay"}),
    "bias_cost_cross_start": frozenset({"cross_start"}),
    "all": frozenset({"ee", "landmarks"}),
}


def check_feature_set(name: str) -> FeatureSetName:
    if name not in FEATURE_SETS:
        raise ValueError(f"unknown feature set {name!r}; known: {sorted(FEATURE_SETS)}")
    return name  # type: ignore[return-value]


def uses_landmarks(feature_set: str) -> bool:
    return "landmarks" in FEATURE_SETS[check_feature_set(feature_set)]


def replay_rate_starts(feature_set: str) -> Literal["own", "others"] | None:
    """Which replay rates the feature set's rate column holds (``core.learning.replay_rates``); None: none."""
    blocks = FEATURE_SETS[check_feature_set(feature_set)]
    return next((starts for block, starts in RATE_BLOCKS.items() if block in blocks), None)


def cloud_key(cloud_n3: np.ndarray) -> str:
    """A hash of a cloud's exact float64 bytes (cache key)."""
    arr = np.ascontiguousarray(np.asarray(cloud_n3, dtype=np.float64))
    return hashlib.sha1(arr.tobytes() + str(arr.shape).encode()).hexdigest()


# ----------------------------------------------------------------------------------------------
# Landmarks


@dataclass(frozen=True, eq=False)
class Landmarks:
    """K landmark clouds (each (n_k, 3)) and the RBF bandwidth applied to registration costs."""

    clouds: tuple[np.ndarray, ...]
    bandwidth: float
    source: tuple[str, ...] = ()  # where each came from, e.g. "run3-step1", "failure2"

    def __post_init__(self) -> None:
        clouds = tuple(np.asarray(c, dtype=np.float64) for c in self.clouds)
        if not clouds:
            raise ValueError("Landmarks needs at least one cloud")
        for c in clouds:
            if c.ndim != 2 or c.shape[1] != 3:
                raise ValueError(f"landmark clouds must have shape (n, 3), got {c.shape}")
        if not (np.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ValueError(f"bandwidth must be finite and > 0, got {self.bandwidth}")
        object.__setattr__(self, "clouds", clouds)
        object.__setattr__(self, "source", tuple(self.source))

    def __len__(self) -> int:
        return len(self.clouds)

    def to_dict(self) -> dict[str, Any]:
        return {"bandwidth": self.bandwidth, "source": list(self.source),
                "clouds": [c.tolist() for c in self.clouds]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Landmarks:
        return cls(tuple(np.array(c, dtype=np.float64) for c in d["clouds"]), float(d["bandwidth"]),
                   tuple(d.get("source", ())))


def sample_landmarks(
    clouds: Sequence[np.ndarray],
    *,
    k: int = 70,
    seed: int = 0,
    source: Sequence[str] | None = None,
    registration: RegistrationParams = CHEAP,
    bandwidth: float | None = None,
) -> Landmarks:
    """``k`` clouds drawn without replacement (seeded) from ``clouds`` (labelled and failure states).

    ``bandwidth`` None: the median cheap registration cost between distinct landmarks, so that the
    RBF neither saturates nor collapses to one landmark (the paper does not give its bandwidth).
    """
    if not clouds:
        raise ValueError("sample_landmarks needs at least one cloud")
    rng = np.random.default_rng(seed)
    n = min(k, len(clouds))
    chosen = np.sort(rng.choice(len(clouds), size=n, replace=False))
    picked = [np.asarray(clouds[i], dtype=np.float64) for i in chosen]
    names = tuple(source[i] for i in chosen) if source is not None else tuple(str(int(i)) for i in chosen)
    if bandwidth is None:
        if n < 2:
            bandwidth = 1.0
        else:
            registrar = BatchRegistrar(picked, params=registration)
            off_diag = []
            for j, c in enumerate(picked):
                cost_k = registrar.costs(c)
                off_diag.extend(np.delete(cost_k, j).tolist())
            bandwidth = float(np.median(off_diag))
            if not bandwidth > 0:
                bandwidth = 1.0
    return Landmarks(tuple(picked), float(bandwidth), names)


# ----------------------------------------------------------------------------------------------
# Per-state analysis


@dataclass(frozen=True)
class MarginParams:
    max_points: int = 40  # frames sampled per gripper trajectory


@dataclass(frozen=True, eq=False)
class StateAnalysis:
    """What the features and margins of one state need, from one batch registration.

    ``cost_a`` (A,) cheap registration costs; ``components_a4`` (A, 4) their components
    (``core.registration.registrar.COMPONENT_NAMES``); ``closing_ag3`` (A, 2, 3) warped first closing positions
    (NaN where a gripper never closes); ``ee_a`` (A,) the EE feature; ``landmark_k`` (K,) or None.
    """

    cost_a: np.ndarray
    components_a4: np.ndarray
    closing_ag3: np.ndarray
    ee_a: np.ndarray
    landmark_k: np.ndarray | None
    registrations: tuple[Registration, ...]


class FeatureExtractor:
    """phi(s, a) for all actions of ``library`` from a state's cloud; see the module docstring.

    ``feature_set``: one of ``FEATURE_SETS``; landmark sets need ``landmarks``, the replay and cross-start
    sets the actions' ``replay_rate_a`` (A,) of that kind (``core.learning.replay_rates``). ``cache_size``:
    states whose analysis is kept (LRU). ``parallel``: numba threads in the batch registration.
    """

    def __init__(
        self,
        library: DemoLibrary,
        feature_set: str,
        *,
        landmarks: Landmarks | None = None,
        replay_rate_a: Sequence[float] | np.ndarray | None = None,
        registration: RegistrationParams = CHEAP,
        margin: MarginParams = MarginParams(),  # noqa: B008 (frozen)
        cache_size: int = 512,
        parallel: bool = True,
    ) -> None:
        self.library = library
        self.feature_set = check_feature_set(feature_set)
        blocks = FEATURE_SETS[self.feature_set]
        self.use_components, self.use_ee = "components" in blocks, "ee" in blocks
        self.use_action_landmarks = "action_landmarks" in blocks
        if "landmarks" in blocks and landmarks is None:
            raise ValueError(f"feature set {feature_set!r} needs landmarks (see sample_landmarks)")
        self.landmarks = landmarks if "landmarks" in blocks else None
        self.replay_rate_a = None
        self.rate_block = next((block for block in RATE_BLOCKS if block in blocks), None)
        if self.rate_block is not None:
            if replay_rate_a is None:
                raise ValueError(f"feature set {feature_set!r} needs replay rates (core.learning.replay_rates)")
            self.replay_rate_a = np.asarray(replay_rate_a, dtype=np.float64)
            if self.replay_rate_a.shape != (len(library),) or not np.all(np.isfinite(self.replay_rate_a)):
                raise ValueError(f"replay rates must be {len(library)} finite numbers, one per action")
        self.registration = registration
        self.margin_params = margin
        self._registrar = BatchRegistrar(library.clouds, params=registration, parallel=parallel)
        self._landmark_registrar = (
            BatchRegistrar(list(self.landmarks.clouds), params=registration, parallel=parallel)
            if self.landmarks is not None else None
        )
        n_actions = len(library)
        # Demo-side quantities, once per library.
        self._closing_ag3 = np.full((n_actions, 2, 3), np.nan)
        self._traj_points: list[list[np.ndarray]] = []
        for a, seg in enumerate(library.segments):
            for g, pos in enumerate(closing_positions(seg.trajectory, which="first").values()):
                if pos is not None:
                    self._closing_ag3[a, g] = pos
            per_gripper = []
            for name in GRIPPERS:
                pos_t3 = seg.trajectory.gripper(name).positions_t3
                idx = np.unique(np.linspace(0, len(pos_t3) - 1, min(margin.max_points, len(pos_t3))).astype(int))
                per_gripper.append(np.asarray(pos_t3[idx], dtype=np.float64))
            self._traj_points.append(per_gripper)
        self._cache: OrderedDict[str, StateAnalysis] = OrderedDict()
        self._cache_size = cache_size
        self.feature_names = self._names()

    # -- layout

    def _names(self) -> tuple[str, ...]:
        names = [f"bias[{n}]" for n in self.library.names]
        names.append("cost")
        names.extend(f"cost[{n}]" for n in self.library.names)
        if self.use_components:
            names.extend(f"component[{c}]" for c in COMPONENT_NAMES)
        if self.use_ee:
            names.append("ee")
        if self.rate_block is not None:
            names.append(self.rate_block)
        if self.landmarks is not None:
            names.extend(f"landmark[{k}]" for k in range(len(self.landmarks)))
            if self.use_action_landmarks:
                names.extend(f"landmark[{k}|{n}]" for n in self.library.names for k in range(len(self.landmarks)))
        return tuple(names)

    @property
    def n_actions(self) -> int:
        return len(self.library)

    @property
    def n_features(self) -> int:
        return len(self.feature_names)

    def spec(self) -> dict[str, Any]:
        """JSON-able description from which ``from_spec`` rebuilds this extractor (with the library)."""
        return {"feature_set": self.feature_set, "library_task": self.library.task,
                "library_names": list(self.library.names),
                "landmarks": None if self.landmarks is None else self.landmarks.to_dict(),
                "replay_rates": None if self.replay_rate_a is None else self.replay_rate_a.tolist()}

    @classmethod
    def from_spec(cls, library: DemoLibrary, spec: dict[str, Any], *, parallel: bool = True) -> FeatureExtractor:
        names = spec.get("library_names")
        if names is not None and list(names) != list(library.names):
            raise ValueError("the model was trained on a different library (segment names differ)")
        lm = spec.get("landmarks")
        return cls(library, spec["feature_set"], landmarks=None if lm is None else Landmarks.from_dict(lm),
                   replay_rate_a=spec.get("replay_rates"), parallel=parallel)

    # -- per state

    def analyze(self, cloud_n3: np.ndarray) -> StateAnalysis:
        """The cached per-state registration results for ``cloud_n3`` (n, 3)."""
        key = cloud_key(cloud_n3)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        cloud = np.asarray(cloud_n3, dtype=np.float64)
        regs = tuple(self._registrar.register_all(cloud, keep_corr=False))
        cost_a = np.array([r.cost for r in regs])
        comp_a4 = np.array([r.components.as_array() for r in regs])
        closing = np.full_like(self._closing_ag3, np.nan)
        tree = cKDTree(cloud)
        ee_a = np.zeros(len(regs))
        for a, reg in enumerate(regs):
            has = ~np.isnan(self._closing_ag3[a, :, 0])
            if has.any():
                warped = reg.transform_points(self._closing_ag3[a, has])
                closing[a, has] = warped
                ee_a[a] = float(tree.query(warped)[0].max())
        landmark_k = None
        if self._landmark_registrar is not None and self.landmarks is not None:
            lc = self._landmark_registrar.costs(cloud)
            # Shift by the minimum before exponentiating: the normalised vector is unchanged and
            # cannot underflow to all zeros.
            w = np.exp(-(lc - lc.min()) / self.landmarks.bandwidth)
            landmark_k = w / w.sum()
        out = StateAnalysis(cost_a, comp_a4, closing, ee_a, landmark_k, regs)
        self._cache[key] = out
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return out

    def costs(self, cloud_n3: np.ndarray) -> np.ndarray:
        """Cheap registration costs (A,) of every action at this state."""
        return self.analyze(cloud_n3).cost_a

    def state_features(self, cloud_n3: np.ndarray) -> np.ndarray:
        """phi_am (A, M) for every action at the state observed as ``cloud_n3`` (n, 3)."""
        an = self.analyze(cloud_n3)
        n_a = self.n_actions
        blocks = [np.eye(n_a), an.cost_a[:, None], np.diag(an.cost_a)]
        if self.use_components:
            blocks.append(an.components_a4)
        if self.use_ee:
            blocks.append(an.ee_a[:, None])
        if self.replay_rate_a is not None:
            blocks.append(self.replay_rate_a[:, None])
        if an.landmark_k is not None:
            blocks.append(np.broadcast_to(an.landmark_k, (n_a, len(an.landmark_k))))
            if self.use_action_landmarks:
                blocks.append(np.kron(np.eye(n_a), an.landmark_k[None, :]))
        phi_am = np.concatenate(blocks, axis=1)
        if phi_am.shape != (n_a, self.n_features):
            raise AssertionError(f"feature layout mismatch: {phi_am.shape} vs ({n_a}, {self.n_features})")
        return phi_am

    def margins(self, cloud_n3: np.ndarray, a_star: int) -> np.ndarray:
        """m(s, a*, a') for every a' (A,), metres; 0 at a*."""
        if not 0 <= a_star < self.n_actions:
            raise ValueError(f"a_star = {a_star} out of range for {self.n_actions} actions")
        regs = self.analyze(cloud_n3).registrations
        warped = [[regs[a].transform_points(p) for p in self._traj_points[a]] for a in range(self.n_actions)]
        trees = [cKDTree(p) for p in warped[a_star]]
        margin_a = np.zeros(self.n_actions)
        for a in range(self.n_actions):
            if a == a_star:
                continue
            margin_a[a] = float(np.mean([trees[g].query(warped[a][g])[0].mean() for g in range(2)]))
        return margin_a


__all__ = ["FEATURE_SETS", "FeatureExtractor", "FeatureSetName", "Landmarks", "MarginParams", "StateAnalysis",
           "check_feature_set", "cloud_key", "replay_rate_starts", "sample_landmarks", "uses_landmarks"]
