"""A run's laps as a film: the car on the track, its path coloured by sideslip as it is
driven, the sustained-drift samples marked when the car reaches them, earlier laps of the
film faded beneath the lap being driven, and, for a run recorded with its plans
(``jaxdrift run --record-plans``), the controller at each step: the plan it made over its
horizon and the local safe set that held the plan's end (:mod:`jaxdrift.analysis.plans`).

:func:`animate_laps` builds the animation (``matplotlib.animation.FuncAnimation``) and
:func:`save_animation` writes it with a writer matplotlib already has: ``.gif`` through
``PillowWriter`` (Pillow is a matplotlib dependency, nothing to install), ``.mp4`` through
``FFMpegWriter`` only when an ``ffmpeg`` executable is found.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation
from matplotlib.patches import Polygon

from jaxdrift.plotting.style import DRIFT_MARK, GRIP
from jaxdrift.plotting.track import draw_track, track_outline

SIDESLIP_MAP = "viridis"  # as plotting.explorer's lap on the track
PLAN_COLOUR = "#d9822b"  # orange: apart from viridis' blues and greens, and from DRIFT_MARK
WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}


class AnimationError(ValueError):
    """The animation cannot be made as asked (a lap not driven, a writer missing)."""


def lap_samples(ds, laps) -> dict:
    """The valid samples of ``laps`` of a run, in driving order, as 1-D arrays: ``X``,
    ``Y``, ``psi`` (rad), ``v`` (m/s), ``beta_deg``, ``drift`` (sustained drift, bool),
    ``lap``, ``t`` (s since the first sample shown), ``t_lap`` (s since its lap began) and
    ``step`` (its index in its lap)."""
    have = [int(k) for k in ds["lap"].values]
    twice = next((k for i, k in enumerate(laps) if k in laps[:i]), None)
    if twice is not None:
        raise AnimationError(
            f"lap {twice} is listed twice in laps {list(laps)}; give each lap once"
        )
    missing = [k for k in laps if k not in have]
    if missing:
        raise AnimationError(f"lap {missing[0]} is not in the run (laps {have[0]}-{have[-1]})")
    out = {k: [] for k in ("X", "Y", "psi", "v", "beta_deg", "drift", "lap", "step")}
    dt = float(ds.attrs.get("Ts", 0.05))
    for k in laps:
        lap = ds.sel(lap=k)
        ok = np.asarray(lap["valid"].values).astype(bool)
        if not ok.any():
            raise AnimationError(f"lap {k} was not driven (the run stopped before it)")
        for name in ("X", "Y", "psi", "v"):
            out[name].append(np.asarray(lap[name].values, dtype=float)[ok])
        out["beta_deg"].append(np.degrees(np.asarray(lap["beta"].values, dtype=float)[ok]))
        drift = lap["sustained_drift"].values if "sustained_drift" in lap else np.zeros(ok.size)
        out["drift"].append(np.asarray(drift).astype(bool)[ok])
        out["lap"].append(np.full(int(ok.sum()), k))
        out["step"].append(np.flatnonzero(ok))
    out = {k: np.concatenate(v) for k, v in out.items()}
    out["t"] = np.arange(out["X"].size) * dt
    out["t_lap"] = out["step"] * dt
    return out


def lap_span(laps) -> str:
    """``7-8`` for laps that follow each other, ``3+7`` for others, ``7`` for one lap: the
    film's title and file name (``3-7`` would claim laps 4 to 6)."""
    laps = [int(k) for k in laps]
    if len(laps) > 1 and laps == list(range(laps[0], laps[0] + len(laps))):
        return f"{laps[0]}-{laps[-1]}"
    return "+".join(map(str, laps))


