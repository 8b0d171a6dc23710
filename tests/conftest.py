"""Shared test set-up: float64 with strict promotion, and compiled functions shared
across tests so each is traced once per session."""

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long end-to-end runs (opt-in: -m slow)")


@pytest.fixture(scope="session")
def vehicle():
    import jaxdrift

    return jaxdrift.VehicleParams()
