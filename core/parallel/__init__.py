"""Running simulations in worker processes.

- ``worker_guard``: workers that exit with their parent (``exit_with_parent``).
"""
