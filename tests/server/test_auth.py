"""Access token and labeler identity."""

from __future__ import annotations

import pytest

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


@pytest.mark.parametrize("client_address", [("127.0.0.1", 1), ("10.0.0.7", 1)])
def test_configured_token_is_required(make_client: ClientFactory, client_address: tuple[str, int]) -> None:
    client = make_client(client=client_address, host="0.0.0.0", token=TOKEN)
    missing = client.get("/api/jobs")
    assert missing.status_code == 401
    assert missing.headers["www-authenticate"] == "Bearer"
    assert "access token is required" in missing.json()["detail"]
    wrong = client.get("/api/jobs", headers={"Authorization": "Bearer nope-nope-nope"})
    assert wrong.status_code == 401 and wrong.json()["detail"] == "invalid access token"
    assert client.get("/api/jobs", params={"token": "x" + TOKEN}).status_code == 401
    assert client.get("/api/jobs", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert client.get("/api/jobs", params={"token": TOKEN}).status_code == 200
    # Writes are protected too, and the check comes before anything is stored.
    assert client.post("/api/labelers", json={"name": "eve"}).status_code == 401
    assert client.get("/api/labelers", params={"token": TOKEN}).json()["total"] == 0
    health = client.get("/api/health")
    assert health.status_code == 200 and health.json()["token_required"] is True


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
