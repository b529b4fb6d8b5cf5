"""Fuzzing the API from its own ``/openapi.json`` (issue 20: no request is answered with a 5xx).

Every operation gets requests drawn with hypothesis: parameters and JSON bodies valid by the schema
(hypothesis-jsonschema), near the ids that exist (so requests reach the services, not only the
validators) and arbitrary (huge integers, floats, text, NaN in a body). Every answer must be below
500, and an error answer must carry a readable ``detail``. The app is the sample database's (real
SQLite, real job worker) without a library, so no request starts a simulation. The draws are
derandomized: CI replays the same requests, and a red run is a bug, not a lucky draw. Slow: CI's slow suite.
"""

from __future__ import annotations

import json
import math
import string
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis_jsonschema import from_schema

from server.app import create_app
from server.settings import Settings
from tests.db.sample_data import populate
from tests.server.conftest import FAST_JOBS, LOCAL_CLIENT

pytestmark = pytest.mark.slow

EXAMPLES_PER_OPERATION = 60  # 44 operations: under a minute alone
# The event stream of an execution runs until the client leaves unless asked to stop when idle.
FORCED_QUERY = {"/api/executions/{execution_id}/events": {"stop_when_idle": "true"}}


@pytest.fixture(scope="module")
def app_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    db = tmp_path_factory.mktemp("fuzz") / "server.db"
    settings_ = Settings(database_url=f"sqlite:///{db}", **{**FAST_JOBS, "library_paths": (),
                                                             "prepare_ahead": False, "auto_simulate": 0})
    with TestClient(create_app(settings_), base_url="http://127.0.0.1:8000", client=LOCAL_CLIENT) as client:
        with client.app.state.session_factory() as session:  # type: ignore[attr-defined]
            populate(session)
        assert client.get("/api/executions/1").status_code == 200  # served, not refused as a remote client
        yield client


def _resolved(schema: Any, components: dict[str, Any], refs: tuple[str, ...] = ()) -> Any:
    """``schema`` with its ``#/components/schemas/..`` references inlined (the API's request schemas
    are not recursive; the assertion says so if one becomes so)."""
    if isinstance(schema, dict):
        if "$ref" in schema:
            name = schema["$ref"].rsplit("/", 1)[1]
            assert name not in refs, f"recursive OpenAPI schema: {refs + (name,)}"
            return _resolved(components[name], components, refs + (name,))
        return {key: _resolved(value, components, refs) for key, value in schema.items()
                if key not in ("discriminator", "examples", "example")}
    if isinstance(schema, list):
        return [_resolved(item, components, refs) for item in schema]
    return schema


def _operations() -> list[tuple[str, str, dict[str, Any]]]:
    app = create_app(Settings(database_url=f"sqlite:///{Path('/nonexistent-fuzz.db')}"))  # schema only
    spec = app.openapi()
    components = spec.get("components", {}).get("schemas", {})
    return [(method.upper(), path, _resolved({key: operation[key] for key in ("parameters", "requestBody")
                                              if key in operation}, components))
            for path, operations in spec["paths"].items() for method, operation in operations.items()]


OPERATIONS = _operations()

JSON_LEAVES = st.one_of(st.none(), st.booleans(), st.integers(-(2**80), 2**80),
                        st.floats(allow_nan=False, allow_infinity=False),  # httpx refuses to encode them
                        st.text(max_size=20))
ANY_JSON = st.recursive(JSON_LEAVES, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                             st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                        max_leaves=12)
WILD_SCALARS = st.one_of(st.integers(-(2**80), 2**80), st.floats(), st.text(max_size=30), st.booleans())
WILD_JSON_SCALARS = st.one_of(JSON_LEAVES)  # non-finite numbers go in raw bodies ("nan" below)
HEADER_TEXT = st.text(alphabet=string.ascii_letters + string.digits + "-_. ", max_size=20)


def _value(schema: dict[str, Any], *, path: bool = False, body: bool = False) -> st.SearchStrategy[Any]:
    """Valid by the schema, near the sample ids, or anything."""
    near_ids = st.integers(-1, 8) if path else st.nothing()
    try:
        valid = from_schema(schema) if schema else st.nothing()
    except Exception:  # a keyword hypothesis-jsonschema cannot draw from: arbitrary values still cover it
        valid = st.nothing()
    return st.one_of(valid, near_ids, WILD_JSON_SCALARS if body else WILD_SCALARS)


def _text(value: Any) -> str:
    return json.dumps(value) if isinstance(value, (dict, list)) else str(value).lower() if isinstance(value, bool) \
        else str(value)


@pytest.mark.parametrize(("method", "path", "operation"), OPERATIONS,
                         ids=[f"{method} {path}" for method, path, _ in OPERATIONS])
@settings(max_examples=EXAMPLES_PER_OPERATION, deadline=None, database=None, derandomize=True,  # CI sees the same draws
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_no_request_gets_a_server_error(app_client: TestClient, method: str, path: str, operation: dict[str, Any],
                                        data: st.DataObject) -> None:
    url, query, headers = path, dict(FORCED_QUERY.get(path, {})), {}
    for parameter in operation.get("parameters", []):
        name, where, schema = parameter["name"], parameter["in"], parameter.get("schema", {})
        if where == "path":
            url = url.replace("{" + name + "}", quote(_text(data.draw(_value(schema, path=True))), safe=""))
        elif where == "query" and name not in query and data.draw(st.booleans()):
            query[name] = _text(data.draw(_value(schema)))
        elif where == "header":
            headers[name] = data.draw(st.one_of(st.sampled_from(["alice", "bob"]), HEADER_TEXT))
    body = operation.get("requestBody", {}).get("content", {}).get("application/json", {}).get("schema")
    kwargs: dict[str, Any] = {}
    if body is not None:
        choice = data.draw(st.sampled_from(["valid", "any", "nan", "none"]))
        if choice == "valid":
            kwargs["json"] = data.draw(_value(body, body=True))
        elif choice == "any":
            kwargs["json"] = data.draw(ANY_JSON)
        elif choice == "nan":  # strict JSON has no NaN or Infinity; Python's encoder writes them anyway
            fields = data.draw(st.dictionaries(st.text(max_size=6), JSON_LEAVES, max_size=3))
            kwargs["content"] = json.dumps({"x": data.draw(st.sampled_from([math.nan, math.inf, -math.inf])), **fields})
            headers["Content-Type"] = "application/json"
    response = app_client.request(method, url, params=query, headers=headers, **kwargs)
    what = f"{method} {url} {query} {kwargs}"
    assert response.status_code < 500, f"{what}: {response.status_code} {response.text[:300]}"
    if response.status_code >= 400:
        detail = response.json().get("detail")
        assert isinstance(detail, str) and detail, f"{what}: no readable detail: {response.text[:300]}"
