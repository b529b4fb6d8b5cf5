"""The installed knotlab version (``unknown`` when run from a source tree that is not installed)."""

from importlib.metadata import PackageNotFoundError, version

try:
    VERSION = version("knotlab")
except PackageNotFoundError:
    VERSION = "unknown"
