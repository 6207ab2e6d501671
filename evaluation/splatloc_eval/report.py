"""Figures and the Markdown report of the demo: errors along the test trajectory,
matched keypoints on query frames, and the AR overlay (a virtual object drawn with
the estimated pose next to the ground-truth one). The report's prose lives in
``templates/`` (Markdown with ``$field`` slots), the code fills in numbers only."""

from __future__ import annotations

import string
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import pose_error


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_errors(records: list[dict], path: Path, title: str) -> None:
    """Translation (cm) and rotation (deg) error per test frame; failures in red."""
    plt = _plt()
    t = np.array([r["t_err_m"] for r in records]) * 100
    r = np.array([r["r_err_deg"] for r in records])
    x = np.arange(len(t))
    fail = ~np.isfinite(t)
    fig, axes = plt.subplots(2, 1, figsize=(8, 4.2), dpi=110, sharex=True)
    for ax, v, unit in ((axes[0], t, "cm"), (axes[1], r, "deg")):
        ok = np.isfinite(v)
        ax.semilogy(x[ok], np.maximum(v[ok], 1e-3), ".-", lw=0.8, ms=3)
        top = np.nanmax(np.where(ok, v, np.nan)) if ok.any() else 1.0
        ax.scatter(
            x[fail],
            np.full(fail.sum(), max(top, 1.0) * 2),
            c="r",
            marker="x",
            s=18,
            label="not localized" if fail.any() else None,
        )
        ax.set_ylabel(f"error, {unit}")
        ax.grid(alpha=0.3, which="both")
    if fail.any():
        axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("test frame")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def save_small(path: Path, bgr: np.ndarray, max_width: int = 800) -> None:
    """Write a PNG no wider than ``max_width`` (reports are committed: keep them
    small)."""
    if bgr.shape[1] > max_width:
        s = max_width / bgr.shape[1]
        bgr = cv2.resize(bgr, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def draw_matches(image: np.ndarray, rows: np.ndarray | None, path: Path) -> None:
    """Query keypoints that matched a landmark: green = PnP inlier, red = outlier."""
    canvas = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if rows is not None:
        for u, v, _, inlier in rows:
            color = (60, 200, 60) if inlier > 0 else (40, 40, 230)
            cv2.circle(canvas, (round(u), round(v)), 3, color, -1, cv2.LINE_AA)
    save_small(path, canvas, 400)


def _cube(centre: np.ndarray, size: float) -> tuple[np.ndarray, list[tuple[int, int]]]:
    c = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    pts = centre + (c - 0.5) * size
    edges = [
        (a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1
    ]
    return pts, edges


def _draw_object(
    canvas, camera: Camera, cam_from_world, centre, size, color, thickness: int = 2
) -> None:
    pts, edges = _cube(centre, size)
    pc = pts @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    if np.any(pc[:, 2] <= 0.05):
        return
    uv, _ = camera.project(pc)
    for a, b in edges:
        cv2.line(
            canvas,
            tuple(np.round(uv[a]).astype(int)),
            tuple(np.round(uv[b]).astype(int)),
            color,
            thickness,
            cv2.LINE_AA,
        )
    o = uv[0]
    for axis, col in zip(
        range(3), [(0, 0, 255), (0, 255, 0), (255, 0, 0)], strict=True
    ):
        tip = centre - size / 2 + np.eye(3)[axis] * size * 0.9
        tc = tip @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
        tu, _ = camera.project(tc[None])
        cv2.line(
            canvas,
            tuple(np.round(o).astype(int)),
            tuple(np.round(tu[0]).astype(int)),
            col,
            1,
            cv2.LINE_AA,
        )


def ar_overlay(
    image: np.ndarray,
    camera: Camera,
    est_cam_from_world: np.ndarray | None,
    gt_cam_from_world: np.ndarray,
    anchor: np.ndarray,
    path: Path,
    size: float = 0.3,
) -> None:
    """The virtual cube placed at ``anchor`` (world) drawn twice on the same frame:
    with the ground-truth pose (magenta, thick) and on top of it with the estimated
    pose (cyan, thin), so a pose error shows as the two wireframes parting; the
    legend names the error in cm / deg."""
    canvas = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    _draw_object(canvas, camera, gt_cam_from_world, anchor, size, (255, 0, 255), 4)
    if est_cam_from_world is not None:
        _draw_object(canvas, camera, est_cam_from_world, anchor, size, (255, 220, 0), 1)
        dt, dr = pose_error(est_cam_from_world, gt_cam_from_world)
        legend = [
            ("ground truth", (255, 0, 255)),
            (f"estimated: {100 * dt:.2f} cm, {dr:.2f} deg off", (255, 220, 0)),
        ]
    else:
        legend = [("ground truth", (255, 0, 255)), ("not localized", (0, 0, 255))]
    scale = max(0.6, canvas.shape[1] / 640)
    for k, (text, color) in enumerate(legend):
        y = int(28 * scale * (k + 1))
        for col, thick in (((0, 0, 0), 4), (color, 2)):  # outlined, readable on any
            cv2.putText(canvas, text, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale,
                        col, thick, cv2.LINE_AA)  # fmt: skip
    save_small(path, canvas)


def render(template: str, **fields: object) -> str:
    """``templates/<template>`` with every ``$field`` filled; a slot without a
    field and a field without a slot both raise, so prose and code cannot drift."""
    text = resources.files(__package__).joinpath("templates", template).read_text()
    t = string.Template(text)
    slots = set(t.get_identifiers())
    if slots != set(fields):
        raise KeyError(
            f"template {template}: slots without a field {sorted(slots - set(fields))}"
            f", fields without a slot {sorted(set(fields) - slots)}"
        )
    return t.substitute({k: str(v) for k, v in fields.items()}).strip("\n") + "\n"


def table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """Markdown table: columns are (header, key, format)."""
    head = "| " + " | ".join(h for h, _, _ in columns) + " |"
    sep = "|" + "---|" * len(columns)
    body = []
    for r in rows:
        cells = []
        for _, key, fmt in columns:
            v = r.get(key)
            cells.append("–" if v is None else format(v, fmt) if fmt else str(v))
        body.append("| " + " | ".join(cells) + " |")
    return "\n".join([head, sep, *body])


def plot_view_bins(results: dict[str, list[dict]], path: Path) -> None:
    """Recall at 5cm/5deg per scale bin, per angle bin and per cell of the target
    box (both at once), one bar per method (``results``: method ->
    :func:`~.metrics.view_bins` rows); frame counts under the bins (feasible
    frames), and the infeasible frames' wrong poses in the legend."""
    plt = _plt()
    fig, axes = plt.subplots(
        1, 3, figsize=(15, 4.2), dpi=110, sharey=True, width_ratios=(5, 4, 7)
    )
    width = 0.8 / max(1, len(results))
    for ax, axis, title in (
        (axes[0], "scale", "scale ratio to the best training view"),
        (axes[1], "angle", "viewing-angle change"),
        (axes[2], "target", "both at once, inside issue 12's target box"),
    ):
        labels = None
        for m, (name, rows) in enumerate(results.items()):
            sel = [r for r in rows if r["axis"] == axis]
            # a target cell's "scale, angle" on two lines
            labels = [r["bin"].replace(", ", "\n") + f"\n({r['frames']})" for r in sel]
            bad = next((r for r in rows if r["axis"] == "infeasible"), None)
            tag = (
                f"{name} ({bad['wrong']}/{bad['frames']} infeasible wrong)"
                if bad
                else name
            )
            x = np.arange(len(sel)) + (m - (len(results) - 1) / 2) * width
            vals = [100 * r["recall"] if r["frames"] else 0.0 for r in sel]
            ax.bar(x, vals, width, label=tag if axis == "scale" else None)
        ax.set_xticks(np.arange(len(labels or [])), labels or [], fontsize=8)
        ax.axhline(
            90,
            color="k",
            lw=0.6,
            ls="--",
            label="target 90 %" if axis == "scale" else None,
        )
        ax.set_title(title, fontsize=10)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3, axis="y")
    axes[0].set_ylabel("localized within 5 cm / 5° (%)")
    # four columns: up to seven methods and the target line fit in two rows
    fig.legend(loc="upper center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.86))
    fig.savefig(path)
    plt.close(fig)
