"""Result provenance: the instruction-set level read from /proc/cpuinfo, the code digest."""

import subprocess
import sys
from pathlib import Path

import pytest

from core import provenance
from core.provenance import NOT_IN_RESULTS, code_digest, cpu_level, git_revision

V2 = "cx16 lahf_lm popcnt pni sse4_1 sse4_2 ssse3"
V3 = V2 + " avx avx2 bmi1 bmi2 f16c fma abm movbe xsave"
V4 = V3 + " avx512f avx512bw avx512cd avx512dq avx512vl"


def _cpuinfo(flags: str, model: str = "AMD EPYC") -> str:
    return f"processor\t: 0\nmodel name\t: {model}\nflags\t\t: fpu sse2 {flags}\n\nprocessor\t: 1\nflags\t\t: fpu\n"


def test_cpu_level_names_the_highest_complete_level() -> None:
    assert cpu_level(_cpuinfo(V3)) == "x86-64-v3 (AMD EPYC)"
    assert cpu_level(_cpuinfo(V4, "Intel Xeon")) == "x86-64-v4 (Intel Xeon)"
    assert cpu_level(_cpuinfo(V2)) == "x86-64-v2 (AMD EPYC)"
    assert cpu_level(_cpuinfo(V4.replace(" avx2", ""))) == "x86-64-v2 (AMD EPYC)"  # levels are cumulative


def test_this_machine_has_a_level_and_a_revision() -> None:
    assert cpu_level()
    assert len(git_revision()) in (0, 40)


def test_code_digest_follows_the_code_results_depend_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("sim/world.py", "teacher/overhand.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    monkeypatch.setattr(provenance, "CORE", tmp_path)
    before = code_digest()
    (tmp_path / "teacher/overhand.py").write_text("x = 2\n")
    assert code_digest() == before  # the teacher builds libraries; results name a library by its bytes
    (tmp_path / "sim/world.py").write_text("x = 2\n")
    assert code_digest() != before


def test_what_evaluates_and_labels_imports_nothing_the_digest_leaves_out() -> None:
    code = ("import sys, cli.evaluate, cli.label, cli.study, core.benchmark.evaluate, core.learning.expert, "
            "core.learning.oracle_bootstrap, server.jobs.kinds; "
            "print(sorted({m.split('.')[1] for m in sys.modules if m.startswith('core.')} & "
            f"{set(NOT_IN_RESULTS)!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.stdout.strip() == "[]", out.stdout
