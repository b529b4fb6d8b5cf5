"""The learning job kinds, registered when this module is imported (``server.jobs.registry``):

- ``train`` (``server.jobs.train_job``): MMQE on the labels in the database -> a trained model;
- ``evaluate`` (``server.jobs.evaluate_job``): a policy on a benchmark state set -> an evaluation run;
- ``auto_label`` (``server.jobs.auto_label_job``): oracle executions -> labels.

Their parameters are in ``server.jobs.params``; what they share in ``server.jobs.common`` (errors, the
library a job uses: ``server.labeling.libraries.resolve_library``); their simulations run on the
``core.parallel`` executor of ``server.jobs.executor`` (``KNOTLAB_EXECUTOR``), which cancellation
stops. Each runs in its own spawned job process (``server.jobs.runner``), which knows only the
database, and commits its work in its own transactions.
The simulator (pybullet) and the QP solver (cvxpy) are imported inside the job functions; importing
these modules costs what the labeling app imports anyway (numba's registration kernels, through
``core.learning.features``, the truth of the feature-set names).
"""

from __future__ import annotations

from server.jobs.auto_label_job import auto_label
from server.jobs.common import JobError
from server.jobs.evaluate_job import evaluate
from server.jobs.params import AutoLabelParams, EvaluateParams, TrainParams
from server.jobs.registry import register_job_kind
from server.jobs.train_job import train

register_job_kind("train", train, TrainParams, description="Fit MMQE on the labelled executions of a task.")
register_job_kind("evaluate", evaluate, EvaluateParams,
                  description="Run a policy from benchmark initial states; store success rate and episodes.")
register_job_kind("auto_label", auto_label, AutoLabelParams,
                  description="Label executions with the simulator-search oracle (stored as oracle labels).")

__all__ = ["AutoLabelParams", "EvaluateParams", "JobError", "TrainParams", "auto_label", "evaluate", "train"]
