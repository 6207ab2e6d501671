"""Rejection evaluation: how often does a localizer report a confident wrong pose?

Definitions are fixed here, before any number is looked at:

- a pose is *correct* within 5 cm / 5 deg of the ground truth, *wrong* otherwise;
- on the test split: wrong / accepted and wrong / all queries, with Clopper-Pearson 95 %
  intervals; recall = correct accepted / all queries (nothing is dropped);
- *must-reject* queries: the test split of another place (``splatloc-eval
  --must-reject DATA``) and frames made from the evaluated split (``--reject-synthetic
  N``): blank (one flat grey), noise (uniform random pixels), blur (Gaussian, sigma
  15-25 px), over-exposed (x4-x8, clipped) and under-exposed (x0.03-0.05, 8-bit
  quantized), each strength drawn per frame, so that N above the split's length gives
  new queries, not copies (until this round they were fixed, sigma 20, x6, x0.04, and
  the quick demo's 20-frame split counted each over-exposed frame twice). On
  another place, blank and noise frames every accepted pose is wrong, whatever its
  error. Blur and exposure keep the source frame's content, so there an accepted
  pose is wrong only when it is more than 5 cm / 5 deg off the source frame's ground
  truth, as on the test split (the first definition counted a right pose of an
  over-exposed frame as a wrong accept, and the confidence fit learnt to distrust
  right poses); the accepted count is reported beside the wrong one;
- the curve moves the ``min_confidence`` threshold with every other rule fixed, from
  the per-frame confidence and hypothesis error the eval records, so it is recomputed
  from ``frames.jsonl`` / ``rejects.jsonl`` by anyone;
- "legacy" is today's rule (>= 30 inliers, ratio >= 0.1, <= 2.5 px) recomputed from
  the same records (the same hypotheses, so the comparison isolates the rule).

``python -m splatloc_eval.rejection fit OUT...`` fits the confidence weights on eval
outputs (calibration scenes only); ``table OUT...`` prints the before/after table and
``plot OUT PNG`` draws the curve; :func:`report_section` is the demo's hook.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from splatloc_rt.accept import FEATURES, confidence_of

from .metrics import within

KINDS: tuple[str, ...] = ("blank", "noise", "blur", "overexposed", "underexposed")
"""Synthetic must-reject kinds, made from the evaluated split's frames."""
CONTENTLESS: tuple[str, ...] = ("blank", "noise")
"""Kinds whose pixels keep nothing of their source frame: no ground truth."""
OTHER = "other_place"
"""Kind of the frames of another place (``--must-reject``)."""
THRESHOLDS = np.round(np.linspace(0.0, 1.0, 41), 4)
"""min_confidence values of the curve."""


