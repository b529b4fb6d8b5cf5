"""`knotlab serve` option handling (the server itself is exercised in test_restart)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from cli import serve
from cli.main import CliError


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="knotlab")
    serve.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["serve", *argv])


def test_refuses_to_bind_beyond_localhost_without_a_token(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("KNOTLAB_TOKEN", raising=False)
    monkeypatch.delenv("KNOTLAB_HOST", raising=False)
    with pytest.raises(CliError, match="host '0.0.0.0' is reachable from other machines: an access token"):
        serve.run(_parse("--host", "0.0.0.0"))
    settings = serve.build_settings(_parse("--host", "0.0.0.0", "--token", "long-enough-token"))
    assert settings.host == "0.0.0.0" and settings.token == "long-enough-token"


def test_printed_addresses_let_the_user_in(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("KNOTLAB_TOKEN", raising=False)
    monkeypatch.delenv("KNOTLAB_HOST", raising=False)
    monkeypatch.setattr(serve.socket, "gethostname", lambda: "labhost")
    remote = serve.build_settings(_parse("--host", "0.0.0.0", "--token", "long-enough/token&1"))
    # Every interface: this machine's name and 127.0.0.1, each with the token in the fragment (no log sees it).
    assert serve.access_urls(remote) == ["http://labhost:8000/#token=long-enough%2Ftoken%261",
                                         "http://127.0.0.1:8000/#token=long-enough%2Ftoken%261"]
    assert serve.access_urls(serve.build_settings(_parse("--port", "8001"))) == ["http://127.0.0.1:8001/"]
    ipv6 = serve.build_settings(_parse("--host", "::1", "--token", "long-enough-token"))
    assert serve.access_urls(ipv6) == ["http://[::1]:8000/#token=long-enough-token"]


def test_log_config_redacts_the_token(capsys: pytest.CaptureFixture[str]) -> None:
    import logging
    import logging.config

    config = serve._log_config("info", ("long-enough-token",))
    assert all(handler["filters"] == ["redact"] for handler in config["handlers"].values())
    config["loggers"]["knotlab.test"] = {"handlers": ["default", "access"], "level": "INFO", "propagate": False}
    logging.config.dictConfig(config)
    try:
        logging.getLogger("knotlab.test").info('%s - "%s %s HTTP/%s" %d', "10.0.0.7:1", "GET",
                                               "/label?token=long-enough-token", "1.1", 200)
    finally:
        logging.getLogger("knotlab.test").handlers.clear()
    captured = capsys.readouterr()
    written = captured.out + captured.err  # uvicorn's access handler writes to stdout, the default one to stderr
    assert "long-enough-token" not in written and written.count("token=[redacted]") == 2, written


def test_options_override_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("KNOTLAB_DATABASE_URL", "sqlite:////from/env.db")
    monkeypatch.setenv("KNOTLAB_PORT", "9000")
    monkeypatch.delenv("KNOTLAB_HOST", raising=False)
    settings = serve.build_settings(_parse())
    assert settings.database_url == "sqlite:////from/env.db" and settings.port == 9000
    assert settings.host == "127.0.0.1"
    settings = serve.build_settings(_parse("--db", str(tmp_path / "k.db"), "--port", "8001"))
    assert settings.database_url == f"sqlite:///{tmp_path / 'k.db'}" and settings.port == 8001
    assert serve.database_url("postgresql://u@h/db") == "postgresql://u@h/db"
    with pytest.raises(CliError, match="port must be in 1..65535"):
        serve.build_settings(_parse("--port", "70000"))


def test_commands_are_registered() -> None:
    from cli.main import COMMAND_MODULES

    assert {"cli.serve", "cli.export"} <= set(COMMAND_MODULES)