def _car(x, y, psi, length, width):
    """Corners of the car's body, a rectangle of ``length`` x ``width`` about (x, y)."""
    c, s = math.cos(psi), math.sin(psi)
    # a pointed nose: which way the car faces, against which way it moves
    local = np.array([[0.5, 0.5], [0.68, 0.0], [0.5, -0.5], [-0.5, -0.5], [-0.5, 0.5]])
    local = local * [length, width]
    return np.column_stack(
        [x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]]
    )


def animate_laps(ds, laps, track=None, max_frames=300, fps=20, vmax=None, car_length=None, dpi=72):
    """The car driving ``laps`` of the run ``ds``.

    Args:
        ds: a run Dataset (dims ``lap``, ``step``), e.g. ``run.nc``.
        laps: lap numbers, driven one after the other (e.g. ``[7, 8]``).
        track: the run's track (default: the one ``ds`` names).
        max_frames: at most this many frames: every ``stride``-th sample past it.
        fps: frames per second of the film (the title says how much faster than real time).
        vmax: top of the sideslip colour scale, deg (default: the laps' peak |beta|).
        car_length: drawn length of the car, m (default: 1.4 x its wheelbase lf + lr, or
            4.5 % of the track's size where that is larger; the legend says how much).
        dpi: the film's resolution (the frames are drawn at it).

    Returns:
        ``(fig, anim, art)``; ``art["frames"]`` the sample index of each frame,
        ``art["update"](i)`` draws frame ``i`` (what the writer calls), ``art["samples"]``
        the :func:`lap_samples`; with recorded plans, ``art["plans"]`` the plan's and the
        safe set's positions of every sample (``plan_X``, ``plan_Y``: ``(n, N+1)``;
        ``ss_X``, ``ss_Y``: ``(n, M)``), drawn as ``art["plan"]`` and ``art["safe_set"]``.
    """
    from jaxdrift.analysis import plans
    from jaxdrift.analysis.study_view import track_of

    laps = [int(k) for k in laps]
    whole = isinstance(max_frames, int | np.integer) and not isinstance(max_frames, bool)
    if not whole or max_frames < 2:
        raise AnimationError(
            f"max_frames = {max_frames!r}; allowed: integer >= 2 (the first and the last sample)"
        )
    track = track if track is not None else track_of(ds)
    d = lap_samples(ds, laps)
    n = d["X"].size
    # Every stride-th sample, then the last (the film ends where the laps end): at most
    # ceil((n - 1) / stride) + 1 <= max_frames frames.
    stride = max(1, math.ceil((n - 1) / (max_frames - 1)))
    frames = np.append(np.arange(0, n - 1, stride), n - 1)
    centre, left, right = track_outline(track)
    xs, ys = np.concatenate([left[0], right[0]]), np.concatenate([left[1], right[1]])
    span = max(np.ptp(xs), np.ptp(ys))
    wheelbase = float(ds.attrs.get("lf", 0.16)) + float(ds.attrs.get("lr", 0.17))
    # A 1:10 car is 1-2 % of the track's size, a dot on screen: drawn larger, and said so.
    true_length = 1.4 * wheelbase
    if car_length is None:
        car_length = max(true_length, 0.045 * span)
    aspect = np.ptp(ys) / max(np.ptp(xs), 1e-9)
    fig, ax = plt.subplots(
        figsize=(9.0, float(np.clip(9.0 * aspect, 3.5, 8.0)) + 1.2), layout="constrained", dpi=dpi
    )
    art = {"track": draw_track(track, ax), "frames": frames, "samples": d}
    b = np.abs(d["beta_deg"])
    top = vmax if vmax is not None else max(float(b.max(initial=0.0)), 1.0)
    norm = plt.Normalize(0.0, top)
    # The whole path, faint, so the viewer sees where the car is going; then the driven part:
    # the lap under way in sideslip colours, the film's earlier laps as a grey line beneath
    # it (drawn over each other in colour, the laps hid one another).
    ax.plot(d["X"], d["Y"], "-", color="0.85", lw=1.0, zorder=1)
    lap_first = {k: int(np.flatnonzero(d["lap"] == k)[0]) for k in laps}
    art["past"] = ax.plot(
        [],
        [],
        "-",
        color="0.45",
        lw=1.0,
        alpha=0.7,
        zorder=1.5,
        label="earlier laps" if len(laps) > 1 else None,
    )[0]
    art["path"] = ax.scatter(
        d["X"][:1], d["Y"][:1], c=b[:1], cmap=SIDESLIP_MAP, norm=norm, s=6, zorder=2, linewidths=0
    )
    moving = ["past", "path", "drift", "car", "velocity", "text"]
    if plans.has_plans(ds):
        got = {"plan_X": [], "plan_Y": [], "ss_X": [], "ss_Y": []}
        for k in laps:
            rows = d["step"][d["lap"] == k]
            for key, arr in zip(
                got, (*plans.plan_positions(ds, k), *plans.safe_set_points(ds, k)), strict=True
            ):
                got[key].append(arr[rows])
        art["plans"] = {key: np.concatenate(v) for key, v in got.items()}
        horizon = art["plans"]["plan_X"].shape[1] - 1
        art["safe_set"] = ax.scatter(
            [],
            [],
            marker="s",
            s=16,
            facecolors="none",
            edgecolors=GRIP,
            linewidths=0.8,
            zorder=3.5,
            label="local safe set",
        )
        art["plan"] = ax.plot(
            [], [], "-o", color=PLAN_COLOUR, lw=1.3, ms=2.2, zorder=7, label=f"plan (N = {horizon})"
        )[0]
        moving += ["safe_set", "plan"]
    art["drift"] = ax.scatter(
        [],
        [],
        s=22,
        facecolors="none",
        edgecolors=DRIFT_MARK,
        linewidths=0.8,
        zorder=3,
        label="sustained drift",
    )
    car_label = f"car (drawn {car_length / true_length:.2g}x size)"
    art["car"] = ax.add_patch(
        Polygon(
            _car(d["X"][0], d["Y"][0], d["psi"][0], car_length, 0.5 * car_length),
            closed=True,
            fc="0.15",
            ec="white",
            lw=0.8,
            zorder=5,
            label=car_label,
        )
    )
    # the velocity's direction, psi + beta: the angle between it and the nose is the sideslip
    art["velocity"] = ax.plot(
        [],
        [],
        "-",
        color=DRIFT_MARK,
        lw=2.0,
        zorder=6,
        label=r"velocity direction ($\psi + \beta$)",
    )[0]
    art["text"] = ax.text(
        0.02,
        0.98,
        "",
        transform=ax.transAxes,
        va="top",
        ha="left",
        fontsize=9,
        family="monospace",
        bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="0.6", alpha=0.85),
    )
    fig.colorbar(art["path"], ax=ax, pad=0.02, label=r"sideslip $|\beta|$ (deg)")
    ax.legend(fontsize=8, loc="upper right", ncol=2)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    dt = float(ds.attrs.get("Ts", 0.05))
    speedup = stride * dt * fps
    ax.set_title(f"lap{'s' if len(laps) > 1 else ''} {lap_span(laps)}", loc="left", fontsize=10)
    ax.set_title(f"{speedup:.2g}x real time", loc="right", fontsize=8)
    xy = np.column_stack([d["X"], d["Y"]])

    lap_time = {
        k: float(ds["lap_time"].sel(lap=k)) if "lap_time" in ds else float("nan") for k in laps
    }

    def update(i):
        k = int(frames[i])
        a = lap_first[int(d["lap"][k])]
        art["past"].set_data(d["X"][: a + 1], d["Y"][: a + 1])
        art["path"].set_offsets(xy[a : k + 1])
        art["path"].set_array(b[a : k + 1])
        art["drift"].set_offsets(xy[a : k + 1][d["drift"][a : k + 1]].reshape(-1, 2))
        if "plans" in art:
            p = art["plans"]
            art["plan"].set_data(p["plan_X"][k], p["plan_Y"][k])
            ss = np.column_stack([p["ss_X"][k], p["ss_Y"][k]])
            art["safe_set"].set_offsets(ss[np.isfinite(ss).all(1)].reshape(-1, 2))
        art["car"].set_xy(_car(d["X"][k], d["Y"][k], d["psi"][k], car_length, 0.5 * car_length))
        heading = d["psi"][k] + math.radians(d["beta_deg"][k])
        reach = 1.6 * car_length
        art["velocity"].set_data(
            [d["X"][k], d["X"][k] + reach * math.cos(heading)],
            [d["Y"][k], d["Y"][k] + reach * math.sin(heading)],
        )
        # the time in the lap under way (and the lap's time): laps are compared by it
        total = lap_time[int(d["lap"][k])]
        of = f" of {total:.2f} s" if math.isfinite(total) else ""
        art["text"].set_text(
            f"lap {d['lap'][k]:>3d}  t = {d['t_lap'][k]:6.2f} s{of}\n"
            f"v = {d['v'][k]:5.2f} m/s  beta = {d['beta_deg'][k]:+6.1f} deg"
            + ("  DRIFT" if d["drift"][k] else "")
        )
        return tuple(art[m] for m in moving)

    update(0)
    _freeze(fig, [art[m] for m in moving])
    art["update"] = update
    anim = animation.FuncAnimation(
        fig, update, frames=len(frames), interval=1000.0 / fps, blit=False, repeat=False
    )
    return fig, anim, art


