"""Registration and trajectory transfer: how a demonstration is fitted onto the current rope.

- ``tps``: thin-plate splines in 3-D (fit, evaluate, Jacobian, bending cost); ``TPS``, ``fit_tps``.
- ``tps_rpm_kernel``: the compiled (numba) inner loop of bidirectional TPS-RPM over many demo clouds.
- ``registrar``: bidirectional TPS-RPM registration, one pair (``register``) or a whole library at
  once (``BatchRegistrar``); ``RegistrationParams`` with the ``CHEAP`` and ``EXACT`` schedules; the
  registration cost and its components (``CostComponents``).
- ``transfer``: warps a demonstration's gripper trajectory through a registration
  (``transfer_trajectory``).
"""
