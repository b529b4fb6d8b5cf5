"""The viser 3-D viewer inside the app: per-client scenes bound to executions (``bridge``), scene
drawing (``scene``), and the same-origin proxy that exposes viser only through the app (``proxy``)."""
