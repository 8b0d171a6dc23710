"""What a boundary study's report says about how sure it is, from small made-up results (no
simulation): every evaluated point in ``boundary_points``, learners by name in
``boundary.csv``, a 1-D crossing with the digits its bracket supports, a warning for points
decided on the lap budget's last lap, and a 2-D figure whose round colours stay visible on
the map and whose line says what it is."""

import csv

import matplotlib
import numpy as np
import pytest
import xarray as xr

matplotlib.use("Agg")

from jaxdrift.report import boundary  # noqa: E402
from jaxdrift.sweep.spec import parse_spec  # noqa: E402

LAPS = 6


def _spec(out, sweep, resolution):
    return parse_spec(
        {
            "name": "b",
            "kind": "boundary",
            "track": "stadium",
            "laps": LAPS,
            "bound": False,
            "output": str(out),
            "sweep": sweep,
            "boundary": {
                "target": "drift_within",
                "budget": 64,
                "batch": 4,
                "resolution": resolution,
            },
        }
    )


def _result(axes: dict, first, learner, rounds):
    """A boundary Dataset as a study stores it: ``first`` drift lap per point (0: none)."""
    first = np.asarray(first)
    return xr.Dataset(
        {
            **{k: ("point", np.asarray(v, float)) for k, v in axes.items()},
            "target": ("point", (first > 0).astype(float)),
            "first_drift_lap": ("point", first),
            "laps_done": ("point", np.where(first > 0, first, LAPS)),
            "stop_reason": ("point", np.where(first > 0, "first_drift", "budget")),
        },
        coords={"round": ("point", np.asarray(rounds)), "learner": ("point", np.asarray(learner))},
        attrs={"slot_occupancy": 0.9, "samplers": "[]"},
    )


@pytest.fixture(scope="module")
def one_d(tmp_path_factory):
    """Two learners (controller.N x detector.t_d: names with a comma) over mu; each brackets
    its crossing by [0.5, 0.54] (0.04 wide) and the point below it drifted on the last lap."""
    out = tmp_path_factory.mktemp("one_d")
    spec = _spec(
        out,
        {"mu": {"range": [0.3, 0.9]}, "controller.N": [20, 40], "detector.t_d": [0.5]},
        {"mu": 0.01},
    )
    mu = [0.3, 0.5, 0.54, 0.9]
    first = [2, LAPS, 0, 0]
    ds = _result(
        {"mu": mu * 2, "controller.N": [20] * 4 + [40] * 4},
        first * 2,
        [0] * 4 + [1] * 4,
        [1, 2, 2, 1] * 2,
    )
    # written once: the tests read its files (a figure's PNG and PDF take seconds)
    return spec, ds, out, {p.name for p in boundary.write(spec, ds, out)}


def test_every_evaluated_point_is_a_row_of_boundary_points(one_d):
    spec, ds, out, names = one_d
    assert {"boundary_points.md", "boundary_points.csv"} <= names
    rows = list(csv.DictReader((out / "boundary_points.csv").open()))
    assert len(rows) == ds.sizes["point"] == 8
    row = rows[1]
    assert row["learner"] == "controller.N = 20, detector.t_d = 0.5"
    assert (row["mu"], row["round"], row["target"]) == ("0.5", "2", "1.0")
    assert (row["first drift lap"], row["stop reason"]) == (str(LAPS), "first_drift")
    assert row["decided on the last lap"] == "yes" and rows[0]["decided on the last lap"] == "no"
    assert rows[2]["first drift lap"] == ""  # no drift: empty, not 0


def test_boundary_csv_names_each_learner(one_d):
    spec, ds, out, _ = one_d
    rows = list(csv.reader((out / "boundary.csv").open()))
    assert rows[0] == ["learner", "line", "mu"]
    assert [r[0] for r in rows[1:]] == [
        "controller.N = 20, detector.t_d = 0.5",
        "controller.N = 40, detector.t_d = 0.5",
    ]
    assert float(rows[1][2]) == pytest.approx(0.52)


def test_the_crossing_has_the_digits_its_bracket_supports(one_d):
    spec, ds, out, _ = one_d
    md = (out / "boundary_summary.md").read_text()
    assert "| 0.52 (bracket [0.5, 0.54]) |" in md and "0.5200" not in md
    text = boundary.summary_text(spec, ds)
    assert "drift boundary (p = 0.5) at mu = 0.52 (bracket [0.5, 0.54])" in text
    # the CSV keeps the number in full, with its bracket
    (row, _) = list(csv.DictReader((out / "boundary_summary.csv").open()))
    assert float(row["crossing"]) == pytest.approx(0.52)
    assert (row["bracket low"], row["bracket high"]) == ("0.5", "0.54")


@pytest.mark.parametrize(
    ("width", "decimals"),
    [(0.04, 2), (0.004, 3), (0.1, 1), (0.06, 2), (30.0, 0), (float("nan"), 4)],
)
def test_decimals_follow_the_bracket(width, decimals):
    assert boundary.decimals_for(width) == decimals


def test_a_point_decided_on_the_last_lap_is_warned_about(one_d):
    spec, ds, out, _ = one_d
    md = (out / "boundary_summary.md").read_text()
    warning = (
        f"warning: controller.N = 20, detector.t_d = 0.5: 1 point decided on the budget's "
        f"last lap (first drift on lap {LAPS} of {LAPS}): mu = 0.5 (next to the "
        "crossing)"
    )
    assert warning in md and warning in boundary.summary_text(spec, ds)
    # the points drifting earlier or not at all raise none
    early = ds.assign(first_drift_lap=("point", np.where(ds.first_drift_lap == LAPS, 3, 0)))
    assert "last lap" not in boundary.summary_text(spec, early)


def _two_d(tmp_path):
    spec = _spec(
        tmp_path,
        {"mu": {"range": [0.4, 1.2]}, "lambda_x": {"range": [0.0, 1.0]}},
        {"mu": 0.05, "lambda_x": 0.1},
    )
    mu, lam = np.meshgrid(np.linspace(0.4, 1.2, 6), np.linspace(0.0, 1.0, 5), indexing="ij")
    mu, lam = mu.ravel(), lam.ravel()
    first = np.where(mu < 0.7 + 0.3 * lam, 3, 0)
    first[np.argmax(first)] = LAPS  # one decided on the last lap
    return spec, _result(
        {"mu": mu, "lambda_x": lam}, first, np.zeros(mu.size, int), np.repeat([1, 2, 3], 10)
    )


def test_the_2d_figure_keeps_late_rounds_visible_and_names_its_line(tmp_path):
    import matplotlib.pyplot as plt

    from jaxdrift.plotting.style import MAP

    spec, ds = _two_d(tmp_path)
    fig, ax = plt.subplots()
    ((_, _, _, art),) = boundary.draw(spec, ds, [ax])
    rounds = art["points"].to_rgba(art["points"].get_array())[:, :3]
    assert len({tuple(c) for c in rounds}) == 3
    # every round colour stands apart from every colour of the map (viridis's last rounds
    # were cividis's yellow: gone on the drift side)
    cmap = plt.get_cmap(MAP)(np.linspace(0, 1, 256))[:, :3]
    gap = np.linalg.norm(rounds[:, None, :] - cmap[None, :, :], axis=-1).min()
    assert gap > 0.4, gap
    texts = [t.get_text() for t in art["legend"].get_texts()]
    assert texts[0] == "drift boundary (p = 0.5)" and not any("level" in t for t in texts)
    assert f"decided on the last lap ({LAPS})" in texts and art["late"].get_offsets().shape[0] == 1
    plt.close(fig)
