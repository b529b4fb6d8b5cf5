"""HDF5 label download through the API and through `knotlab export labels`."""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import h5py
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from cli import export as export_cli
from cli.main import CliError
from db.models import Step
from tests.db.sample_data import populate


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="knotlab")
    export_cli.register(parser.add_subparsers(dest="command", required=True))
    return parser


def test_download_labels(client: TestClient) -> None:
    with client.app.state.session_factory() as session:
        ids = populate(session)
        first_step = session.scalars(select(Step).where(Step.execution_id == ids.executions[0], Step.index == 0)).one()
    response = client.get("/api/exports/labels.h5", params={"task": "overhand"})
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/x-hdf5"
    assert 'filename="knotlab-labels-overhand-' in response.headers["content-disposition"]
    with h5py.File(io.BytesIO(response.content), "r") as h5:
        assert h5.attrs["task_filter"] == "overhand"
        assert h5.attrs["n_steps"] == 5 and h5.attrs["n_failures"] == 1
        group = h5[f"{ids.executions[0]}-00"]
        np.testing.assert_array_equal(group["cloud_xyz"][()], first_step.cloud_xyz)
        assert group["action"].asstr()[()] == first_step.action
    complete = client.get("/api/exports/labels.h5", params={"complete_only": True})
    with h5py.File(io.BytesIO(complete.content), "r") as h5:
        assert h5.attrs["n_executions"] == 2
    assert client.get("/api/exports/labels.h5", params={"complete_only": "perhaps"}).status_code == 422


def test_cli_export_labels(client: TestClient, db_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with client.app.state.session_factory() as session:
        populate(session)
    out = tmp_path / "labels.h5"
    args = _parser().parse_args(["export", "labels", "--db", db_url, "--out", str(out), "--task", "figure_eight"])
    assert args.func(args) == 0
    assert "4 labelled steps from 1 executions, 1 failure states" in capsys.readouterr().out
    with h5py.File(out, "r") as h5:
        assert h5.attrs["n_steps"] == 4
        assert {h5[name].attrs["task"] for name in h5} == {"figure_eight"}
    # A plain path works as --db; a missing database is an error, never created.
    path_args = _parser().parse_args(["export", "labels", "--db", db_url.removeprefix("sqlite:///"), "--out", str(out)])
    assert path_args.func(path_args) == 0
    missing = tmp_path / "missing.db"
    bad = _parser().parse_args(["export", "labels", "--db", str(missing), "--out", str(out)])
    with pytest.raises(CliError, match="no database at"):
        bad.func(bad)
    assert not missing.exists()


def test_download_library(make_client, tiny_library: Path) -> None:  # type: ignore[no-untyped-def]
    from tests.server.conftest import labeling_settings

    client = make_client(**labeling_settings(tiny_library, viser_enabled=False))
    response = client.get("/api/exports/libraries/overhand.h5")
    assert response.status_code == 200 and response.content == tiny_library.read_bytes()
    missing = client.get("/api/exports/libraries/figure_eight.h5")
    assert missing.status_code == 404 and "figure_eight" in missing.json()["detail"]


def test_cli_exports_a_library(tiny_library: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "copy.h5"
    args = _parser().parse_args(["export", "library", "--library", str(tiny_library), "--out", str(out)])
    assert args.func(args) == 0 and out.read_bytes() == tiny_library.read_bytes()
    assert "4 segments of task overhand" in capsys.readouterr().out
    not_a_library = tmp_path / "junk.h5"
    not_a_library.write_bytes(b"not hdf5")
    args = _parser().parse_args(["export", "library", "--library", str(not_a_library), "--out", str(out)])
    with pytest.raises(CliError):
        args.func(args)
