"""The knotlab database: SQLAlchemy models (``db.models``), array columns (``db.arrays``),
engines and sessions (``db.session``), migrations (``db.migrate``) and HDF5 export
(``db.export``). Importing this package creates no engine and touches no file."""
