"""PyBullet rope world (``core.sim.world``, the only module importing pybullet) and its pure-numpy
parts: parameters, state, geometry, point clouds, gripper motions, grasping (``grasp``), what an
execution records (``recorder``) and its results (``result``); the pull test
of a knot (``core.sim.pull``) and the strand pass-through check (``core.sim.passthrough``).

Import ``RopeWorld`` from ``core.sim.world``; everything else here is importable without pybullet.
"""

from core.sim.params import (
    DEFAULT_GRIPPER,
    DEFAULT_SIM,
    FIGURE_EIGHT_ROPE,
    OVERHAND_ROPE,
    TABLE,
    GripperParams,
    RopeParams,
    SimParams,
    TableParams,
)
from core.sim.pull import DEFAULT_PULL, PullParams, PullVerdict, pull_test
from core.sim.result import Diagnostics, ExecutionResult, GraspEvent, SlipEvent
from core.sim.state import RopeState, state_from_nodes, straight_nodes

__all__ = [
    "DEFAULT_GRIPPER",
    "DEFAULT_PULL",
    "DEFAULT_SIM",
    "FIGURE_EIGHT_ROPE",
    "OVERHAND_ROPE",
    "TABLE",
    "Diagnostics",
    "ExecutionResult",
    "GraspEvent",
    "GripperParams",
    "PullParams",
    "PullVerdict",
    "RopeParams",
    "RopeState",
    "SimParams",
    "SlipEvent",
    "TableParams",
    "state_from_nodes",
    "pull_test",
    "straight_nodes",
]
