"""What produced a result: content hashes of its inputs and code, the git revision and the machine's
instruction-set level.

Results are bit-reproducible only on one machine with the locked dependencies: numpy, numba and
PyBullet pick code paths by CPU feature (AVX2 vs AVX-512), so another CPU rounds the last bits
differently and the simulation amplifies that. Every stored result therefore records ``cpu_level()``
next to ``git_revision()`` (docs/results/README.md, "How results reproduce").
"""

from __future__ import annotations

import hashlib
import platform
import subprocess
from pathlib import Path

CORE = Path(__file__).resolve().parent

# x86-64 micro-architecture levels (the psABI's), by the /proc/cpuinfo flags each adds.
_X86_LEVELS: tuple[tuple[str, frozenset[str]], ...] = (
    ("x86-64-v2", frozenset({"cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3"})),
    ("x86-64-v3", frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})),
    ("x86-64-v4", frozenset({"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"})),
)


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# core/ packages no evaluation or labelling imports: the scripted teacher only builds libraries, and a
# library enters a result's key by its own bytes (cli.evaluate.evaluation_key).
NOT_IN_RESULTS = ("teacher",)


def code_digest() -> str:
    """Hex SHA-256 over core/'s Python sources (paths and bytes) but ``NOT_IN_RESULTS``: what a simulated
    result depends on. Unlike the git revision it does not change with docs, tests, the app or the CLI."""
    digest = hashlib.sha256()
    for path in sorted(CORE.rglob("*.py")):
        if path.relative_to(CORE).parts[0] in NOT_IN_RESULTS:
            continue
        digest.update(path.relative_to(CORE).as_posix().encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()


def git_revision() -> str:
    """``git rev-parse HEAD`` of the repository, or "" if unavailable."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def cpu_level(cpuinfo: str | None = None) -> str:
    """The instruction-set level, e.g. "x86-64-v3 (AMD EPYC)"; the machine name elsewhere.

    ``cpuinfo``: the text of /proc/cpuinfo (read from the machine when None)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return platform.machine() or "unknown"
    flags: set[str] = set()
    model = ""
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags" and not flags:
            flags = set(value.split())
        elif key.strip() == "model name" and not model:
            model = value.strip()
    if not flags:
        return platform.machine() or "unknown"
    level = "x86-64"
    for name, required in _X86_LEVELS:
        if not required <= flags:
            break
        level = name
    return f"{level} ({model})" if model else level
