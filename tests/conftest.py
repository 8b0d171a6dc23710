"""Shared test set-up: float64 with strict promotion, and compiled functions shared
across tests so each is traced once per session."""

import os

# One BLAS thread: multithreaded OpenBLAS stalls scipy's Delaunay (the boundary sampler) for
# up to a second per call on a loaded 2-core machine. Set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402
import pytest

# Minimum-time bounds (IPOPT, seconds per distinct vehicle) are off for the suite's studies and
# runs, subprocesses included; tests/test_gap.py turns them on where it checks them.
os.environ.setdefault("JAXDRIFT_BOUND", "off")
# Tiny test chunks would teach the user's step-cost calibration nothing true.
os.environ.setdefault("JAXDRIFT_CALIBRATION", "off")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long end-to-end runs (opt-in: -m slow)")


@pytest.fixture(scope="session")
def vehicle():
    import jaxdrift

    return jaxdrift.VehicleParams()
