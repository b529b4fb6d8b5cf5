"""The labeling session: libraries, candidate ranking and simulation, and the execution lifecycle.

``libraries`` loads the demonstration libraries and ranks them against a cloud; ``simulator`` runs
candidate transitions on a ``core.parallel`` executor (spawned processes or Ray) and writes the
results; ``actions`` (one function per labeling action, each one transaction) and ``views`` (what the
pages read) are what the routes call, with ``context.LabelingContext`` (what they all use) and
``errors`` (why a request cannot be done); ``new_steps`` makes steps (and ``prepared`` prepares them
ahead); ``events`` pushes changes to subscribed pages (Server-Sent Events); ``task_info`` says what
the app needs to know of a task.
"""