def perturb(rgb: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """One must-reject frame of ``kind`` from an RGB uint8 frame, its grey level,
    noise or strength drawn from ``rng``."""
    import cv2

    h, w = rgb.shape[:2]
    if kind == "blank":
        return np.full((h, w, 3), int(rng.integers(0, 256)), np.uint8)
    if kind == "noise":
        return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    if kind == "blur":
        return cv2.GaussianBlur(rgb, (0, 0), rng.uniform(15.0, 25.0))
    if kind == "overexposed":
        gain = rng.uniform(4.0, 8.0)
        return np.clip(rgb.astype(np.float32) * gain, 0, 255).astype(np.uint8)
    if kind == "underexposed":
        gain = rng.uniform(0.03, 0.05)
        return np.round(rgb.astype(np.float32) * gain).astype(np.uint8)
    raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def must_reject_items(seq, reject_seqs, n_synthetic: int, seed: int = 0) -> list[dict]:
    """Must-reject queries: every frame of each ``(name, Sequence)`` in
    ``reject_seqs`` and ``n_synthetic`` frames per :data:`KINDS` made from frames of
    ``seq`` spread over it. Each item: ``name``, ``kind``, ``camera``, ``T_wc``
    (ground truth of the source frame; None for another place and
    :data:`CONTENTLESS` kinds), ``device_T_wc`` (where the device stood: the source
    frame's pose, for a simulated IMU) and ``load()``."""
    items: list[dict] = []
    for src, s in reject_seqs:
        for i in range(len(s)):
            items.append(
                {
                    "name": f"{Path(src).name}/{s.names[i]}",
                    "kind": OTHER,
                    "camera": s.camera,
                    "T_wc": None,
                    "device_T_wc": s.T_wc[i],
                    "load": (lambda s=s, i=i: s[i].rgb),
                }
            )
    if n_synthetic:
        if n_synthetic < 1 or len(seq) == 0:
            raise ValueError("--reject-synthetic needs N >= 1 and a non-empty split")
        for k, kind in enumerate(KINDS):
            src = np.linspace(0, len(seq) - 1, n_synthetic).round().astype(int)
            for j, i in enumerate(src):
                items.append(
                    {
                        "name": f"{kind}/{j}/{seq.names[i]}",
                        "kind": kind,
                        "camera": seq.camera,
                        "T_wc": None if kind in CONTENTLESS else seq.T_wc[i],
                        "device_T_wc": seq.T_wc[i],
                        "load": (  # the same frame on every load
                            lambda i=i, kind=kind, key=(seed, k, j): perturb(
                                seq[i].rgb, kind, np.random.default_rng(key)
                            )
                        ),
                    }
                )
    return items


def evaluate_must_reject(
    localizer, items: list[dict], progress: bool = True, imu=None
) -> list[dict]:
    """Localize each must-reject item; one record per item (``accepted``,
    ``confidence``, ``ambiguous``, ``reason``, evidence, and the hypothesis error
    against the source frame's ground truth where it has one). ``imu``
    (:class:`.evaluate.SimulatedImu`): the gravity measured where the device
    stood."""
    from tqdm import tqdm

    from .evaluate import judged_fields

    out = []
    for it in tqdm(items, desc="must-reject", disable=not progress):
        T = it.get("device_T_wc")
        kw = {"gravity": imu(T) if T is not None else None} if imu else {}
        res = localizer.localize(it["load"](), it["camera"], **kw)
        rec = {"name": it["name"], "kind": it["kind"], "timings_ms": res.timings_ms}
        rec.update(judged_fields(res, it["T_wc"]))
        out.append(rec)
    return out


def _binomial_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p), summed in log space (no scipy: the [eval]
    install has none)."""
    i = np.arange(k, n + 1)
    logfact = np.concatenate([[0.0], np.cumsum(np.log(np.arange(1, n + 1)))])
    logc = logfact[n] - logfact[i] - logfact[n - i]
    with np.errstate(divide="ignore"):
        t = logc + i * np.log(p) + (n - i) * np.log1p(-p)
    m = t.max()
    return float(np.exp(m) * np.exp(t - m).sum()) if np.isfinite(m) else 0.0


def _solve_increasing(f, target: float) -> float:
    """The p in (0, 1) with f(p) = target for an increasing f (bisection to 1e-15)."""
    lo, hi = 0.0, 1.0
    for _ in range(52):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def clopper_pearson(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Exact two-sided (1 - alpha) interval of a binomial rate k / n: the p whose
    upper tail P(X >= k) is alpha / 2 and the p whose lower tail P(X <= k) is."""
    if n == 0:
        return float("nan"), float("nan")
    lo, hi = 0.0, 1.0
    if k > 0:
        lo = _solve_increasing(lambda p: _binomial_tail(k, n, p), alpha / 2)
    if k < n:  # P(X <= k) = 1 - P(X >= k + 1) falls to alpha / 2
        hi = _solve_increasing(lambda p: _binomial_tail(k + 1, n, p), 1 - alpha / 2)
    return lo, hi


def _floor_ok(recs: list[dict], opts) -> np.ndarray:
    """Today's three rules on the recorded hypotheses (no hypothesis: False)."""
    ok = []
    for r in recs:
        n = r["num_inliers"]
        ok.append(
            bool(r.get("has_hypothesis"))
            and n >= opts.min_inliers
            and n >= opts.min_inlier_ratio * max(r["num_matches"], 0)
            and r["reprojection_error_px"] <= opts.max_reprojection_error_px
        )
    return np.array(ok, bool)