def _freeze(fig, moving):
    """Draw everything but ``moving`` once, as an image behind the axes: a frame then draws
    the moving artists only, not the track, ticks, legend and colour bar again (text layout
    was ~0.4 s of every frame on two cores)."""
    fig.canvas.draw()
    fig.set_layout_engine("none")  # the layout is fixed from here on
    for a in moving:
        a.set_visible(False)
    fig.canvas.draw()
    still = np.asarray(fig.canvas.buffer_rgba()).copy()
    for ax in fig.axes:
        for child in ax.get_children():
            if child not in moving:
                child.set_visible(False)
    for a in moving:
        a.set_visible(True)
    fig.figimage(still, xo=0, yo=0, origin="upper", zorder=-1)


def writer_for(path, fps=20):
    """The matplotlib writer of ``path``'s suffix; :class:`AnimationError` naming what to do
    when it cannot be had (``.mp4`` without ffmpeg, an unknown suffix)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise AnimationError(
                "an .mp4 needs ffmpeg, which is not on PATH (matplotlib's "
                "FFMpegWriter runs it); write a .gif instead (PillowWriter, "
                "nothing to install) or install ffmpeg"
            )
        return animation.FFMpegWriter(fps=fps, codec="h264", extra_args=["-pix_fmt", "yuv420p"])
    raise AnimationError(f"{suffix or path!r}: an animation is written as .gif or .mp4")


def save_animation(anim, path, fps=20, dpi=None, progress=None) -> Path:
    """Write ``anim`` to ``path`` (``.gif`` or ``.mp4``, see :func:`writer_for`) at the
    figure's dpi (``animate_laps(dpi=...)``: its still parts are an image of that size);
    ``progress(i, n)`` is called per frame."""
    import os
    import uuid

    path = Path(path)
    writer = writer_for(path, fps)  # before any frame is drawn: a missing writer costs nothing
    path.parent.mkdir(parents=True, exist_ok=True)
    # The writers open the name they are given, following a link found there: they write a
    # new file of ours (same suffix, for the format), renamed over the name once complete.
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}{path.suffix}")
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644))
    try:
        anim.save(tmp, writer=writer, dpi=dpi, progress_callback=progress)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


__all__ = [
    "AnimationError",
    "animate_laps",
    "lap_samples",
    "lap_span",
    "save_animation",
    "writer_for",
]
