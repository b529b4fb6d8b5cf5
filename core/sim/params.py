"""Parameters of the rope world: rope, simulation, grippers, table (all frozen dataclasses).

Units: metres, kilograms, seconds, newtons. Index letters used elsewhere in ``core.sim``: l = capsule
(link), n = rope node (l + 1 of them), f = recorded frame, t = trajectory frame.

Choices (measured on the shared 2-core machine with pybullet 3.2.7; benchmarks/sim_speed.py and the
report of the rope-world issue have the figures):

* Capsules are separate *multibody bases* (``createMultiBody`` without maximal coordinates). Only
  multibody constraints honour ``maxForce``: for rigid bodies (``useMaximalCoordinates=True``)
  pybullet 3.2.7 ignores ``changeConstraint(maxForce=...)`` (the line is commented out in
  PhysicsServerCommandProcessor), so the force-limited ``JOINT_FIXED`` that gives bending and twist
  resistance would be a rigid weld there, and grasps could not be force-limited either.
* Bending is *plastic* by default: every trajectory frame the bending constraints adopt the current
  bend as their rest pose, so within a frame a joint resists a change of bend with up to
  ``bend_max_force`` N*m and keeps no memory of being straight. With a rest shape that is always
  straight (``bend_model="elastic"``), loops laid on the table spring open unless the torque is so
  small that ropes fold at single joints; real ropes keep their loops. 1.5 mN*m lets about 6 cm of
  rope stick out horizontally before it droops (sqrt(2 M / weight per metre)).
* A rope on a table rolls sideways by itself without rolling friction (solver asymmetry; ~7 cm/s
  measured), hence ``rolling_friction``.
* Joint stretch under tension is a convergence problem of projected Gauss-Seidel on a long chain (it
  does not depend on mass: the gap scales with tension / rope weight); a joint ERP of 0.8 instead of
  0.2 removes most of it for free, extra joint sweeps (``numNonContactInnerIterations``) help more.
  Penetration between strands pulled into each other needs contact iterations, which are the
  expensive part, so ``SimParams`` uses few iterations in general and many only in *contact mode*:
  while a gripper holds the rope and the rope touches itself or is pulled hard. The grasp force is
  limited (``GripperParams.max_force``): a rope pulled harder slips out of the gripper instead of
  being stretched or drawn through itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from core.demos.trajectory import FRAME_DT

BendModel = Literal["elastic", "plastic"]
ForceModel = Literal["shared", "per_link"]


@dataclass(frozen=True)
class RopeParams:
    """A rope of ``n_links`` capsules, each a cylinder of ``link_length`` with hemispherical caps.

    Neighbouring capsules share their end points (the caps overlap there) and do not collide with each
    other; every other pair does. ``bend_max_force`` is the ``maxForce`` of the per-joint
    ``JOINT_FIXED`` constraint that resists bending and twist: with ``bend_model="plastic"`` it holds
    the bend the rope had at the start of the current trajectory frame (so a bend that yields stays),
    with ``"elastic"`` it pulls towards straight; either way with a torque of at most about
    ``bend_max_force`` N*m. ``friction`` and ``rolling_friction`` are per body; Bullet multiplies the
    two bodies' friction coefficients (rope-rope 0.64 and rope-table 0.64 with the defaults).
    """

    n_links: int = 70
    link_length: float = 0.02
    radius: float = 0.005
    mass: float = 0.1  # total, kg
    friction: float = 0.8  # lateral friction coefficient (Bullet multiplies the two bodies' values)
    rolling_friction: float = 0.001  # m; without it a straight rope rolls sideways by itself
    linear_damping: float = 0.5
    angular_damping: float = 0.5
    bend_max_force: float = 0.0015  # N*m
    bend_model: BendModel = "plastic"
    joint_max_force: float = 500.0  # point-to-point joints: effectively unlimited

    def __post_init__(self) -> None:
        if self.n_links < 2:
            raise ValueError(f"a rope needs at least 2 links, got {self.n_links}")
        for name in ("link_length", "radius", "mass", "joint_max_force"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.radius >= self.link_length:
            raise ValueError("radius must be smaller than link_length (neighbours would overlap whole)")
        if self.bend_max_force < 0 or self.friction < 0:
            raise ValueError("bend_max_force and friction must be non-negative")

    @property
    def length(self) -> float:
        return self.n_links * self.link_length

    @property
    def n_nodes(self) -> int:
        return self.n_links + 1

    @property
    def link_mass(self) -> float:
        return self.mass / self.n_links


@dataclass(frozen=True)
class SimParams:
    """Time stepping and solver settings.

    ``substeps`` physics steps of ``dt`` make one trajectory frame (``FRAME_DT``). Settling steps until
    no node moved more than ``settle_tolerance`` over ``settle_window`` steps, at most
    ``settle_max_steps`` steps.
    """

    dt: float = 1.0 / 240.0
    solver_iterations: int = 6
    joint_inner_iterations: int = 2  # Gauss-Seidel sweeps over joints per solver iteration
    # "contact mode": while a gripper holds the rope and the rope touches itself (axes closer than
    # 2 r + contact_mode_margin) or a held capsule lags more than contact_mode_lag behind its gripper
    contact_solver_iterations: int = 15
    contact_joint_inner_iterations: int = 1
    contact_mode_margin: float = 0.003
    contact_mode_lag: float = 0.003
    joint_erp: float = 0.8
    contact_erp: float = 0.2
    cone_friction: bool = True  # Bullet's cone friction model (False: cheaper pyramid approximation)
    contact_breaking_threshold: float = 0.005
    gravity: float = 9.81
    settle_tolerance: float = 0.001
    settle_window: int = 10
    settle_max_steps: int = 480

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        ratio = FRAME_DT / self.dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"FRAME_DT / dt must be a positive integer, got {ratio}")
        if min(self.solver_iterations, self.joint_inner_iterations, self.contact_solver_iterations,
               self.contact_joint_inner_iterations) < 1:
            raise ValueError("solver iteration counts must be >= 1")
        if self.settle_window < 1 or self.settle_max_steps < 0:
            raise ValueError("settle_window must be >= 1 and settle_max_steps >= 0")

    @property
    def substeps(self) -> int:
        """Physics steps per trajectory frame."""
        return int(round(FRAME_DT / self.dt))


@dataclass(frozen=True)
class GripperParams:
    """Grasp geometry in the tool frame (see ``core.demos.trajectory``) and grasp strength.

    The region between the fingers is the box ``|x| <= finger_half_width``, ``|y| <= gap / 2`` and
    ``-finger_length <= z <= tip_margin``, where ``gap`` is the opening just before closing (at least
    ``min_gap``): fingertips are at z = 0 and the fingers reach back towards the palm (-z);
    ``tip_margin`` accepts rope just beyond the fingertips. Grasped capsules are held by a
    ``JOINT_FIXED`` constraint of at most ``max_force`` each, so a rope pulled harder than that lags
    behind the gripper; beyond ``slip_distance`` it slips out (reported), instead of the solver
    stretching the rope or pulling one strand through another. ``force_model`` says how ``max_force``
    is spread over the capsules a gripper holds: ``"shared"``, equally (its total, however many);
    ``"per_link"``, each held capsule gets a clean two-link grasp's share, ``max_force / 2``. With the
    shared model a gripper that closes on four links of a curled end holds each by a quarter of its
    force, and they slip out one after the other where two links would have held
    (docs/results/figure_eight/generator4/README.md).
    """

    finger_half_width: float = 0.012
    finger_length: float = 0.03
    tip_margin: float = 0.01
    min_gap: float = 0.02
    max_force: float = 0.6  # N, tuned for the overhand rope (weight 1 N)
    slip_distance: float = 0.02
    force_model: ForceModel = "shared"

    def __post_init__(self) -> None:
        for name in ("finger_half_width", "finger_length", "min_gap", "max_force", "slip_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.force_model not in ("shared", "per_link"):
            raise ValueError(f"force_model must be 'shared' or 'per_link', got {self.force_model!r}")

    def capsule_force(self, n_held: int) -> float:
        """The force limit of each of the ``n_held`` capsules one grasp holds."""
        if self.force_model == "per_link":
            return 0.5 * self.max_force
        return self.max_force / max(n_held, 1)


@dataclass(frozen=True)
class TableParams:
    """Static box table, top surface at z = ``top``, centred at the origin in x and y."""

    size_x: float = 1.8
    size_y: float = 1.2
    thickness: float = 0.05
    top: float = 0.0
    friction: float = 0.8

    @property
    def half_extents(self) -> tuple[float, float, float]:
        return (0.5 * self.size_x, 0.5 * self.size_y, 0.5 * self.thickness)

    def contains_xy(self, x: float, y: float) -> bool:
        return abs(x) <= 0.5 * self.size_x and abs(y) <= 0.5 * self.size_y


# The overhand rope follows the original system (~70 capsules of 2 cm, radius 5 mm): 2 cm links keep
# an overhand knot's loop (circumference ~ 10 cm) round enough; 1.4 m leaves about 20 cm of table on
# either side of a straight rope.
OVERHAND_ROPE = RopeParams()
# The figure-eight rope is thicker (radius 8 mm as in the original) and longer (80 links, 1.6 m): a
# figure-eight needs ~30 links after its first crossing. It is as light as the overhand rope so that
# the default grasp force can drag the half of it the scripted teacher moves at once.
FIGURE_EIGHT_ROPE = RopeParams(n_links=80, radius=0.008, mass=0.1, bend_max_force=0.002)
DEFAULT_SIM = SimParams()
DEFAULT_GRIPPER = GripperParams()
# The figure-eight's candidate grip (issue 17): per link, so a curled end held by 3-4 links does not slip
# out link by link while it is threaded. Built into a library with ``knotlab library build --gripper
# per_link``; the shipped figure-eight data are still of the shared grip.
FIGURE_EIGHT_GRIPPER = GripperParams(force_model="per_link")
GRIPPERS_BY_NAME: dict[str, GripperParams] = {"shared": DEFAULT_GRIPPER, "per_link": FIGURE_EIGHT_GRIPPER}
TABLE = TableParams()
