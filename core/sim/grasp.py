"""Which capsules a closing gripper takes: the ones between its fingers (pure numpy).

Index letters: l = capsule.
"""

from __future__ import annotations

import numpy as np

from core.sim.geometry import quat_to_matrix
from core.sim.params import GripperParams


def capsules_in_grasp_region(pos_l3: np.ndarray, quat_l4: np.ndarray, link_length: float, hmat_44: np.ndarray,
                             gap: float, params: GripperParams) -> list[int]:
    """Capsules whose centre or one of whose end points lies between the fingers (pure numpy)."""
    axis_l3 = quat_to_matrix(quat_l4)[:, :, 2]
    pts = np.stack([pos_l3, pos_l3 - 0.5 * link_length * axis_l3, pos_l3 + 0.5 * link_length * axis_l3], axis=1)
    inv = np.linalg.inv(np.asarray(hmat_44, float))
    local = pts @ inv[:3, :3].T + inv[:3, 3]
    half_gap = 0.5 * max(gap, params.min_gap)
    inside = (
        (np.abs(local[..., 0]) <= params.finger_half_width)
        & (np.abs(local[..., 1]) <= half_gap)
        & (local[..., 2] >= -params.finger_length)
        & (local[..., 2] <= params.tip_margin)
    )
    return [int(i) for i in np.flatnonzero(np.any(inside, axis=1))]
