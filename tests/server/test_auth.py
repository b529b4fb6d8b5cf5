"""Access token and labeler identity."""

from __future__ import annotations

import io
import logging

import pytest

from server.access import SESSION_COOKIE, session_value
from server.settings import Settings, is_loopback, settings_from_env
from tests.server.conftest import ClientFactory

TOKEN = "s3cret-token-123"


def test_localhost_needs_no_token(client) -> None:  # noqa: ANN001
    assert client.get("/api/jobs").status_code == 200


def test_remote_clients_are_refused_without_a_configured_token(make_client: ClientFactory) -> None:
    remote = make_client(client=("192.168.1.20", 40000))
    response = remote.get("/api/jobs")
    assert response.status_code == 403
    assert "no access token configured" in response.json()["detail"]
    assert remote.get("/api/health").status_code == 200


def test_a_foreign_host_name_is_refused_without_a_configured_token(client) -> None:  # noqa: ANN001
    # DNS rebinding: a site whose name now resolves to 127.0.0.1 reaches us from the labeller's browser,
    # same-origin with itself; only its Host header gives it away.
    rebound = client.get("/api/jobs", headers={"host": "evil.example:8000"})
    assert rebound.status_code == 403 and "loopback name" in rebound.json()["detail"]
    assert client.post("/api/labelers", json={"name": "eve"}, headers={"host": "evil.example"}).status_code == 403
    assert client.get("/api/jobs", headers={"host": "[::1"}).status_code == 403  # malformed: refused, not a 500
    for own_name in ("localhost:8000", "127.0.0.1", "[::1]:8000"):
        assert client.get("/api/jobs", headers={"host": own_name}).status_code == 200


