"""Running simulations in parallel: one interface, three ways (docs/design.md §8.1, docs/cluster.md).

- ``executor``: the ``Executor`` interface (``submit``; ``map`` with a per-worker ``WorkerSetup`` and a
  cancellation ``check``), ``make_executor(kind=...)``, ``WorkerDied``, serial ``checkpoint()``.
- ``serial``: ``SerialExecutor``, in this process.
- ``local``: ``LocalExecutor``, a pool of spawned processes that owns them (the default).
- ``ray_executor``: ``RayExecutor``, on a Ray cluster or a local Ray (optional extra ``ray``).
- ``worker_guard``: workers that exit with their parent (``exit_with_parent``).

Pure: no web, database or Ray import at module level.
"""
