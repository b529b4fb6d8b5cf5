"""Learning which demonstration to transfer: features, MMQE and the labels it learns from.

- ``features``: feature maps phi(s, a) (``FeatureExtractor``, ``FEATURE_SETS``) and the margin.
- ``mmqe``: max-margin Q-function estimation (``fit_mmqe``, ``QModel``, ``MMQEParams``).
- ``training``: from a label set to a trained ``QModel`` (``TrainConfig``, ``train_model``, ``subsets``).
- ``labels``: labelled executions independent of the database and the labels HDF5 file
  (``LabelSet``, ``read_labels``, ``write_labels``).
- ``crossval``: held-out picks of a Q-function at labelled states, against nearest neighbour (no simulation).
- ``expert``: the judging automatic expert (``Expert``): the best of the K cheapest candidates, judged
  by rollouts; the default labeler.
- ``oracle``: the older automatic expert that labels executions with the true simulator (``Oracle``),
  and ``label_many`` (either of them on a ``core.parallel`` executor, a ``Labeller`` per worker);
  ``oracle_bootstrap``: labelling in rounds guided by a model of the rounds before.
"""
