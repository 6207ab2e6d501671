"""Localization metrics, hloc/ACE convention: a failed query counts as an infinite
error; it is never dropped from a median or a recall."""

from __future__ import annotations

from itertools import pairwise

import numpy as np

from splatloc_rt.geometry import pose_error

THRESHOLDS: tuple[tuple[float, float], ...] = (
    (0.01, 1.0),
    (0.02, 2.0),
    (0.05, 5.0),
    (0.10, 5.0),
)
"""(metres, degrees) recall thresholds: 1cm/1deg, 2cm/2deg, 5cm/5deg, 10cm/5deg."""


VIEW_BIN_THRESHOLD: tuple[float, float] = (0.05, 5.0)
"""Recall threshold of the viewpoint bins (5cm/5deg) and of a wrong pose."""

TARGET_BOX: tuple[float, float] = (3.0, 30.0)
"""Issue 12's target, (scale ratio, degrees): >= 90 % in every bin with both a
scale ratio and an angle change within these. A scale bin counts every angle, so
the marginal rows mix frames inside and outside it; the "target" rows cross the
two."""


def within(t_err_m, r_err_deg, threshold: tuple[float, float] | None = None):
    """Errors (scalars or arrays; inf for a failure) within ``threshold`` (metres,
    degrees; inclusive), by default :data:`VIEW_BIN_THRESHOLD`: the one rule behind
    every recall and every right / wrong count (an accepted pose outside it is a
    wrong one)."""
    tm, rd = VIEW_BIN_THRESHOLD if threshold is None else threshold
    return (np.asarray(t_err_m) <= tm) & (np.asarray(r_err_deg) <= rd)


def threshold_name(t_m: float, r_deg: float) -> str:
    return f"{round(t_m * 100):d}cm_{r_deg:g}deg"


def summarize(t_err_m: np.ndarray, r_err_deg: np.ndarray) -> dict[str, float]:
    """Median errors and recalls over all queries (failures = inf).

    Returns ``median_t_cm``, ``median_r_deg`` (inf when half or more failed),
    ``recall_<t>cm_<r>deg`` in [0, 1], ``localized`` (share with finite error) and
    ``queries``.
    """
    t = np.asarray(t_err_m, np.float64)
    r = np.asarray(r_err_deg, np.float64)
    if t.shape != r.shape or t.ndim != 1:
        raise ValueError(f"errors must be two (N,) arrays, got {t.shape}, {r.shape}")
    if np.any(np.isnan(t)) or np.any(np.isnan(r)) or np.any(t < 0) or np.any(r < 0):
        raise ValueError("errors must be >= 0; use inf (not NaN) for a failed query")
    n = len(t)
    out: dict[str, float] = {"queries": n}
    if n == 0:
        raise ValueError("no queries to summarize")
    out["median_t_cm"] = float(np.median(t)) * 100.0
    out["median_r_deg"] = float(np.median(r))
    for th in THRESHOLDS:
        out[f"recall_{threshold_name(*th)}"] = float(np.mean(within(t, r, th)))
    out["localized"] = float(np.mean(np.isfinite(t) & np.isfinite(r)))
    return out


def format_summary(s: dict[str, float]) -> str:
    """One human line: medians, recalls and the localization rate."""
    parts = []
    for tm, rd in THRESHOLDS:
        name = threshold_name(tm, rd)
        parts.append(f"{name.replace('_', '/')} {100 * s['recall_' + name]:.1f}%")
    return (
        f"median {s['median_t_cm']:.2f} cm / {s['median_r_deg']:.3f} deg; "
        f"recall {', '.join(parts)}; "
        f"localized {100 * s['localized']:.1f}% of {int(s['queries'])}"
    )


def is_right(result, true_cam_from_world: np.ndarray) -> bool:
    """A localize result is accepted and within :data:`VIEW_BIN_THRESHOLD` of the
    truth (the benchmarks' right / wrong count)."""
    if not result.success:
        return False
    return bool(within(*pose_error(result.cam_from_world, true_cam_from_world)))