def _arrays(recs: list[dict], opts, weights=None) -> dict[str, np.ndarray]:
    """Per-record arrays of the rule's inputs; ``weights``: the confidence those
    weights give the recorded evidence instead of the recorded confidence."""
    t = np.array([r["h_t_err_m"] for r in recs], float)
    r_ = np.array([r["h_r_err_deg"] for r in recs], float)
    if weights is None:
        conf = [r.get("confidence", 0.0) for r in recs]
    else:
        conf = [
            confidence_of(r["evidence"], weights) if r.get("evidence") else 0.0
            for r in recs
        ]
    return {
        "floor": _floor_ok(recs, opts),
        "amb": np.array([r.get("ambiguous", False) for r in recs], bool),
        "conf": np.array(conf, float),
        "correct": within(t, r_),
        "success": np.array([r["success"] for r in recs], bool),
    }


def _accepted(a: dict[str, np.ndarray], threshold: float) -> np.ndarray:
    """The rule on :func:`_arrays`: the floor, not ambiguous, confidence high enough."""
    return a["floor"] & ~a["amb"] & (a["conf"] >= threshold)


def _rate(k: int, n: int) -> dict:
    lo, hi = clopper_pearson(k, n)
    return {
        "k": int(k),
        "n": int(n),
        "rate": k / n if n else float("nan"),
        "ci95": [lo, hi],
    }


def rejection_summary(records: list[dict], rejects: list[dict], opts) -> dict:
    """Wrong accepts on the test split and per must-reject kind, today's rule
    ("legacy") beside the localizer's (``opts``: its LocalizerOptions), and the curve
    over ``min_confidence``."""
    a = _arrays(records, opts)
    n = len(records)
    out: dict = {"min_confidence": float(opts.min_confidence)}
    for rule, acc in (
        ("legacy", a["floor"]),
        ("new", a["success"]),
    ):
        wrong = int((acc & ~a["correct"]).sum())
        out[rule] = {
            "accepted": int(acc.sum()),
            "recall": float((acc & a["correct"]).mean()) if n else float("nan"),
            "wrong_per_accepted": _rate(wrong, int(acc.sum())),
            "wrong_per_query": _rate(wrong, n),
        }
    # the flag: how often it fired, and how often the flagged hypothesis was wrong
    out["ambiguous"] = {
        "flagged": int(a["amb"].sum()),
        "flagged_wrong": int((a["amb"] & ~a["correct"]).sum()),
        "legacy_wrong_flagged": int((a["floor"] & ~a["correct"] & a["amb"]).sum()),
    }
    kinds: dict = {}
    if rejects:
        b = _arrays(rejects, opts)
        kind = np.array([r["kind"] for r in rejects])
        for k in [OTHER, *KINDS, "all"]:
            m = np.ones(len(kind), bool) if k == "all" else kind == k
            if not m.any():
                continue
            kinds[k] = {
                rule: _rate(int((acc & m & ~b["correct"]).sum()), int(m.sum()))
                | {"accepted": int((acc & m).sum())}
                for rule, acc in (("legacy", b["floor"]), ("new", b["success"]))
            }
    out["must_reject"] = kinds
    curve = []
    for t in THRESHOLDS:
        acc = _accepted(a, t)
        wrong = int((acc & ~a["correct"]).sum())
        row = {
            "threshold": float(t),
            "recall": float((acc & a["correct"]).mean()) if n else float("nan"),
            "accepted": int(acc.sum()),
            "wrong": wrong,
            "wrong_per_accepted": wrong / acc.sum() if acc.sum() else 0.0,
        }
        if rejects:
            racc = _accepted(b, t) & ~b["correct"]
            row["must_reject_wrong"] = int(racc.sum())
            row["must_reject_rate"] = float(racc.mean())
        curve.append(row)
    out["curve"] = curve
    times = [r["timings_ms"].get("accept") for r in records + rejects]
    times = [x for x in times if x is not None]
    if times:
        out["accept_ms_median"] = float(np.median(times))
        out["accept_ms_p90"] = float(np.percentile(times, 90))
    return out


