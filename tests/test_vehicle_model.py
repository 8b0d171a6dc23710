"""The vehicle model as a value: registry, the default model bit for bit, every model
against finite differences and closed forms, and the tyre force past 90 degrees."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrift.params import VehicleParams
from jaxdrift.vehicle.model import (
    KINEMATICS,
    STATE_NAMES,
    VehicleModel,
    model_from_name,
    registered_models,
)
from jaxdrift.vehicle.tires import TIRES

REFERENCE = Path(__file__).parent / "data" / "default_model_reference.npz"


def _reference_module():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "studies" / "benchmarks" / "model_reference.py"
    spec = importlib.util.spec_from_file_location("model_reference", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def reference_module():
    return _reference_module()


@pytest.mark.parametrize("kinematics", ["paper", "exact"])
def test_default_model_is_bit_for_bit_what_it_was(kinematics, reference_module):
    # Recorded (studies/benchmarks/model_reference.py functions) before the model became a
    # value; the Fiala tyre and both speed equations must give the very same bits where the
    # numerics' scope (CPU architecture, XLA's instruction set, jax/jaxlib) is the one the
    # record states, and agree within the script's SCOPE_RTOL elsewhere.
    # The one change on purpose is the tyre force past 90 deg of slip: a control period
    # that ends there is left out (one state in 156 does, sliding in the exact model).
    mr = reference_module
    ref = dict(np.load(REFERENCE))
    assert mr.recorded_scope(ref) is not None, "the reference must state its scope"
    X, _ = mr.reference_points()
    assert len(X) == 156
    mode, failures = mr.compare_functions(ref, mr.model_functions(kinematics), kinematics)
    assert not failures, f"compared {mode}: " + "; ".join(failures)


def test_the_scope_tolerance_holds_on_another_instruction_set_and_catches_a_change(
    reference_module,
):
    # Another CPU is another instruction set: capping XLA's (an x86-64 host then compiles
    # SSE4.2 code, as a machine without AVX would) takes the tolerance path, which must
    # pass, while a change of 1e-10 in one linearisation entry must not.
    mr = reference_module
    ref = dict(np.load(REFERENCE))
    scope = mr.recorded_scope(ref)
    if scope["machine"] not in ("x86_64", "amd64") or scope["isa"] == "SSE4_2":
        pytest.skip("the cap to SSE4.2 is another instruction set on x86-64 hosts above it")
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_max_isa=SSE4_2", "JAX_PLATFORMS": "cpu"}
    script = Path(__file__).resolve().parents[1] / "studies" / "benchmarks" / "model_reference.py"
    out = subprocess.run(
        [sys.executable, str(script), "verify", str(REFERENCE)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"within 1e-12 (isa: {scope['isa']} -> SSE4_2): 0 fail" in out.stdout, out.stdout
    got = {k: v for k, v in ref.items() if k.startswith("paper/")}
    A = got["paper/A"] = got["paper/A"].copy()
    A[3].flat[np.argmax(np.abs(A[3]))] *= 1 + 1e-10
    moved = {**ref, mr.SCOPE_KEY: np.array(json.dumps({**scope, "isa": "elsewhere"}))}
    mode, failures = mr.compare_functions(moved, got, "paper")
    assert mode.startswith("within") and len(failures) == 1
    assert failures[0].startswith("paper/A: 1.00e-10 of a point's largest entry > 1e-12")
    from jaxdrift.storage.scope import numerics_scope

    here = {**ref, mr.SCOPE_KEY: np.array(json.dumps(numerics_scope()))}
    assert mr.compare_functions(here, got, "paper")[1] == [
        "paper/A: 1 of 5616 elements differ in their bits"
    ]


def test_registry_names_every_model_and_refuses_unknown_ones():
    assert set(TIRES) == {"fiala", "magic_formula"} and set(KINEMATICS) == {"paper", "exact"}
    assert {m.name for m in registered_models()} == {f"{t}/{k}" for t in TIRES for k in KINEMATICS}
    assert model_from_name("magic_formula/exact") == VehicleModel("magic_formula", "exact")
    assert model_from_name("fiala") == VehicleModel() == VehicleParams().model
    assert hash(VehicleModel("fiala", "exact")) == hash(model_from_name("fiala/exact"))
    with pytest.raises(ValueError, match="tire = 'brush' is unknown; allowed: fiala, magic"):
        VehicleModel(tire="brush")
    with pytest.raises(ValueError, match="kinematics = 'exakt' is unknown; allowed: paper"):
        VehicleModel(kinematics="exakt")
    with pytest.raises(ValueError, match="VehicleParams.model"):
        VehicleParams(model="fiala")
    assert VehicleModel.index("beta") == 5 and STATE_NAMES[VehicleModel.index("v")] == "v"
    assert VehicleModel.bounded_index() == (3, 4, 5)
    with pytest.raises(ValueError, match="allowed: X, Y, psi, v, r, beta"):
        VehicleModel.index("vy")


def test_each_model_is_its_own_compiled_graph():
    # The model is static: same leaves, another tree structure, so jit traces it anew.
    a, b = VehicleParams(), VehicleParams(model=VehicleModel("magic_formula"))
    assert len(jax.tree_util.tree_leaves(a)) == len(jax.tree_util.tree_leaves(b))
    assert jax.tree_util.tree_structure(a) != jax.tree_util.tree_structure(b)
    traced = []

    @jax.jit
    def f(x, u, p):
        traced.append(p.model)
        return p.model.dynamics(x, u, p)

    x, u = jnp.array([0, 0, 0, 3.0, 1.0, 0.2]), jnp.array([0.5, 0.1])
    for p in (a, b, a, b):
        f(x, u, p)
    assert traced == [a.model, b.model]


def _states(n, seed):
    """Smooth-region states for finite differences: away from the low-speed blend and
    the drive/brake limits (kinks of the vector field by design)."""
    rng = np.random.default_rng(seed)
    X = np.column_stack(
        [
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-3, 3, n),
            rng.uniform(1.5, 8.0, n),
            rng.uniform(-3, 3, n),
            rng.uniform(-0.6, 0.6, n),
        ]
    )
    U = np.column_stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-0.4, 0.4, n)])
    return X, U


MODELS = registered_models()


@pytest.mark.parametrize("model", MODELS, ids=[m.name for m in MODELS])
def test_jacobian_matches_central_differences(model):
    p = VehicleParams(mu=0.7, mf_sliding=0.85, mf_E=0.3, model=model)
    X, U = _states(24, seed=3)
    f = jax.jit(lambda x, u: model.dynamics(x, u, p))
    jac = jax.jit(jax.jacfwd(lambda x, u: model.dynamics(x, u, p), argnums=(0, 1)))
    h = 1e-6
    worst = 0.0
    for x, u in zip(X, U, strict=True):
        A, B = (np.asarray(m) for m in jac(x, u))
        z = np.concatenate([x, u])
        fd = np.empty((6, 8))
        for j in range(8):
            e = np.zeros(8)
            e[j] = h
            hi, lo = z + e, z - e
            fd[:, j] = (np.asarray(f(hi[:6], hi[6:])) - np.asarray(f(lo[:6], lo[6:]))) / (2 * h)
        an = np.concatenate([A, B], axis=1)
        scale = np.maximum(np.abs(an), 1.0)
        worst = max(worst, float(np.max(np.abs(an - fd) / scale)))
    assert worst < 2e-5, worst


def _steady_turn(model, v, R, p):
    """``(beta, delta, a_cmd)`` of a steady turn of radius ``R`` at speed ``v`` (Newton on
    the v, r and beta rows of the model's own vector field, r held at v / R)."""
    r = v / R

    def rows(z):
        x = jnp.array([0.0, 0.0, 0.0, v, r, z[0]])
        return model.dynamics(x, jnp.array([z[2], z[1]]), p)[3:]

    z = jnp.array([0.0, (p.lf + p.lr) / R, 0.05])
    J = jax.jit(jax.jacfwd(rows))
    rows_j = jax.jit(rows)
    for _ in range(30):
        z = z - jnp.linalg.solve(J(z), rows_j(z))
    assert float(jnp.max(jnp.abs(rows_j(z)))) < 1e-10
    return np.asarray(z)


@pytest.mark.parametrize("model", MODELS, ids=[m.name for m in MODELS])
def test_steady_cornering_matches_the_linear_single_track_closed_form(model):
    # At small lateral acceleration every tyre is its cornering stiffness, so the steady
    # steering angle is delta = L/R + K a_y with K = m/L (lr/C_f - lf/C_r) (an understeering
    # car: the rear's stiffness per unit load above the front's).
    p = VehicleParams(mu=0.8, c_alpha_f=2.0, c_alpha_r=2.7, mf_sliding=0.8, model=model)
    L, m, g = float(p.lf + p.lr), float(p.m), float(p.g)
    C_f, C_r = 2.0 * m * g * float(p.lr) / L, 2.7 * m * g * float(p.lf) / L
    K = m / L * (float(p.lr) / C_f - float(p.lf) / C_r)
    for v, R in ((2.0, 20.0), (3.0, 30.0)):
        beta, delta, _ = _steady_turn(model, v, R, p)
        a_y = v * v / R
        assert delta - L / R == pytest.approx(K * a_y, rel=0.03)
        # and the rear slip is what carries the rear's share of the lateral force
        assert beta - float(p.lr) * v / R / v == pytest.approx(
            -m * a_y * float(p.lf) / L / C_r, rel=0.03
        )


@pytest.mark.parametrize("tire", list(TIRES))
def test_force_past_90_degrees_opposes_the_sliding_velocity(tire):
    # A tyre at slip alpha slides with lateral velocity ~ sin(alpha) in its own frame; the
    # force must oppose it at every angle, and be odd in alpha.
    p = VehicleParams(mu=0.8, mf_sliding=0.8, model=VehicleModel(tire))
    law = p.model.tire_law
    from jaxdrift.vehicle.ops import JAX

    def Fy(deg):
        return float(law.lateral(JAX, jnp.radians(deg), 10.0, 0.0, p.mu, p.c_alpha_r, p))

    for deg in (1.0, 30.0, 89.0, 91.0, 135.0, 179.0):
        assert Fy(deg) < 0.0 and Fy(-deg) == pytest.approx(-Fy(deg), rel=1e-12), deg
    # past 90 deg the tyre slides fully: the sliding force, continuous through 90 deg
    sliding = 0.8 * 8.0 if tire == "magic_formula" else 8.0
    for deg in (91.0, 135.0, 179.0):
        assert Fy(deg) == pytest.approx(-sliding, rel=1e-9), deg
    assert Fy(89.999) == pytest.approx(-sliding, rel=1e-4)


def test_magic_formula_defaults_share_the_fialas_stiffness_and_peak():
    from jaxdrift.vehicle.ops import JAX
    from jaxdrift.vehicle.tires import fiala, magic_formula

    alphas = jnp.radians(jnp.linspace(0.0, 89.9, 4000))

    def force(law, a, p):
        return law.lateral(JAX, a, 10.0, 3.0, p.mu, p.c_alpha_f, p)

    for sliding in (1.0, 0.9, 0.75):
        p = VehicleParams(mu=0.8, mf_sliding=sliding)
        cap = float(np.sqrt((0.8 * 10.0) ** 2 - 3.0**2))
        slope = [float(jax.grad(force, argnums=1)(law, 0.0, p)) for law in (fiala, magic_formula)]
        assert slope[1] == pytest.approx(slope[0], rel=1e-12) == -float(p.c_alpha_f) * 10.0
        mf = -np.asarray(jax.vmap(force, in_axes=(None, 0, None))(magic_formula, alphas, p))
        if sliding < 1.0:  # a peak at finite slip equal to the Fiala's, then the fall-off
            assert mf.max() == pytest.approx(cap, rel=1e-6)
            assert 0.0 < alphas[mf.argmax()] < np.radians(60)
            assert mf[-1] == pytest.approx(sliding * cap, rel=3e-3)  # 89.9 deg: near the limit
        else:  # no fall-off: rising to the Fiala's peak at 90 deg
            assert np.all(np.diff(mf) >= 0) and mf[-1] == pytest.approx(cap, rel=1e-3)
