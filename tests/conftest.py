"""Shared test set-up: float64 with strict promotion, and compiled functions shared
across tests so each is traced once per session."""

import os

import jax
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
