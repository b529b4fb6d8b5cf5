"""One router per resource; ``server.app`` mounts them under ``/api``."""
