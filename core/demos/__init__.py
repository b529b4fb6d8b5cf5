"""Demonstrations: segments (a rope cloud plus the gripper trajectory a teacher used from it).

- ``trajectory``: the shared gripper trajectory types (``GripperTrajectory``, ``BimanualTrajectory``,
  opening constants, closing/opening event indices).
- ``library``: ``Segment`` and ``DemoLibrary`` and their HDF5 file (``read_library``,
  ``write_library``).

The shipped libraries are found by name through ``core.datasets.data_path``; ``core.teacher``
generates them.
"""
