"""The benchmark: the demonstration MDP, policies, tasks, episodes and their statistics.

- ``tasks``: task specifications (``TASKS``, ``get_task``; each with its pull test ``PullParams``),
  the start-state perturbation protocol and the shipped evaluation / holdout state sets.
- ``mdp``: the decision problem: state = settled rope, action = a library segment; ``Transition``
  registers, transfers and simulates one action (``Outcome``: the loose knot verdict and, for a goal
  knot, the pull test's, which decides ``Outcome.reached``).
- ``policies``: ``NearestNeighbour``, ``Reactive`` and ``Lookahead`` behind one ``Policy`` interface.
- ``evaluate``: episodes of a policy from start states (``run_episode``, ``EpisodeConfig``,
  ``PolicySpec``), run on any ``core.parallel`` executor (``run_episodes``, ``EpisodeRunner``).
- ``stats``: success rates with Wilson intervals and paired comparisons.
"""
