"""The labeling session: libraries, candidate ranking and simulation, and the execution lifecycle.

``libraries`` loads the demonstration libraries and ranks them against a cloud; ``simulator`` runs
candidate transitions in a spawned process pool and writes the results; ``service`` is what the
routes call (one function per labeling action, each one transaction); ``events`` pushes changes
to subscribed pages (Server-Sent Events).
"""
