"""The numerics' scope: which instruction set XLA compiles for, read from the CPU's flags
and ``XLA_FLAGS``, and recorded with results and study identities."""

import pytest

from jaxdrift.storage import identity
from jaxdrift.storage.scope import effective_isa, host_isa, isa_cap, scope_differences

AVX512 = "processor\t: 0\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512bw\n"
AVX2 = "processor\t: 0\nflags\t\t: fpu sse4_2 avx avx2 fma\n"
ARM = "processor\t: 0\nFeatures\t: fp asimd sve\n"


@pytest.mark.parametrize(
    "cpuinfo, machine, want",
    [
        (AVX512, "x86_64", "AVX512"),
        (AVX2, "x86_64", "AVX2"),
        ("flags : sse4_2 avx", "x86_64", "AVX"),
        ("flags : sse4_2 avx avx2", "x86_64", "AVX"),  # AVX2 without FMA is not XLA's AVX2 tier
        ("", "x86_64", "x86_64"),
        (ARM, "aarch64", "SVE"),
        ("", "arm64", "NEON"),
        ("", "riscv64", "riscv64"),
    ],
)
def test_host_isa_reads_the_widest_instruction_set_the_cpu_flags_name(cpuinfo, machine, want):
    assert host_isa(cpuinfo, machine) == want


def test_the_xla_cap_lowers_the_instruction_set_and_never_raises_it():
    assert isa_cap("--xla_cpu_multi_thread_eigen=false --xla_cpu_max_isa=avx2") == "AVX2"
    assert isa_cap("--xla_cpu_max_isa=AVX --xla_cpu_max_isa=SSE4_2") == "SSE4_2"  # last wins
    assert isa_cap("") is None
    assert effective_isa("AVX512", "AVX2") == "AVX2"
    assert effective_isa("AVX2", "AVX512_VNNI") == "AVX2"  # a wider cap changes nothing
    assert effective_isa("AVX512", "AMX") == "AVX512"
    assert effective_isa("AVX2", None) == "AVX2" and effective_isa("NEON", "AVX2") == "NEON"


def test_scope_differences_name_what_moved():
    rec = {"machine": "x86_64", "isa": "AVX2", "jax": "0.10.2", "jaxlib": "0.10.2"}
    assert scope_differences(rec, dict(rec)) == []
    assert scope_differences(rec, {**rec, "isa": "AVX512"}) == ["isa: AVX2 -> AVX512"]


def test_a_study_identity_holds_the_instruction_set():
    # Chunks computed on another instruction set are other bits: a resume there is refused.
    v = identity.versions("daqp")
    assert {"machine", "isa", "jax", "jaxlib", "daqp", "jaxdrift_source"} <= set(v)
    assert v["isa"] == effective_isa(host_isa(), isa_cap())
