"""``knotlab library build``'s robustness options (cli/library.py): bad values, unusable ``--extend`` files
and checkpoints of another build (``--resume``) are refused with a message, before anything is simulated."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.library import checkpoint_path
from cli.main import main


@pytest.mark.parametrize(("options", "message"), [
    (["--robust-copies", "2", "--robust-ties", "3"], "--robust-ties must be within 0..--robust-copies (2), got 3"),
    (["--robust-copies", "-1"], "--robust-copies must be >= 0, got -1"),
    (["--robust-ties", "1"], "--robust-ties must be within 0..--robust-copies (0), got 1"),  # the task's 0 copies
])
def test_library_build_refuses_more_ties_than_copies(options: list[str], message: str, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lib.h5"
    code = main(["library", "build", "--task", "overhand", "--seed", "1", "--out", str(out), *options])
    assert code == 2 and message in capsys.readouterr().err
    assert not out.exists()


def test_library_build_refuses_an_earlier_build_it_cannot_extend(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lib.h5"
    code = main(["library", "build", "--task", "overhand", "--seed", "0", "--out", str(out), "--robust-copies", "2",
                 "--extend", str(tmp_path / "absent.h5")])
    assert code == 2 and "--extend" in capsys.readouterr().err and not out.exists()
    shipped = Path(__file__).resolve().parents[1] / "core/data/overhand_library.h5"
    code = main(["library", "build", "--task", "overhand", "--seed", "0", "--out", str(out), "--robust-copies", "2",
                 "--extend", str(shipped)])
    assert code == 2 and "is of generator 2" in capsys.readouterr().err and not out.exists()


def test_library_build_resumes_only_from_a_checkpoint_of_the_same_build(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lib.h5"
    figure_eight = Path(__file__).resolve().parents[1] / "core/data/figure_eight_library.h5"
    checkpoint_path(out).symlink_to(figure_eight)
    code = main(["library", "build", "--task", "overhand", "--seed", "0", "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and "--resume" in err and "not overhand seed 0" in err and not out.exists()
    assert checkpoint_path(out).exists()  # left for the right command
