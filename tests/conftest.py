"""Shared test set-up: float64 with strict promotion, one persistent compilation cache for
the whole session, and compiled functions shared across tests so each is traced once per
session."""

import os
import shutil
import tempfile

import jax
import pytest

# Minimum-time bounds (IPOPT, seconds per distinct vehicle) are off for the suite's studies and
# runs, subprocesses included; tests/test_gap.py turns them on where it checks them.
os.environ.setdefault("JAXDRIFT_BOUND", "off")
# Tiny test chunks would teach the user's step-cost calibration nothing true.
os.environ.setdefault("JAXDRIFT_CALIBRATION", "off")

# One persistent XLA cache for the session: this process and every process the suite starts
# (CLI runs, study workers, Dask workers, notebook kernels) inherit it through the engine's
# own variable, so each compiled shape is compiled once per session and loaded wherever it
# recurs. A closed loop costs 10-30 s to compile and the suite starts dozens of processes
# that drive one. A folder of its own per session: a run from a fresh clone is measured as
# it is, and the user's cache (~/.cache/jaxdrift/xla) is neither read nor filled. Set
# JAXDRIFT_XLA_CACHE=DIR to keep one across runs (or =off to compile everywhere).
_SESSION_CACHE = None
if not os.environ.get("JAXDRIFT_XLA_CACHE"):
    _SESSION_CACHE = tempfile.mkdtemp(prefix="jaxdrift-test-xla-")  # mode 0700
    os.environ["JAXDRIFT_XLA_CACHE"] = _SESSION_CACHE

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

if os.environ["JAXDRIFT_XLA_CACHE"].lower() != "off":
    from jaxdrift.storage.cache import enable_compilation_cache

    enable_compilation_cache(os.environ["JAXDRIFT_XLA_CACHE"])


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long end-to-end runs (opt-in: -m slow)")


def pytest_unconfigure(config):
    # Under pytest-xdist the workers inherit the folder from the controller that made it
    # (their _SESSION_CACHE is None), so only the controller removes it, after them all.
    if _SESSION_CACHE and not hasattr(config, "workerinput"):
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def vehicle():
    import jaxdrift

    return jaxdrift.VehicleParams()


@pytest.fixture(scope="session")
def xla_cache():
    """The session's compilation cache folder (None when the suite runs with it off)."""
    from jaxdrift.storage.cache import default_cache_dir

    return default_cache_dir()
