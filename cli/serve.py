"""``knotlab serve``: the labeling app (API + job worker) on an SQLite file by default."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from cli.main import CliError


def database_url(value: str) -> str:
    """A SQLAlchemy URL, or a plain file path meaning an SQLite database there."""
    if "://" in value:
        return value
    return f"sqlite:///{Path(value).expanduser().resolve()}"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="start the labeling app",
        description="Start the knotlab app: the web API, the job worker and (later) the labeling "
        "pages. Options default to the KNOTLAB_* environment variables, then to the values shown.",
    )
    parser.add_argument("--host", default=None, help="address to bind (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000)")
    parser.add_argument(
        "--db",
        default=None,
        metavar="URL",
        help="SQLAlchemy URL or SQLite file path (default sqlite:///knotlab.db)",
    )
    parser.add_argument(
        "--token",
        default=None,
        help="access token; required when binding beyond localhost (or set KNOTLAB_TOKEN)",
    )
    parser.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    parser.set_defaults(func=run)


def build_settings(args: argparse.Namespace) -> Any:
    from server.settings import Settings, settings_from_env

    try:
        base = settings_from_env()
        overrides: dict[str, Any] = {}
        if args.host is not None:
            overrides["host"] = args.host
        if args.port is not None:
            overrides["port"] = args.port
        if args.db is not None:
            overrides["database_url"] = database_url(args.db)
        if args.token is not None:
            overrides["token"] = args.token
        settings: Settings = dataclasses.replace(base, **overrides)
    except ValueError as error:
        raise CliError(f"refusing to start: {error}") from None
    return settings


def _log_config(level: str) -> dict[str, Any]:
    from uvicorn.config import LOGGING_CONFIG

    config = {**LOGGING_CONFIG, "loggers": dict(LOGGING_CONFIG["loggers"])}
    for name in ("server", "db"):
        config["loggers"][name] = {"handlers": ["default"], "level": level.upper(), "propagate": False}
    return config


def run(args: argparse.Namespace) -> int:
    settings = build_settings(args)
    import uvicorn

    from server.app import create_app

    try:
        app = create_app(settings)
    except ImportError as error:
        raise CliError(str(error)) from None
    where = f"http://{settings.host}:{settings.port}/"
    note = " (access token required)" if settings.token else ""
    print(f"knotlab: serving {settings.database_url} on {where}{note}")
    uvicorn.run(
        app, host=settings.host, port=settings.port, log_level=args.log_level, log_config=_log_config(args.log_level)
    )
    return 0
