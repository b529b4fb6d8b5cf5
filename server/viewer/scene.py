"""Drawing a rope state and a candidate replay into one viser scene (a ``client.scene``).

Index letters: k = rope node, n = cloud point, t = replay frame, g = gripper (0 = l, 1 = r).
Conversion at the viser boundary: viser quaternions are wxyz (``viser.transforms.SO3``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from core.sim.params import TABLE, TableParams

ROPE_COLOR = (200, 90, 30)
CLOUD_COLOR = (30, 120, 220)
GRIPPER_COLORS = ((40, 170, 60), (170, 40, 160))
NODE_ROOT = "/knotlab"


def wxyz_from_matrix(rot_33: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(np.asarray(rot_33, np.float64)).wxyz


def draw_table(scene: viser.SceneApi, table: TableParams = TABLE) -> None:
    scene.add_box(f"{NODE_ROOT}/table", color=(225, 215, 195),
                  dimensions=(table.size_x, table.size_y, table.thickness),
                  position=(0.0, 0.0, table.top - table.thickness / 2), cast_shadow=False)


def draw_state(scene: viser.SceneApi, *, nodes_k3: np.ndarray, cloud_n3: np.ndarray | None, radius: float,
               label: str = "") -> dict[str, Any]:
    """The rope polyline as a spline of the rope's thickness, and the observed cloud as points."""
    handles: dict[str, Any] = {}
    handles["rope"] = scene.add_spline_catmull_rom(
        f"{NODE_ROOT}/rope", points=np.asarray(nodes_k3, np.float32), thickness=2 * radius,
        thickness_units="world", color=ROPE_COLOR)
    if cloud_n3 is not None and len(cloud_n3):
        handles["cloud"] = scene.add_point_cloud(
            f"{NODE_ROOT}/cloud", points=np.asarray(cloud_n3, np.float32), colors=CLOUD_COLOR,
            point_size=0.008, point_shape="circle")
    return handles


def draw_grippers(scene: viser.SceneApi, *, hmats_g44: np.ndarray, opening_g: np.ndarray) -> list[dict[str, Any]]:
    """Each gripper as a tool frame with two finger boxes placed at +-opening/2 along its y axis."""
    out = []
    for g in range(2):
        frame = scene.add_frame(f"{NODE_ROOT}/gripper{g}", axes_length=0.05, axes_radius=0.003)
        fingers = [scene.add_box(f"{NODE_ROOT}/gripper{g}/finger{side}", color=GRIPPER_COLORS[g],
                                 dimensions=(0.01, 0.004, 0.03), position=(0.0, 0.0, 0.015))
                   for side in (0, 1)]
        out.append({"frame": frame, "fingers": fingers})
    set_grippers(out, hmats_g44=hmats_g44, opening_g=opening_g)
    return out


def set_grippers(handles: list[dict[str, Any]], *, hmats_g44: np.ndarray, opening_g: np.ndarray) -> None:
    for g, handle in enumerate(handles):
        hmat = np.asarray(hmats_g44[g], np.float64)
        u, _, vt = np.linalg.svd(hmat[:3, :3])  # interpolated frames: back to a rotation
        handle["frame"].position = hmat[:3, 3]
        handle["frame"].wxyz = wxyz_from_matrix(u @ vt)
        half = max(float(opening_g[g]), 0.0) / 2 + 0.002
        for side, finger in enumerate(handle["fingers"]):
            finger.position = (0.0, half if side == 0 else -half, 0.015)


def interpolate(times_t: np.ndarray, values_t: np.ndarray, t: float) -> np.ndarray:
    """Linear interpolation of per-frame arrays at time ``t`` (clamped)."""
    if t <= times_t[0]:
        return values_t[0]
    if t >= times_t[-1]:
        return values_t[-1]
    i = int(np.searchsorted(times_t, t)) - 1
    w = (t - times_t[i]) / max(times_t[i + 1] - times_t[i], 1e-9)
    return (1 - w) * values_t[i] + w * values_t[i + 1]
