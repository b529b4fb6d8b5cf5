"""GET /api/tasks: the server's registered tasks and the library loaded for each (the pages' task choices)."""

from __future__ import annotations

from pathlib import Path

from core.benchmark.tasks import TASKS
from tests.server.conftest import ClientFactory, labeling_settings


def test_tasks_list_the_registered_tasks_and_their_libraries(make_client: ClientFactory, tiny_library: Path) -> None:
    client = make_client(**labeling_settings(tiny_library, viser_enabled=False, prepare_ahead=False))
    response = client.get("/api/tasks")
    assert response.status_code == 200
    body = response.json()
    by_name = {t["name"]: t for t in body["items"]}
    assert list(by_name) == list(TASKS) and body["total"] == len(TASKS)
    overhand = by_name["overhand"]
    assert overhand["goal"] == "overhand" and overhand["max_actions"] == TASKS["overhand"].max_actions
    assert overhand["library"].startswith(tiny_library.stem + "@") and overhand["library_error"] is None
    assert by_name["figure_eight"]["library"] is None and "figure_eight" in by_name["figure_eight"]["library_error"]


def test_tasks_need_access_in_token_mode(make_client: ClientFactory) -> None:
    client = make_client(host="0.0.0.0", token="s3cret-token-123", library_paths=(), viser_enabled=False)
    assert client.get("/api/tasks").status_code == 401
    assert client.get("/api/tasks", headers={"Authorization": "Bearer s3cret-token-123"}).status_code == 200
