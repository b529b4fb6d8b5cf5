"""Drawing a rope state and a candidate replay into one viser scene (a ``client.scene``).

Index letters: k = rope node, n = cloud point, t = replay frame, g = gripper (0 = l, 1 = r).
Conversion at the viser boundary: viser quaternions are wxyz (``viser.transforms.SO3``).

The rope is a Catmull-Rom spline tube of the rope's real thickness (``2 * radius``, world units).
The expert's layers (``server.viewer.layers``) each have one drawing function here, all created with
the labeller's visibility: the current cloud (in ``draw_state``), the demo cloud, the warped demo
cloud and the warped gripper paths (tool points, in the grippers' colours). ``rope_camera`` frames
the rope for a client's camera.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from core.sim.params import TABLE, TableParams

ROPE_COLOR = (200, 90, 30)
CLOUD_COLOR = (30, 120, 220)
DEMO_CLOUD_COLOR = (150, 150, 150)
WARPED_CLOUD_COLOR = (230, 40, 40)
CLOUD_POINT_SIZE = 0.008
PATH_THICKNESS = 0.003
CAMERA_ELEVATION = float(np.deg2rad(55.0))  # looking down at the table from the robot's side (-y)
GRIPPER_COLORS = ((40, 170, 60), (170, 40, 160))
NODE_ROOT = "/knotlab"


def wxyz_from_matrix(rot_33: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(np.asarray(rot_33, np.float64)).wxyz


def draw_table(scene: viser.SceneApi, table: TableParams = TABLE) -> None:
    scene.add_box(f"{NODE_ROOT}/table", color=(225, 215, 195),
                  dimensions=(table.size_x, table.size_y, table.thickness),
                  position=(0.0, 0.0, table.top - table.thickness / 2), cast_shadow=False)


def draw_state(scene: viser.SceneApi, *, nodes_k3: np.ndarray, cloud_n3: np.ndarray | None, radius: float,
               label: str = "", cloud_visible: bool = True) -> dict[str, Any]:
    """The rope polyline as a spline of the rope's thickness, and the observed cloud as points."""
    handles: dict[str, Any] = {}
    handles["rope"] = scene.add_spline_catmull_rom(
        f"{NODE_ROOT}/rope", points=np.asarray(nodes_k3, np.float32), thickness=2 * radius,
        thickness_units="world", color=ROPE_COLOR)
    if cloud_n3 is not None and len(cloud_n3):
        handles["cloud"] = scene.add_point_cloud(
            f"{NODE_ROOT}/cloud", points=np.asarray(cloud_n3, np.float32), colors=CLOUD_COLOR,
            point_size=CLOUD_POINT_SIZE, point_shape="circle", visible=cloud_visible)
    return handles


def draw_demo_cloud(scene: viser.SceneApi, *, demo_cloud_n3: np.ndarray, visible: bool) -> Any:
    """The chosen candidate's demonstration cloud, where the demonstration saw its rope."""
    return scene.add_point_cloud(f"{NODE_ROOT}/demo_cloud", points=np.asarray(demo_cloud_n3, np.float32),
                                 colors=DEMO_CLOUD_COLOR, point_size=CLOUD_POINT_SIZE, point_shape="circle",
                                 visible=visible)


def draw_warped_cloud(scene: viser.SceneApi, *, warped_cloud_n3: np.ndarray, visible: bool) -> Any:
    """The demo cloud mapped through the TPS-RPM warp: it lies on the current rope if the warp is good."""
    return scene.add_point_cloud(f"{NODE_ROOT}/warped_cloud", points=np.asarray(warped_cloud_n3, np.float32),
                                 colors=WARPED_CLOUD_COLOR, point_size=CLOUD_POINT_SIZE, point_shape="diamond",
                                 visible=visible)


def draw_gripper_paths(scene: viser.SceneApi, *, paths_gt3: tuple[np.ndarray, np.ndarray],
                       visible: bool) -> list[Any]:
    """Each gripper's transferred tool-point path as a polyline in its colour (0 = l, 1 = r)."""
    out = []
    for g, path_t3 in enumerate(paths_gt3):
        path = np.asarray(path_t3, np.float32)
        segments_t23 = np.stack([path[:-1], path[1:]], axis=1) if len(path) > 1 else np.repeat(path[:, None], 2, 1)
        out.append(scene.add_line_segments(f"{NODE_ROOT}/path{g}", points=segments_t23, colors=GRIPPER_COLORS[g],
                                           thickness=PATH_THICKNESS, visible=visible))
    return out


def rope_camera(nodes_k3: np.ndarray, *, fov: float, aspect: float, radius: float = 0.0,
                margin: float = 1.15) -> tuple[np.ndarray, np.ndarray]:
    """Camera (position, look_at) that shows the whole rope as large as it fits, from the robot's side
    (-y) looking down at ``CAMERA_ELEVATION`` at the centre of the rope's bounding box. ``fov``: vertical
    field of view (rad); ``aspect``: width / height. The distance is the smallest at which every node
    projects inside both fields of view (a node at lateral offset x and depth offset z needs
    d >= |x| / tan(half fov) - z), times ``margin``."""
    nodes = np.asarray(nodes_k3, np.float64)
    look_at = 0.5 * (nodes.min(axis=0) + nodes.max(axis=0))
    back = np.array([0.0, -np.cos(CAMERA_ELEVATION), np.sin(CAMERA_ELEVATION)])  # look_at -> camera
    forward = -back
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel_k3 = nodes - look_at
    tan_y = np.tan(fov / 2)
    tan_x = tan_y * aspect
    need_k = np.maximum((np.abs(rel_k3 @ right) + radius) / tan_x, (np.abs(rel_k3 @ up) + radius) / tan_y)
    distance = max(margin * float(np.max(need_k - rel_k3 @ forward)), 0.2)
    return look_at + distance * back, look_at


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
