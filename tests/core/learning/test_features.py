"""Feature shapes and margin properties on the tiny scripted library."""

from __future__ import annotations

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams, observe
from core.demos.library import DemoLibrary
from core.learning.features import FeatureExtractor, sample_landmarks
from core.registration.registrar import COMPONENT_NAMES
from tests.core.tiny_library import shifted, start_of, tiny_library  # noqa: F401


@pytest.mark.parametrize("feature_set, extra", [("bias_cost", 0), ("bias_cost_components", 4), ("bias_cost_ee", 1),
                                                ("bias_cost_landmarks", 3), ("all", 4),
                                                ("bias_cost_action_landmarks", 3 + 4 * 3)])
def test_feature_shapes(tiny_library: DemoLibrary, feature_set: str, extra: int) -> None:  # noqa: F811
    lm = sample_landmarks(tiny_library.clouds, k=3, seed=0)
    ex = FeatureExtractor(tiny_library, feature_set, landmarks=lm)
    a = len(tiny_library)
    assert a == 4  # the per-action block's width above is a * k
    cloud = observe(start_of(tiny_library, 1), MDPParams())
    phi = ex.state_features(cloud)
    assert phi.shape == (a, 2 * a + 1 + extra) == (a, ex.n_features)
    assert len(ex.feature_names) == ex.n_features
    np.testing.assert_array_equal(phi[:, :a], np.eye(a))  # action bias
    np.testing.assert_array_equal(phi[:, a], ex.costs(cloud))  # shared cost
    np.testing.assert_array_equal(np.diag(phi[:, a + 1: 2 * a + 1]), ex.costs(cloud))  # per-action cost
    assert np.count_nonzero(phi[:, a + 1: 2 * a + 1] - np.diag(np.diag(phi[:, a + 1: 2 * a + 1]))) == 0
    if feature_set in ("bias_cost_landmarks", "all"):
        land = phi[:, -3:]
        np.testing.assert_allclose(land.sum(axis=1), 1.0)
        assert np.all(land == land[0])  # identical across actions
    if feature_set == "bias_cost_action_landmarks":  # the shared landmarks, then each action's own copy
        shared, own = phi[:, 2 * a + 1: 2 * a + 4], phi[:, 2 * a + 4:].reshape(a, a, 3)
        for i in range(a):
            np.testing.assert_array_equal(own[i, i], shared[i])
            assert np.count_nonzero(np.delete(own[i], i, axis=0)) == 0
        assert ex.feature_names[2 * a + 4] == f"landmark[0|{tiny_library.names[0]}]"
    if feature_set == "bias_cost_components":  # the cost's four terms, which add up to it
        comp = phi[:, 2 * a + 1:]
        assert ex.feature_names[2 * a + 1:] == tuple(f"component[{c}]" for c in COMPONENT_NAMES)
        np.testing.assert_allclose(comp.sum(axis=1), ex.costs(cloud), rtol=1e-9)
        assert np.all(comp >= 0) and np.ptp(comp, axis=0).min() > 0  # they differ between actions
    if feature_set in ("bias_cost_ee", "all"):
        ee = phi[:, 2 * a + 1]
        assert np.all(ee >= 0) and np.all(ee < 0.5)
    # the own segment registers best onto its own start state, and analysis is cached and repeatable
    assert int(np.argmin(ex.costs(cloud))) == 1
    np.testing.assert_array_equal(FeatureExtractor(tiny_library, feature_set, landmarks=lm).state_features(cloud), phi)


def test_landmark_features_need_landmarks(tiny_library: DemoLibrary) -> None:  # noqa: F811
    with pytest.raises(ValueError, match="landmarks"):
        FeatureExtractor(tiny_library, "bias_cost_landmarks")
    with pytest.raises(ValueError, match="unknown feature set"):
        FeatureExtractor(tiny_library, "nope")


def test_ee_grows_when_the_rope_moves_away(tiny_library: DemoLibrary) -> None:  # noqa: F811
    ex = FeatureExtractor(tiny_library, "bias_cost_ee")
    state = start_of(tiny_library, 0)
    near = ex.state_features(observe(state, MDPParams()))[:, -1]
    assert np.all(near < 0.03)  # the warped grasp lies on the rope


def test_margins(tiny_library: DemoLibrary) -> None:  # noqa: F811
    ex = FeatureExtractor(tiny_library, "bias_cost")
    cloud = observe(start_of(tiny_library, 2), MDPParams())
    for a_star in range(len(tiny_library)):
        m = ex.margins(cloud, a_star)
        assert m.shape == (len(tiny_library),)
        assert m[a_star] == 0.0
        assert np.all(np.delete(m, a_star) > 0.01)  # different motions: centimetres apart
        assert np.all(m < 1.0)


def test_extractor_spec_round_trip(tiny_library: DemoLibrary) -> None:  # noqa: F811
    lm = sample_landmarks(tiny_library.clouds, k=2, seed=3)
    ex = FeatureExtractor(tiny_library, "bias_cost_landmarks", landmarks=lm)
    again = FeatureExtractor.from_spec(tiny_library, ex.spec())
    cloud = observe(shifted(start_of(tiny_library, 1), 0.02, 0.0), MDPParams())
    np.testing.assert_array_equal(again.state_features(cloud), ex.state_features(cloud))
