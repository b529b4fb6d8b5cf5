"""Result provenance: the instruction-set level read from /proc/cpuinfo."""

from core.provenance import cpu_level, git_revision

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