@pytest.mark.parametrize("client_address", [("127.0.0.1", 1), ("10.0.0.7", 1)])
def test_configured_token_is_required(make_client: ClientFactory, client_address: tuple[str, int]) -> None:
    client = make_client(client=client_address, host="0.0.0.0", token=TOKEN)
    missing = client.get("/api/jobs")
    assert missing.status_code == 401
    assert missing.headers["www-authenticate"] == "Bearer"
    assert "access token is required" in missing.json()["detail"]
    wrong = client.get("/api/jobs", headers={"Authorization": "Bearer nope-nope-nope"})
    assert wrong.status_code == 401 and wrong.json()["detail"] == "invalid access token"
    assert client.get("/api/jobs", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    # Never in a URL (it would be written to logs, histories and Referer headers).
    assert client.get("/api/jobs", params={"token": TOKEN}).status_code == 401
    # Writes are protected too, and the check comes before anything is stored.
    assert client.post("/api/labelers", json={"name": "eve"}).status_code == 401
    assert client.get("/api/labelers", headers={"Authorization": f"Bearer {TOKEN}"}).json()["total"] == 0
    health = client.get("/api/health")
    assert health.status_code == 200 and health.json()["token_required"] is True


def test_pages_trade_the_token_for_a_session_cookie(make_client: ClientFactory) -> None:
    client = make_client(host="0.0.0.0", token=TOKEN)
    assert client.post("/api/session").status_code == 401  # the token is needed to get the cookie
    assert client.post("/api/session", headers={"Authorization": "Bearer wrong-token-123"}).status_code == 401
    assert SESSION_COOKIE not in client.cookies
    started = client.post("/api/session", headers={"Authorization": f"Bearer {TOKEN}"})
    assert started.status_code == 200 and started.json() == {"token_required": True, "cookie": True}
    set_cookie = started.headers["set-cookie"]
    assert set_cookie.startswith(f"{SESSION_COOKIE}=") and TOKEN not in set_cookie
    assert "HttpOnly" in set_cookie and "SameSite=strict" in set_cookie and "Path=/" in set_cookie
    # The cookie alone lets the page in: requests, event streams, downloads.
    assert client.get("/api/jobs").status_code == 200
    assert client.get("/api/exports/labels.h5", params={"task": "overhand"}).status_code == 200
    ended = client.delete("/api/session")
    assert ended.status_code == 200 and "Max-Age=0" in ended.headers["set-cookie"]
    assert client.get("/api/jobs").status_code == 401  # logged out
    # A cookie of another token (the server restarted with a new one) does not let the page in.
    client.cookies.clear()
    client.cookies.set(SESSION_COOKIE, session_value("another-token-456"))
    stale = client.get("/api/jobs")
    assert stale.status_code == 401 and "#token=" in stale.json()["detail"]
    # Without a token there is no cookie to get, and none needed on this machine.
    local = make_client()
    assert local.post("/api/session").json() == {"token_required": False, "cookie": False}
    assert "set-cookie" not in local.post("/api/session").headers


def test_the_token_is_not_written_to_the_log(make_client: ClientFactory) -> None:
    """Every handler uvicorn and the app log to gets the redaction, uvicorn's access log included."""
    from uvicorn.logging import AccessFormatter

    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.setFormatter(AccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s', use_colors=False))
    plain = logging.StreamHandler(stream)
    access, app_log = logging.getLogger("uvicorn.access"), logging.getLogger("server.some.module")
    access.addHandler(handler)
    logging.getLogger("server").addHandler(plain)
    level = access.level
    access.setLevel(logging.INFO)
    try:
        make_client(host="0.0.0.0", token=TOKEN)  # installs the redaction
        access.info('%s - "%s %s HTTP/%s" %d', "10.0.0.7:5000", "GET", f"/label?execution=2&token={TOKEN}", "1.1", 200)
        access.info('%s - "%s %s HTTP/%s" %d', "10.0.0.7:5000", "GET", "/api/jobs?token=some-guess&x=1", "1.1", 401)
        app_log.warning("request with Authorization: Bearer %s failed", TOKEN)
        app_log.warning("cookie %s", session_value(TOKEN))
    finally:
        access.setLevel(level)
        access.removeHandler(handler)
        logging.getLogger("server").removeHandler(plain)
    text = stream.getvalue()
    assert TOKEN not in text and "some-guess" not in text and session_value(TOKEN) not in text, text
    assert '"GET /label?execution=2&token=[redacted] HTTP/1.1" 200' in text
    assert "/api/jobs?token=[redacted]&x=1" in text and "Bearer [redacted] failed" in text


def test_binding_beyond_localhost_requires_a_token() -> None:
    with pytest.raises(ValueError, match="access token is required"):
        Settings(host="0.0.0.0")
    with pytest.raises(ValueError, match="at least 8 characters"):
        Settings(token="short")
    assert Settings(host="0.0.0.0", token=TOKEN).requires_token
    assert not Settings(host="127.0.0.1").requires_token
    assert TOKEN not in repr(Settings(token=TOKEN))
    with pytest.raises(ValueError, match="in-memory SQLite"):
        Settings(database_url="sqlite://")


def test_is_loopback() -> None:
    assert all(map(is_loopback, ["127.0.0.1", "127.1.2.3", "::1", "[::1]", "localhost"]))
    assert not any(map(is_loopback, ["0.0.0.0", "192.168.1.2", "::", "example.org"]))


def test_settings_from_env() -> None:
    settings = settings_from_env(
        {
            "KNOTLAB_DATABASE_URL": "sqlite:////tmp/x.db",
            "KNOTLAB_PORT": "8123",
            "KNOTLAB_EXTRA_JOB_MODULES": " a.b , c ,",
            "KNOTLAB_RETRAIN_EVERY_N_EXECUTIONS": "10",
            "KNOTLAB_START_WORKER": "off",
            "UNRELATED": "1",
        }
    )
    assert settings.database_url == "sqlite:////tmp/x.db" and settings.port == 8123
    assert settings.extra_job_modules == ("a.b", "c")
    assert settings.retrain_every_n_executions == 10 and settings.start_worker is False
    assert settings_from_env({}) == Settings()
    with pytest.raises(ValueError, match="KNOTLAB_PORT='eighty'"):
        settings_from_env({"KNOTLAB_PORT": "eighty"})
    with pytest.raises(ValueError, match="port must be in 1..65535"):
        settings_from_env({"KNOTLAB_PORT": "0"})
    with pytest.raises(ValueError, match="KNOTLAB_START_WORKER='maybe'"):
        settings_from_env({"KNOTLAB_START_WORKER": "maybe"})


def test_labeler_identity(client) -> None:  # noqa: ANN001
    assert client.post("/api/labelers", json={"name": "alice", "display_name": "Alice"}).status_code == 201
    me = client.get("/api/labelers/me", headers={"X-Knotlab-Labeler": "alice"})
    assert me.status_code == 200 and me.json()["display_name"] == "Alice"
    assert client.get("/api/labelers/me", params={"labeler": "alice"}).json()["name"] == "alice"
    missing = client.get("/api/labelers/me")
    assert missing.status_code == 400 and "must name its labeler" in missing.json()["detail"]
    unknown = client.get("/api/labelers/me", headers={"X-Knotlab-Labeler": "zed"})
    assert unknown.status_code == 403
    assert unknown.json()["detail"] == "unknown labeler 'zed': register the name first with POST /api/labelers"


def test_missing_app_module_is_a_clear_error(db_url: str) -> None:
    from server.app import create_app

    with pytest.raises(ImportError, match="job module 'no.such.module' cannot be imported"):
        create_app(Settings(database_url=db_url, extra_job_modules=("no.such.module",)))
