"""The same state and the same trajectory give bit-identical rope nodes in two fresh processes."""

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]

SCRIPT = r"""
import sys
import numpy as np
from core.sim.motions import MotionPlan, park, pick_and_place, top_down
from core.sim.params import OVERHAND_ROPE
from core.sim.state import straight_nodes
from core.sim.world import RopeWorld

rng = np.random.default_rng(5)
nodes = straight_nodes(n_links=70, link_length=0.02, radius=0.005)
nodes[:, 1] += 0.05 * np.sin(np.linspace(0, 3 * np.pi, len(nodes))) + rng.normal(0, 1e-3, len(nodes))
with RopeWorld.from_nodes(OVERHAND_ROPE, nodes) as w:
    w.settle()
    start = w.state()
    n = w.nodes()
    plan = MotionPlan(park("l"), top_down(n[55] + [0, 0, 0.05]))
    plan.move("r", pick_and_place(n[55], n[55] + [-0.15, -0.25, 0.0], pick_yaw=0.3, place_yaw=1.5))
    plan.move("l", pick_and_place(n[10], n[30] + [0.0, 0.1, 0.0], pick_yaw=0.0, lift=0.05))
    res = w.execute(plan.trajectory(), record_every=7)
    w.settle()
    np.savez(sys.argv[1], start=start.to_array(), frames=res.nodes_fn3, final=w.state().to_array())
"""


def _run(out: Path) -> dict[str, np.ndarray]:
    subprocess.run([sys.executable, "-c", SCRIPT, str(out)], cwd=ROOT, check=True, capture_output=True,
                   env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=300)
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def test_same_state_and_trajectory_are_bit_identical_across_processes(tmp_path: Path) -> None:
    a = _run(tmp_path / "a.npz")
    b = _run(tmp_path / "b.npz")
    assert np.array_equal(a["start"], b["start"])
    assert np.array_equal(a["frames"], b["frames"])
    assert np.array_equal(a["final"], b["final"])
    # and the execution really moved the rope (the test would be vacuous otherwise)
    assert np.max(np.abs(a["final"][:, :3] - a["start"][:, :3])) > 0.1
