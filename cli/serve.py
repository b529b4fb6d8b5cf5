"""``knotlab serve``: the labeling app (API + job worker) on an SQLite file by default."""

from __future__ import annotations

import argparse
import dataclasses
import socket
from pathlib import Path
from typing import Any
from urllib.parse import quote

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


WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})


def access_urls(settings: Any) -> list[str]:
    """The addresses to open the app at. Bound to every interface: this machine's name, then
    127.0.0.1. With a token, each carries it in the fragment (``#token=``): the browser never sends a
    fragment to the server, so it is in no request line or log; the page trades it for a session cookie."""
    host = settings.host
    if host in WILDCARD_HOSTS:
        hosts = [socket.gethostname() or "localhost", "127.0.0.1"]
    else:
        hosts = [f"[{host}]" if ":" in host and not host.startswith("[") else host]
    fragment = f"#token={quote(settings.token, safe='')}" if settings.token else ""
    return [f"http://{name}:{settings.port}/{fragment}" for name in hosts]


def _log_config(level: str, secrets: tuple[str, ...] = ()) -> dict[str, Any]:
    from uvicorn.config import LOGGING_CONFIG

    config = {**LOGGING_CONFIG, "loggers": dict(LOGGING_CONFIG["loggers"])}
    for name in ("server", "db"):
        config["loggers"][name] = {"handlers": ["default"], "level": level.upper(), "propagate": False}
    # No access token in the log, in any handler (uvicorn's access log writes full request lines).
    config["filters"] = {"redact": {"()": "server.access.RedactSecrets", "secrets": secrets}}
    handlers = LOGGING_CONFIG["handlers"]
    config["handlers"] = {name: {**handler, "filters": ["redact"]} for name, handler in handlers.items()}
    return config


def run(args: argparse.Namespace) -> int:
    settings = build_settings(args)
    import uvicorn

    from server.access import session_value
    from server.app import create_app

    try:
        app = create_app(settings)
    except ImportError as error:
        raise CliError(str(error)) from None
    urls = access_urls(settings)
    print(f"knotlab: serving {settings.database_url} on http://{settings.host}:{settings.port}/")
    if settings.token:
        print("knotlab: access token required; open (the token is in the fragment, which no log records):")
    else:
        print("knotlab: open")
    for url in urls:
        print(f"    {url}")
    secrets = (settings.token, session_value(settings.token)) if settings.token else ()
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                log_config=_log_config(args.log_level, secrets))
    return 0
