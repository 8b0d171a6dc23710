"""What projecting a point onto the track costs, by the size of the track.

Run::

    python studies/benchmarks/bench_projection.py
    python studies/benchmarks/bench_projection.py --tracks fine80 studies/tracks/real/spielberg.toml

Every control step projects the car (window 3 m) and the MPC's plan (window 3 and 6 m) with
``Track._project_windowed``. On an imported circuit of ~800 pieces a search over every
segment, and the global search it falls back on, were most of a step's cost. Each track
is timed on 256 points (offsets up to 1 m off the centreline, guesses within 0.5 m of the
truth: the closed loop's case) and on the same points with every guess 20 m off (each
one falls back on the global search): the window search as the engine runs it (on a track
of more than ``geometry.GATHER_MIN`` segments it gathers the ``window_pieces`` segments
near the window), the same over every segment, and the global search alone. Figures are
us per point, median of 30 calls of the jitted, vmapped function after a compiling call.
``fine80`` is paper80 cut into 0.1 m pieces: an imported circuit's size, with paper80's
geometry, so the table needs no downloaded data.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from bench_assembly import median_s  # beside this script: the same timing

from jaxdrift.track import PAPER80_SEGMENTS, load_track, stadium, track_from_segments
from jaxdrift.track import paper80 as paper80_track

POINTS = 256


def fine80(piece: float = 0.1):
    lengths, kappas = [], []
    for ell, k in PAPER80_SEGMENTS:
        n = max(1, round(ell / piece))
        lengths += [ell / n] * n
        kappas += [k] * n
    return track_from_segments(lengths, kappas, name="fine80")


def named(spec: str):
    builtin = {"paper80": paper80_track, "stadium": stadium, "fine80": fine80}
    return builtin[spec]() if spec in builtin else load_track(spec)


def median_us(fn, *args) -> float:
    return median_s(fn, *args) / POINTS * 1e6


def rows(track, window: float):
    rng = np.random.default_rng(0)
    L = float(track.length)
    s = rng.uniform(0.0, L, POINTS)
    X, Y = track.frenet_to_xy(jnp.asarray(s), jnp.asarray(rng.uniform(-1.0, 1.0, POINTS)))
    near = jnp.asarray(np.mod(s + rng.uniform(-0.5, 0.5, POINTS), L))
    far = jnp.asarray(np.mod(s + 20.0, L))
    every = dataclasses.replace(track, window_pieces=0)

    def windowed(tr):
        return jax.jit(jax.vmap(lambda x, y, g: tr._project_windowed(x, y, g, window)))

    glob = jax.jit(jax.vmap(track._nearest_global))
    return [
        median_us(windowed(track), X, Y, near),
        median_us(windowed(every), X, Y, near),
        median_us(windowed(track), X, Y, far),
        median_us(glob, X, Y),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--tracks",
        nargs="+",
        default=["paper80", "stadium", "fine80"],
        help="paper80, stadium, fine80 or a track file",
    )
    ap.add_argument("--window", type=float, default=3.0)
    args = ap.parse_args()
    print(f"{POINTS} points, window {args.window:g} m; us per point (median of 30 calls)\n")
    print("| track | segments | gathered | window search | guesses 20 m off | global search |")
    print("|---|---:|---:|---:|---:|---:|")
    for spec in args.tracks:
        track = named(spec)
        cells = rows(track, args.window)
        gathered = track.window_pieces or "all"
        print(
            f"| {track.name} | {track.num_segments} | {gathered} | {cells[0]:.2f} "
            f"(every segment: {cells[1]:.2f}) | {cells[2]:.2f} | {cells[3]:.2f} |"
        )


if __name__ == "__main__":
    main()