def _pct(d: dict) -> str:
    lo, hi = d["ci95"]
    if not d["n"]:
        return "–"
    return (
        f"{d['k']}/{d['n']} = {100 * d['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
    )


def format_rejection(s: dict) -> str:
    """The summary as Markdown: test split and must-reject kinds, legacy vs new."""
    lines = [
        "| | today's rule (legacy) | new rule |",
        "|---|---|---|",
        f"| test split recall 5cm/5° | {100 * s['legacy']['recall']:.1f} % | "
        f"{100 * s['new']['recall']:.1f} % |",
        f"| wrong / accepted (95 % CI) | {_pct(s['legacy']['wrong_per_accepted'])} | "
        f"{_pct(s['new']['wrong_per_accepted'])} |",
        f"| wrong / query | {_pct(s['legacy']['wrong_per_query'])} | "
        f"{_pct(s['new']['wrong_per_query'])} |",
    ]
    if "ambiguous" in s:
        amb = s["ambiguous"]
        lines.append(
            f"| flagged ambiguous (of them wrong) | – | {amb['flagged']} "
            f"({amb['flagged_wrong']}) |"
        )
    for k, v in s.get("must_reject", {}).items():
        cells = [
            f"{_pct(v[r])} ({v[r]['accepted']} accepted)" for r in ("legacy", "new")
        ]
        lines.append(f"| must-reject {k}: wrong accepts | {' | '.join(cells)} |")
    if "accept_ms_median" in s:
        lines.append(
            f"\naccept stage: median {s['accept_ms_median']:.1f} ms, "
            f"p90 {s['accept_ms_p90']:.1f} ms per frame"
        )
    return "\n".join(lines)


