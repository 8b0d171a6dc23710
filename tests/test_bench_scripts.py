"""The benchmark scripts' paths that run without their hardware."""

import subprocess
import sys
from pathlib import Path

import jax
import pytest

BENCH = Path(__file__).resolve().parents[1] / "studies" / "benchmarks" / "bench_engine.py"


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the rows run on an accelerator")
def test_the_device_rows_say_they_are_not_measured_on_a_cpu():
    """Without an accelerator ``--device`` prints one line saying the rows are not measured
    and why, before any run (no table, nothing simulated)."""
    r = subprocess.run(
        [sys.executable, str(BENCH), "--device"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert lines[-1].startswith("device rows (B = 1024, 4096) not measured: JAX's default")
    assert "|" not in r.stdout.split("\n", 1)[1]  # no table after the machine line
