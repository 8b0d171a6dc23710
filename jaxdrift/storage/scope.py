"""What decides a float's last bits besides the inputs: the numerics' scope.

XLA compiles for the host's instruction set. Two machines with other vector widths or
without fused multiply-add (AVX-512 against AVX2, AVX2 against AVX) vectorise and contract
the same graph differently, so the same instance gives other last bits (measured on the
default model: up to 2e-14 of each state's largest entry between AVX2 and SSE4.2).
``--xla_cpu_max_isa`` in ``XLA_FLAGS`` caps the set XLA uses, so the cap is part of the
scope too. A bit-for-bit reference is valid only within its scope; results record theirs.
"""

from __future__ import annotations

import os
import platform
import re
from functools import lru_cache
from importlib import metadata

# x86 instruction sets as XLA's --xla_cpu_max_isa names them, weakest first, with the
# /proc/cpuinfo flags each needs (AVX2 without FMA does not occur in practice; XLA's AVX2
# tier uses both).
X86_ISAS = ("SSE4_2", "AVX", "AVX2", "AVX512")
_X86_FLAGS = {"SSE4_2": {"sse4_2"}, "AVX": {"avx"}, "AVX2": {"avx2", "fma"},
              "AVX512": {"avx512f"}}  # fmt: skip
# XLA's finer AVX-512 tiers (VNNI, BF16, AMX) add integer and bfloat16 instructions only;
# float64 code is that of AVX512.
_ALIASES = {"AVX512_VNNI": "AVX512", "AVX512_BF16": "AVX512", "AMX": "AVX512",
            "AMX_FP16": "AVX512"}  # fmt: skip


def _cpu_flags(text: str) -> set[str]:
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return set(value.split())
    return set()


def host_isa(cpuinfo: str | None = None, machine: str | None = None) -> str:
    """The widest instruction set of this CPU that changes float64 code: one of
    :data:`X86_ISAS` on x86-64, ``"NEON"``/``"SVE"`` on ARM, else the machine name.
    ``cpuinfo``/``machine`` (for tests): the text of ``/proc/cpuinfo`` and
    ``platform.machine()``."""
    machine = (machine or platform.machine()).lower()
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
                cpuinfo = fh.read()
        except OSError:
            cpuinfo = ""
    flags = _cpu_flags(cpuinfo)
    if machine in ("x86_64", "amd64"):
        have = [isa for isa in X86_ISAS if _X86_FLAGS[isa] <= flags]
        return have[-1] if have else "x86_64"
    if machine in ("arm64", "aarch64"):
        return "SVE" if "sve" in flags else "NEON"
    return machine or "unknown"


def isa_cap(xla_flags: str | None = None) -> str | None:
    """The ``--xla_cpu_max_isa`` value in ``XLA_FLAGS`` (upper case), or None."""
    text = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
    found = re.findall(r"--xla_cpu_max_isa=(\S+)", text)
    return found[-1].upper() if found else None


def effective_isa(host: str | None = None, cap: str | None = None) -> str:
    """The instruction set XLA compiles for: the host's, lowered to ``cap`` where the cap
    is narrower (an unknown or wider cap leaves the host's)."""
    host = host_isa() if host is None else host
    cap = _ALIASES.get(cap, cap) if cap else None
    if host in X86_ISAS and cap in X86_ISAS:
        return X86_ISAS[min(X86_ISAS.index(host), X86_ISAS.index(cap))]
    return host


@lru_cache(maxsize=1)
def numerics_scope() -> dict[str, str]:
    """Where bits recorded now are bits again: the CPU architecture, the instruction set
    XLA compiles for, and the jax/jaxlib versions. Read once per process (``XLA_FLAGS``
    is read by XLA when its CPU client starts, so a later change would not apply anyway)."""
    out = {"machine": platform.machine().lower(), "isa": effective_isa(None, isa_cap())}
    for name in ("jax", "jaxlib"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def scope_differences(recorded: dict, current: dict | None = None) -> list[str]:
    """``key: recorded -> current`` for each part of the scope that differs (empty: the
    recorded bits are this machine's bits)."""
    current = numerics_scope() if current is None else current
    return [
        f"{k}: {recorded.get(k)} -> {current.get(k)}"
        for k in sorted(set(recorded) | set(current))
        if recorded.get(k) != current.get(k)
    ]


__all__ = ["X86_ISAS", "effective_isa", "host_isa", "isa_cap", "numerics_scope",
           "scope_differences"]  # fmt: skip