def write_rejection(out: Path, rejects: list[dict], summary: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "rejects.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rejects))


def load_run(out: Path | str) -> tuple[list[dict], list[dict]]:
    """(frames, must-reject records) of one ``splatloc-eval --out`` folder."""
    out = Path(out)

    def read(name: str) -> list[dict]:
        p = out / name
        if not p.is_file():
            return []
        return [json.loads(x) for x in p.read_text().splitlines() if x.strip()]

    return read("frames.jsonl"), read("rejects.jsonl")


def plot_curve(
    curves: dict[str, list[dict]], operating: float, path: Path | str
) -> Path:
    """Recall (test split) against wrong accepts, one line per run, as
    ``min_confidence`` moves; the operating point (``operating``) is marked. Left:
    wrong per accepted pose on the test split; right: must-reject accept rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, curve in curves.items():
        rec = [100 * c["recall"] for c in curve]
        for ax, key in zip(
            axes, ("wrong_per_accepted", "must_reject_rate"), strict=True
        ):
            if key not in curve[0]:
                continue
            x = [100 * c[key] for c in curve]
            (line,) = ax.plot(x, rec, marker=".", label=name)
            op = min(curve, key=lambda c: abs(c["threshold"] - operating))
            ax.plot(100 * op[key], 100 * op["recall"], "o", ms=10, mfc="none",
                    color=line.get_color())  # fmt: skip
    axes[0].set_xlabel("wrong among accepted, test split (%)")
    axes[1].set_xlabel("must-reject queries given a wrong pose (%)")
    for ax in axes:
        ax.axvline(1.0, color="grey", ls="--", lw=0.8)
        ax.set_ylabel("recall at 5cm/5° (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"moving min_confidence 0..1 (circle: operating point {operating:g})")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report_section(runs: dict[str, Path | str], png: Path | str, opts=None) -> str:
    """Markdown section for the demo report: the table of each ``splatloc-eval --out``
    folder in ``runs`` (name -> folder, evaluated with must-reject queries) and the
    curve, written to ``png``."""
    from splatloc_rt.localizer import LocalizerOptions

    opts = opts or LocalizerOptions()
    parts, curves = ["## Rejection: wrong poses\n"], {}
    for name, out in runs.items():
        frames, rejects = load_run(out)
        s = rejection_summary(frames, rejects, opts)
        curves[name] = s["curve"]
        parts += [f"### {name}\n", format_rejection(s), ""]
    plot_curve(curves, opts.min_confidence, png)
    parts.append(f"![recall vs wrong accepts]({Path(png).name})\n")
    return "\n".join(parts)


def _design(recs: list[dict]) -> np.ndarray:
    return np.array([[r["evidence"][f] for f in FEATURES] for r in recs], float)


SIGNS: dict[str, int] = {
    "log_inliers": 1,
    "inlier_ratio": 1,
    "coverage": 1,
    "second_ratio": -1,
    "keyframe_agreement": 1,
    "predicted_recall": 1,
    "retrieval_agrees": 1,
    "reprojection": -1,
}
"""The direction in which each feature may move the confidence (``fit_weights(...,
monotone=True)``): more inliers, a higher ratio, wider coverage or agreement never
lower it; a stronger second pose or larger residuals never raise it."""


def _probability(X: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The logistic of ``X @ w`` (clipped, as :func:`confidence_of` does)."""
    return 1 / (1 + np.exp(-np.clip(X @ w, -50, 50)))


def _newton(X, y, sw, pen, free) -> np.ndarray:
    """Weighted, L2-penalised logistic weights over the ``free`` columns (the others
    0), by Newton's method."""
    w = np.zeros(X.shape[1])
    Xf = X[:, free]
    for _ in range(50):
        p = _probability(X, w)
        g = Xf.T @ (sw * (p - y)) + pen[free] * w[free]
        H = (Xf * (sw * p * (1 - p))[:, None]).T @ Xf + np.diag(pen[free] + 1e-9)
        step = np.linalg.solve(H, g)
        w[free] -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


def fit_weights(
    positives_pool: list[dict],
    negatives: list[dict],
    l2: float = 0.1,
    negative_weight: float = 1.0,
    drop: tuple[str, ...] = (),
    monotone: bool = True,
) -> tuple[float, ...]:
    """Logistic (Platt) weights, intercept first: label 1 when the hypothesis is
    within 5 cm / 5 deg. ``positives_pool``: records with ground truth (both labels
    occur); ``negatives``: must-reject records (label 0 unless a blurred or exposed
    frame's hypothesis is right about its source frame). Only records with a
    hypothesis take part; a wrong one counts ``negative_weight`` times (a wrong pose
    is worse than none). ``drop``: :data:`FEATURES` left out of the model (weight
    0). ``monotone``: each weight keeps the sign :data:`SIGNS` gives it or is 0 (an
    active set: the most contrary weight is pinned at 0 and the fit repeated, a
    pinned one freed when the loss would fall by moving it its own way); unbounded,
    one room's fit gave more inliers a negative weight. Newton's method with an L2
    penalty on the weights."""
    unknown = sorted(set(drop) - set(FEATURES))
    if unknown:
        raise ValueError(f"cannot drop {unknown}: the features are {list(FEATURES)}")
    recs, y = [], []
    for r in every_try(positives_pool + negatives):
        if r.get("has_hypothesis") and r.get("evidence"):
            recs.append(r)
            y.append(float(within(r["h_t_err_m"], r["h_r_err_deg"])))
    X = np.c_[np.ones(len(recs)), _design(recs)]
    X[:, 1:] *= [f not in drop for f in FEATURES]  # a zero column fits weight 0
    y = np.array(y)
    sw = np.where(y > 0, 1.0, float(negative_weight))
    pen = np.full(X.shape[1], l2)
    pen[0] = 0.0
    sign = np.array([0] + [SIGNS[f] * monotone * (f not in drop) for f in FEATURES])
    free = np.ones(X.shape[1], bool)
    w = _newton(X, y, sw, pen, free)
    for _ in range(4 * len(FEATURES)):  # active set; each pass pins or frees one
        contrary = np.where(free, sign * w, 0.0)
        if contrary.min() < -1e-9:
            free[np.argmin(contrary)] = False
        else:
            p = _probability(X, w)
            gain = np.where(free, 0.0, -sign * (X.T @ (sw * (p - y))))
            if gain.max() <= 1e-6:
                break
            free[np.argmax(gain)] = True
        w = _newton(X, y, sw, pen, free)
    return tuple(float(round(v, 3)) for v in w)


NEGATIVE_WEIGHTS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
"""The costs of a wrong hypothesis :func:`choose_weights` tries, in order."""


def every_try(records: list[dict]) -> list[dict]:
    """The records and the retries each recorded (``splatloc-eval`` writes a
    frame's ``retries`` when its first attempt was rejected): every hypothesis the
    confidence model judged."""
    return [t for r in records for t in (r, *r.get("retries", ()))]


def wrong_accepts(records: list[dict], weights, opts) -> tuple[int, int]:
    """(right, wrong) frames accepted under ``weights`` (the floor, not ambiguous,
    confidence >= ``opts.min_confidence``): the first attempt's hypothesis when it
    passes, else the passing retry with most inliers, as the Localizer picks. Not
    replayed: the zoom check and the ambiguity between two accepted retries, which
    reject some of those."""
    right = wrong = 0
    for r in records:
        tries = [r, *r.get("retries", ())]
        a = _arrays(tries, opts, weights)
        ok = np.flatnonzero(_accepted(a, opts.min_confidence))
        if len(ok):
            pick = (
                ok[0] if ok[0] == 0 else max(ok, key=lambda i: tries[i]["num_inliers"])
            )
            right += bool(a["correct"][pick])
            wrong += not a["correct"][pick]
    return right, wrong


def choose_weights(
    pos: list[dict],
    neg: list[dict],
    opts,
    drop: tuple[str, ...] = (),
    monotone: bool = True,
    costs: tuple[float, ...] = NEGATIVE_WEIGHTS,
) -> tuple[float, tuple[float, ...]]:
    """The weights of the first of ``costs`` that accepts no frame of the calibration
    data itself wrongly at ``opts.min_confidence`` (:func:`wrong_accepts`; a cost-1
    fit of an XFeat map accepted far views 5-25 cm off); the last if none does;
    ``drop``, ``monotone`` as in :func:`fit_weights`. One cost (``fit --cost``)
    fits at that cost. Returns (cost, weights)."""
    for cost in costs:
        w = fit_weights(pos, neg, negative_weight=cost, drop=drop, monotone=monotone)
        if wrong_accepts(pos + neg, w, opts)[1] == 0:
            break
    return cost, w


def held_out_counts(
    runs: list[tuple[list[dict], list[dict]]], opts, **fit_kw
) -> list[tuple[float, int, int, int, int]]:
    """Leave one run out: for each (frames, must-reject records) run, the weights
    :func:`choose_weights` fits on all the others, and what they accept on it:
    (cost, right, wrong of its frames, wrong of its must-reject records, their
    number)."""
    out = []
    for i, (fr, rj) in enumerate(runs):
        pos = [r for j, (f, _) in enumerate(runs) if j != i for r in f]
        neg = [r for j, (_, x) in enumerate(runs) if j != i for r in x]
        cost, w = choose_weights(pos, neg, opts, **fit_kw)
        right, wrong = wrong_accepts(fr, w, opts)
        out.append((cost, right, wrong, wrong_accepts(rj, w, opts)[1], len(rj)))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m splatloc_eval.rejection",
        description="Fit the confidence model, print the rejection table, plot the "
        "curve, from splatloc-eval --out folders.",
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit", help="fit confidence weights (calibration runs only)")
    f.add_argument("runs", nargs="+", type=Path)
    f.add_argument(
        "--drop",
        action="append",
        default=[],
        choices=FEATURES,
        metavar="FEATURE",
        help="leave this evidence out of the model (weight 0; repeatable); the "
        "ALIKED weights drop retrieval_agrees (README, Rejection)",
    )
    f.add_argument(
        "--free-signs",
        action="store_true",
        help="let a weight take the sign the data give it (SIGNS unenforced; how "
        "the XFeat weights were fitted)",
    )
    f.add_argument(
        "--cost",
        type=float,
        help="weight every wrong hypothesis this many times (1: the confidence is a "
        "calibrated probability; the ALIKED weights); default: the first of "
        f"{', '.join(f'{c:g}' for c in NEGATIVE_WEIGHTS)} that accepts no wrong "
        "hypothesis of the runs (the XFeat weights)",
    )
    f.add_argument(
        "--held-out",
        action="store_true",
        help="also fit on all runs but one and count what those weights accept on "
        "it, for each run (leave one scene out)",
    )
    t = sub.add_parser("table", help="legacy vs new rule per run")
    t.add_argument("runs", nargs="+", type=Path)
    g = sub.add_parser("plot", help="curve of each run into one PNG")
    g.add_argument("png", type=Path)
    g.add_argument("runs", nargs="+", type=Path)
    a = p.parse_args(argv)
    for r in a.runs:
        if not (r / "frames.jsonl").is_file():
            p.error(f"{r} has no frames.jsonl: pass splatloc-eval --out folders")
    from splatloc_rt.localizer import LocalizerOptions

    opts = LocalizerOptions()
    if a.cmd == "fit":
        runs = [load_run(r) for r in a.runs]
        pos = [r for fr, _ in runs for r in fr]
        neg = [r for _, rj in runs for r in rj]
        if a.cost is not None and not a.cost > 0:
            p.error(f"--cost must be > 0, got {a.cost:g}")
        kw = {
            "drop": tuple(a.drop),
            "monotone": not a.free_signs,
            "costs": NEGATIVE_WEIGHTS if a.cost is None else (a.cost,),
        }
        cost, w = choose_weights(pos, neg, opts, **kw)
        right, wrong = wrong_accepts(pos + neg, w, opts)
        print(
            f"weights (intercept, {', '.join(FEATURES)}), wrong hypotheses weighted "
            f"{cost:g}x; in sample at min_confidence {opts.min_confidence}: {right} "
            f"right, {wrong} wrong accepted:\n{w}"
        )
        if a.held_out:
            print(
                "each run with the weights fitted on the others (in brackets the "
                "floor alone, no confidence, the trivial rule):"
            )
            counts = held_out_counts(runs, opts, **kw)
            floor = replace(opts, min_confidence=0.0)
            for r, (fr, rj), (c, ok, bad, rbad, n) in zip(
                a.runs, runs, counts, strict=True
            ):
                f_ok, f_bad = wrong_accepts(fr, w, floor)
                print(
                    f"  {r}: cost {c:g}x; of {len(fr)} frames {ok} right, {bad} wrong "
                    f"accepted ({f_ok}, {f_bad}); must-reject: {rbad} of {n} accepted "
                    f"wrong ({wrong_accepts(rj, w, floor)[1]})"
                )
        return 0
    if a.cmd == "table":
        pooled = {"legacy": [0, 0], "new": [0, 0]}
        for r in a.runs:
            fr, rj = load_run(r)
            s = rejection_summary(fr, rj, opts)
            print(f"## {r}\n{format_rejection(s)}\n")
            for rule in pooled:
                every = s["must_reject"].get("all")
                if every:
                    pooled[rule][0] += every[rule]["k"]
                    pooled[rule][1] += every[rule]["n"]
        if len(a.runs) > 1:
            print("must-reject wrong accepts, all runs pooled: "
                  f"legacy {_pct(_rate(*pooled['legacy']))}, "
                  f"new {_pct(_rate(*pooled['new']))}")  # fmt: skip
        return 0
    curves = {}
    for r in a.runs:
        fr, rj = load_run(r)
        curves[r.name] = rejection_summary(fr, rj, opts)["curve"]
    print(plot_curve(curves, opts.min_confidence, a.png))
    return 0


if __name__ == "__main__":
    sys.exit(main())