def view_bins(
    t_err_m: np.ndarray,
    r_err_deg: np.ndarray,
    scale_log2: np.ndarray,
    angle_deg: np.ndarray,
    resolved: np.ndarray,
) -> list[dict]:
    """Recall at 5cm/5deg per viewpoint bin (scale ratio, then viewing angle), over
    the feasible frames of each bin; infeasible frames (no training view resolves
    ``FEASIBLE_FRACTION`` of their pixels within 2x) get a row of their own, where
    only wrong poses count.

    Each row: ``axis`` ("scale", "angle" or "infeasible"), ``bin`` label, ``frames``
    (feasible), ``correct``, ``wrong`` (accepted but off by more than the
    threshold), ``recall`` (correct / frames; NaN for an empty bin), the same over
    every frame of the bin, infeasible ones included (``frames_all``,
    ``recall_all``), and ``closer``/``farther`` frame counts for the scale rows.
    """
    # the generator's bin constants, from the one module of it that needs neither
    # numba nor scipy (the [eval] install has neither)
    from splatloc_train.synth.bins import ANGLE_BINS, FEASIBLE_FRACTION, SCALE_BINS

    t, r = np.asarray(t_err_m, np.float64), np.asarray(r_err_deg, np.float64)
    s = np.asarray(scale_log2, np.float64)
    a = np.asarray(angle_deg, np.float64)
    res = np.asarray(resolved, np.float64)
    if not t.shape == r.shape == s.shape == a.shape == res.shape or t.ndim != 1:
        raise ValueError(
            "view_bins needs five (N,) arrays, got "
            f"{[x.shape for x in (t, r, s, a, res)]}"
        )
    correct = within(t, r)
    wrong = np.isfinite(t) & ~correct
    feasible = (res >= FEASIBLE_FRACTION) & np.isfinite(s) & np.isfinite(a)
    ratio = np.exp2(np.abs(np.where(np.isfinite(s), s, 0.0)))

    def row(axis: str, label: str, m: np.ndarray, every: np.ndarray, **extra) -> dict:
        n, n_all = int(m.sum()), int(every.sum())
        return {
            "axis": axis,
            "bin": label,
            "frames": n,
            "correct": int((correct & m).sum()),
            "wrong": int((wrong & m).sum()),
            "recall": float((correct & m).sum() / n) if n else float("nan"),
            "frames_all": n_all,
            "recall_all": float((correct & every).sum() / n_all)
            if n_all
            else float("nan"),
            **extra,
        }

    known = np.isfinite(s) & np.isfinite(a)

    def bins(value: np.ndarray, edges: tuple[float, ...], unit: str):
        """(label, mask of every known frame in the bin, upper edge) per bin, the
        open last bin only when some frame is in it."""
        for lo, hi in pairwise((*edges, np.inf)):
            every = (value >= lo) & (value < hi) & known
            if np.isfinite(hi):
                yield f"{lo:g}-{hi:g}{unit}", every, hi
            elif every.any():
                yield f">{lo:g}{unit}", every, hi

    def sides(m: np.ndarray) -> dict:
        return {"closer": int((m & (s > 0)).sum()), "farther": int((m & (s < 0)).sum())}

    scale_bins = list(bins(ratio, SCALE_BINS, "x"))
    angle_bins = list(bins(a, ANGLE_BINS, "°"))
    rows = [
        row("scale", lb, feasible & e, e, **sides(feasible & e))
        for lb, e, _ in scale_bins
    ]
    rows += [row("angle", lb, feasible & e, e) for lb, e, _ in angle_bins]
    max_ratio, max_angle = TARGET_BOX
    box = np.zeros_like(feasible)
    for s_label, s_every, s_hi in scale_bins:
        for a_label, a_every, a_hi in angle_bins:
            if s_hi <= max_ratio and a_hi <= max_angle:
                every = s_every & a_every
                box |= every
                m = feasible & every
                rows.append(
                    row("target", f"{s_label}, {a_label}", m, every, **sides(m))
                )
    label = f"≤{max_ratio:g}x, ≤{max_angle:g}°"
    rows.append(row("target", label, feasible & box, box, **sides(feasible & box)))
    rows.append(row("infeasible", "infeasible", ~feasible, ~feasible))
    return rows
