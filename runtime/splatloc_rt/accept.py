"""Accept or reject a pose: a wrong pose is worse than none.

One function, :func:`assess`, for every localizer (ours and the SIFT baseline), so that
acceptance is the same everywhere. Given the pose PnP found (hypothesis A), its
matches and the map's keyframes, it measures evidence that does not follow from the
inlier count alone and returns a reason (empty: accept), a ``confidence`` in [0, 1]
and an ``ambiguous`` flag:

- **exposure** (:func:`exposure_reason`, before any matching): a frame with more than
  ``max_clipped_fraction`` of its pixels clipped keeps its texture only in a few
  patches, whose keypoints sit on the clip boundaries;
- **floor** (today's rules, :func:`splatloc_rt.pnp.rejection_reason`): >= 30 inliers,
  inlier ratio >= 0.1, mean reprojection error <= 2.5 px;
- **coverage**: share of the cells of an 8 x 6 image grid that hold an inlier (a wrong
  pose explains a clustered patch: one poster, one noisy blob);
- **second hypothesis**: RANSAC again on the first-round (nearest-neighbour) matches
  that pose A does not explain; a pose B farther than ``ambiguity_distance_m`` or
  ``ambiguity_angle_deg`` from A with at least ``ambiguity_ratio`` of A's support makes
  the frame ``ambiguous`` (two places fit: a twin) and it is rejected; the caller's
  ``rivals`` (the Localizer's ``rival_search="map"``) give more matches for the same
  test: a copy that every keypoint's nearest neighbour missed;
- **keyframe visibility**: the mapping keyframes nearest to pose A predict which
  landmarks it sees; ``keyframe_agreement`` is the share of inliers among them and
  ``predicted_recall`` the share of those predicted in the image that are inliers
  (a pose on a twin predicts the twin's surroundings, which are not matched);
- **retrieval agreement**: whether a retrieved keyframe is among those nearest pose A
  (weighed by the XFeat weights only: for ALIKED it penalised off-path views,
  :data:`DEFAULT_WEIGHTS`);
- **reprojection**: mean inlier reprojection error over the RANSAC threshold (poses
  fitted to repeated texture elsewhere leave larger residuals than right ones);
- **gravity** (only when the caller passes the device's measured gravity): the pose
  must tilt the map's down direction (:func:`level_down`, from the keyframes) onto
  the measured one within ``max_gravity_deg``; a repeated texture matched on a query
  turned 90 deg gives poses rolled 90 deg that no other evidence here tells apart.

``confidence`` is a logistic model of that evidence (Platt scaling), fitted on
calibration data the test sets never see (``python -m splatloc_eval.rejection fit``,
README "Rejection"): the estimated probability that the pose is within 5 cm / 5 deg.
A pose is accepted when the floor holds, it is not ambiguous and ``confidence >=
min_confidence``. Cost: one extra RANSAC on the unexplained matches (capped at
``second_iterations``, no local optimisation; only for poses that pass the floor)
plus O(matches + visible landmarks) numpy.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from .camera import Camera
from .pnp import PnPOptions, PnPResult, estimate_pose, rejection_reason
from .pnp import reprojection_errors as _residuals

FEATURES: tuple[str, ...] = (
    "log_inliers",
    "inlier_ratio",
    "coverage",
    "second_ratio",
    "keyframe_agreement",
    "predicted_recall",
    "retrieval_agrees",
    "reprojection",
)
"""Names of the evidence the confidence model weighs, in the order of ``weights``."""

DEFAULT_WEIGHTS: tuple[float, ...] = (
    -1.147,
    -0.434,
    9.944,
    0.896,
    1.035,
    -1.038,
    6.074,
    0.0,
    -7.708,
)
"""Intercept then one weight per :data:`FEATURES` entry, fitted on calibration runs
of an ALIKED map only (the demo's room map on the room's viewpoint split, another
room seed 2 and 20 synthetic frames per kind; ``python -m splatloc_eval.rejection
fit CAL --drop retrieval_agrees --cost 1 --free-signs``, README "Rejection": the
fit of the time, before the sign bounds and the recorded retries; a refit with both
over four calibration scenes took apartment seed 8's viewpoint split from 183 to
190 right poses and room seeds 5 and 7 from 7 and 28 wrong ones to 10 and 35, and
was not shipped). ``retrieval_agrees`` is
left out: it asks whether the pose sits near a keyframe retrieval returned, a prior
that the query walks the mapping path, which is what off-path views do not do. On
the Kinect-depth apartment's viewpoint split every right hypothesis the previous
weights rejected for confidence had it at 0 (7 frames; a zoomed close-up 1.2 cm
off scored 0.22). Refit them when matching or PnP change what inlier ratios and
reprojection errors look like."""

EXTRACTOR_WEIGHTS: dict[str, tuple[float, ...]] = {
    "xfeat": (-5.781, -1.074, 8.287, 9.508, 1.331, 1.487, 4.357, 0.003, -3.112),
}
"""Weights per extractor network (the map's ``model_name``; others use
:data:`DEFAULT_WEIGHTS`): the same evidence means other things for another network.
With the ALIKED weights, 36 of the XFeat apartment map's 225 right hypotheses scored
below 0.5. XFeat's come from the same calibration commands on the demo's XFeat room
map (``--free-signs``), wrong hypotheses weighted 20x (``choose_weights``: the
smallest cost with no wrong accept in its own data; at 1x, 12 far views 5-25 cm
off were accepted). On
the edge configuration: apartment 83.6 -> 92.0 %, room 98.7 -> 97.3 %, no wrong
pose on either test split or on 725 must-reject queries (README, "Rejection")."""


@dataclass(frozen=True)
class AcceptConfig:
    """How a pose is accepted (every field validated; see the module docstring)."""

    min_inliers: int = 30
    """Fewest PnP inliers (floor)."""
    min_inlier_ratio: float = 0.1
    """Fewest inliers per match (floor). Plain nearest-neighbour matching keeps
    many matches, so right poses on the room scene have 0.12-0.6 (at 0.2, right
    poses with 100-175 inliers were rejected)."""
    max_reprojection_error_px: float = 2.5
    """Largest mean inlier reprojection error (floor)."""
    min_confidence: float = 0.5
    """Smallest ``confidence`` accepted (0 keeps only the floor and ambiguity)."""
    ambiguity_ratio: float = 0.5
    """A second pose with at least this share of the first's inliers, far from it,
    makes the frame ambiguous (> 1 disables the second-hypothesis test)."""
    ambiguity_distance_m: float = 0.5
    """Camera-centre distance beyond which the second pose is another place."""
    ambiguity_angle_deg: float = 10.0
    """Rotation beyond which the second pose is another view."""
    second_iterations: int = 300
    """RANSAC iterations of the second hypothesis. It runs without USAC's local
    optimisation (``PnPOptions.local_optimization``), half of its time: on the
    room's test and viewpoint splits every accept/reject, pose and inlier count
    stayed the same, confidences moved by at most 0.024."""
    max_clipped_fraction: float = 0.85
    """Largest share of clipped pixels (a channel at 255, or all three at 0) a frame
    may have (:func:`exposure_reason`; 1 disables). Tiny demo map (320x240), test
    frames x2 / x3 / x4 / x6 brighter: 50 / 81 / 92 / 93 % clipped, median error
    0.5 / 0.9 / 2.3 / 5.3 cm, 0 / 0 / 1 / 11 of 20 accepted poses beyond 5 cm, at
    confidence 0.6-0.9. No test or viewpoint frame of the room and apartment
    presets has more than 13 % (``benchmarks/bench_exposure.py``; README,
    "Rejection")."""
    max_gravity_deg: float = 10.0
    """Largest angle between the measured gravity and the pose's (gravity rule; a
    right pose is within 5 deg by definition, the IMU and the map's down add a
    few). The 9 wrong poses of turned retries on the two apartment maps (README,
    "Rejection") tilt 89-91 deg against the true gravity; every right pose there
    and on the room's splits, under 3 deg."""
    grid: tuple[int, int] = (8, 6)
    """Cells (columns, rows) of the coverage grid."""
    nearest_keyframes: int = 3
    """Keyframes nearest to the pose that predict its visible landmarks."""
    keyframe_angle_m_per_deg: float = 1.0 / 30.0
    """Pose distance of keyframes: centre metres + this times the view angle."""
    weights: tuple[float, ...] = DEFAULT_WEIGHTS
    """Logistic intercept and weights over :data:`FEATURES`."""

    def __post_init__(self) -> None:
        def bad(name: str, want: str) -> ValueError:
            return ValueError(
                f"AcceptConfig.{name} must be {want}, got {getattr(self, name)!r}"
            )

        for name in ("min_inliers", "second_iterations", "nearest_keyframes"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise bad(name, "an integer >= 1")
        for name in ("min_inlier_ratio", "min_confidence"):
            if not 0 <= getattr(self, name) <= 1:
                raise bad(name, "in [0, 1]")
        if not 0 < self.max_clipped_fraction <= 1:
            raise bad("max_clipped_fraction", "in (0, 1] (1 disables)")
        for name in (
            "max_reprojection_error_px",
            "ambiguity_ratio",
            "ambiguity_distance_m",
            "ambiguity_angle_deg",
            "keyframe_angle_m_per_deg",
            "max_gravity_deg",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise bad(name, "a finite number > 0")
        if len(self.grid) != 2 or any(int(g) != g or g < 1 for g in self.grid):
            raise bad("grid", "(columns, rows), integers >= 1")
        if len(self.weights) != len(FEATURES) + 1 or not all(
            math.isfinite(w) for w in self.weights
        ):
            raise bad("weights", f"{len(FEATURES) + 1} finite numbers")


@dataclass(frozen=True)
class KeyframeIndex:
    """What the rule needs of the mapping keyframes: poses and visibility (CSR)."""

    centres: np.ndarray = field(repr=False)
    """(K, 3) camera centres in the world."""
    axes: np.ndarray = field(repr=False)
    """(K, 3) unit optical axes in the world."""
    offsets: np.ndarray = field(repr=False)
    """(K + 1,) CSR offsets into ``indices``."""
    indices: np.ndarray = field(repr=False)
    """Landmark ids each keyframe sees."""
    down: np.ndarray | None = field(default=None, repr=False)
    """World direction of gravity the keyframes imply (:func:`level_down`), or
    None when they do not (``down_reason`` says why)."""
    down_reason: str = ""

    @classmethod
    def from_poses(cls, T_wc, offsets, indices) -> KeyframeIndex:
        T = np.asarray(T_wc, np.float64).reshape(-1, 4, 4)
        off = np.asarray(offsets, np.int64)
        if len(off) != len(T) + 1:
            raise ValueError(
                f"offsets must have one entry per keyframe + 1 ({len(T) + 1}), "
                f"got {len(off)}"
            )
        down, why = level_down(T)
        return cls(
            T[:, :3, 3].copy(), T[:, :3, 2].copy(), off, np.asarray(indices), down, why
        )

    def nearest(self, cam_from_world: np.ndarray, k: int, m_per_deg: float):
        """Ids of the k keyframes nearest a world-to-camera pose."""
        R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
        c, axis = -R.T @ t, R[2]
        cosang = np.clip(self.axes @ axis, -1.0, 1.0)
        d = np.linalg.norm(self.centres - c, axis=1)
        d += m_per_deg * np.degrees(np.arccos(cosang))
        k = min(k, len(d))
        return np.argpartition(d, k - 1)[:k]


@dataclass(frozen=True)
class Assessment:
    """The verdict on one pose and the evidence behind it."""

    reason: str
    """Why the pose must not be reported; empty when it is accepted."""
    confidence: float
    """Estimated probability in [0, 1] that the pose is within 5 cm / 5 deg."""
    ambiguous: bool
    """A far-away second pose has comparable support (twin places)."""
    evidence: dict[str, float]
    """:data:`FEATURES` plus ``second_inliers``, ``second_distance_m``, with
    ``rivals`` ``map_second_inliers`` and ``map_second_distance_m``, and, when
    the gravity rule ran, ``gravity_deg``."""


LEVEL_ROLL_DEG = 10.0
"""Roll (90th percentile) beyond which a capture does not count as level."""
MIN_HEADING_SPREAD = 0.02
"""Second eigenvalue of the keyframes' x-axis scatter below which their headings
are too alike to fix the down direction (0.02: about +-14 deg of heading)."""


def level_down(T_wc: np.ndarray) -> tuple[np.ndarray | None, str]:
    """(world unit vector of gravity, "") implied by keyframes held level, or (None,
    why not). A level camera (a handheld capture in landscape, any pitch and heading)
    keeps its x axis horizontal, so gravity is the direction least along the
    keyframes' x axes (the smallest eigenvector of their scatter), pointing along
    their y axes (image down). Needs headings that vary and rolls within
    ``LEVEL_ROLL_DEG``. Generated room and apartment (a +-3 deg roll wobble): 1.7
    and 1.9 deg from the true -z, because the wobble does not average out over
    the headings; well inside ``max_gravity_deg``."""
    T = np.asarray(T_wc, np.float64).reshape(-1, 4, 4)
    if len(T) < 3:
        return None, f"{len(T)} keyframes are too few to tell where down is"
    x = T[:, :3, 0]
    vals, vecs = np.linalg.eigh(x.T @ x / len(x))
    down = vecs[:, 0] * (1.0 if (T[:, :3, 1] @ vecs[:, 0]).mean() >= 0 else -1.0)
    roll = np.degrees(np.arcsin(np.clip(np.abs(x @ down), 0, 1)))
    if vals[1] < MIN_HEADING_SPREAD:
        return None, "the keyframes all look one way, which leaves down undecided"
    if (r := float(np.percentile(roll, 90))) > LEVEL_ROLL_DEG:
        return None, (
            f"the keyframes are not held level (90 % roll within {r:.0f} deg, "
            f"more than {LEVEL_ROLL_DEG:g})"
        )
    return down, ""


def unit_gravity(gravity) -> np.ndarray | None:
    """A measured gravity as a unit float64 3-vector (None stays None), or a
    ValueError that says what is expected."""
    if gravity is None:
        return None
    try:
        g = np.asarray(gravity, np.float64)
    except (TypeError, ValueError):
        g = np.zeros(0)
    n = float(np.linalg.norm(g)) if g.shape == (3,) else 0.0
    if not (math.isfinite(n) and n > 0):
        raise ValueError(
            "gravity must be a finite, nonzero 3-vector pointing down in the "
            "camera's OpenCV axes (x right, y down, z forward; (0, 1, 0) for a "
            f"level camera), got {np.asarray(gravity).tolist()!r}"
        )
    return g / n


def gravity_tilt_deg(
    cam_from_world: np.ndarray, gravity: np.ndarray, down: np.ndarray
) -> float:
    """Angle between the measured ``gravity`` (unit, camera axes) and the world
    ``down`` seen from ``cam_from_world``."""
    g = cam_from_world[:3, :3] @ down
    return float(np.degrees(np.arccos(np.clip(g @ gravity, -1.0, 1.0))))


def gravity_reason(tilt: float, max_gravity_deg: float) -> str:
    """Why a pose ``tilt`` degrees off the measured gravity is rejected, or ""."""
    if tilt <= max_gravity_deg:
        return ""
    return (
        f"the pose tilts {tilt:.0f} deg from the measured gravity "
        f"(max_gravity_deg {max_gravity_deg:g}): a repeated texture or a twin fits it"
    )


def clipped_fractions(image: np.ndarray) -> tuple[float, float]:
    """(share of pixels with a channel at 255, share with every channel at 0) of a
    uint8 RGB or gray image, counted on every 4th pixel of every 4th row."""
    peak = image[::4, ::4]
    peak = peak if peak.ndim == 2 else peak.max(axis=2)
    return float((peak == 255).mean()), float((peak == 0).mean())


def exposure_reason(image: np.ndarray, max_clipped_fraction: float) -> str:
    """Why ``image`` is too clipped to localize (:func:`clipped_fractions` over
    ``max_clipped_fraction``), or "" when it is not."""
    if max_clipped_fraction >= 1:
        return ""
    bright, dark = clipped_fractions(image)
    if bright + dark <= max_clipped_fraction:
        return ""
    what = "over-exposed" if bright >= dark else "under-exposed"
    return (
        f"{what}: {100 * (bright + dark):.0f} % of the pixels are clipped "
        f"(max_clipped_fraction {max_clipped_fraction:g}); too little texture is "
        "left to place the view: let the camera's exposure settle"
    )


def _coverage(uv: np.ndarray, camera: Camera, grid: tuple[int, int]) -> float:
    gx, gy = grid
    cx = np.clip((uv[:, 0] / camera.width * gx).astype(np.int64), 0, gx - 1)
    cy = np.clip((uv[:, 1] / camera.height * gy).astype(np.int64), 0, gy - 1)
    return len(np.unique(cy * gx + cx)) / (gx * gy)


def _pose_gap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    ca = -a[:3, :3].T @ a[:3, 3]
    cb = -b[:3, :3].T @ b[:3, 3]
    cos = (np.trace(a[:3, :3] @ b[:3, :3].T) - 1) / 2
    return float(np.linalg.norm(ca - cb)), float(
        np.degrees(np.arccos(np.clip(cos, -1, 1)))
    )


def confidence_of(evidence: dict[str, float], weights) -> float:
    """Logistic of the evidence (``weights``: intercept, then per FEATURES)."""
    z = weights[0] + sum(
        w * evidence[f] for w, f in zip(weights[1:], FEATURES, strict=True)
    )
    return float(1.0 / (1.0 + math.exp(-max(min(z, 50.0), -50.0))))


def _rival(T, p2, p3, camera, cfg: AcceptConfig, pnp_options: PnPOptions):
    """(inliers, camera-centre distance) of the pose RANSAC finds on the matches
    (``p2`` pixels, ``p3`` world points) that pose ``T`` leaves unexplained, when
    that pose is far from ``T``; (0, 0.0) otherwise."""
    out = ~(_residuals(T, p2, p3, camera) < pnp_options.threshold_px)
    if out.sum() < cfg.min_inliers:
        return 0, 0.0
    b = estimate_pose(
        p2[out],
        p3[out],
        camera,
        replace(
            pnp_options, iterations=cfg.second_iterations, local_optimization=False
        ),
    )
    if b.success:
        dist, ang = _pose_gap(T, b.cam_from_world)
        if dist > cfg.ambiguity_distance_m or ang > cfg.ambiguity_angle_deg:
            return b.num_inliers, dist
    return 0, 0.0


def assess(
    pnp: PnPResult,
    points2d: np.ndarray,
    landmark_ids: np.ndarray,
    landmarks: np.ndarray,
    camera: Camera,
    config: AcceptConfig,
    pnp_options: PnPOptions,
    *,
    keyframes: KeyframeIndex | None = None,
    retrieved: tuple[int, ...] | None = (),
    first_points2d: np.ndarray | None = None,
    first_landmark_ids: np.ndarray | None = None,
    gravity: np.ndarray | None = None,
    rivals: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
) -> Assessment:
    """Judge pose ``pnp`` estimated from the matches (``points2d`` (N, 2) pixels,
    ``landmark_ids`` (N,) rows of ``landmarks`` (L, 3) world points).

    ``first_*``: the nearest-neighbour matches before guided re-matching, on which
    the second hypothesis runs (default: the same matches). ``keyframes`` enables the
    visibility evidence (without it those features read 0); ``retrieved`` None
    means no retrieval ran (a video prior culled the landmarks). ``gravity``: the
    measured unit gravity in camera axes, for the gravity rule (needs ``keyframes``
    with a ``down``). ``rivals``: given pose A's inlier landmark ids, more
    (points2d, landmark_ids) matches on which the second hypothesis runs too
    (the Localizer's ``rival_search="map"``: every keypoint matched to the
    look-alikes of A's inliers anywhere in the map); asked for only when the floor
    holds.
    """
    cfg = config
    n_match = len(points2d)
    floor = rejection_reason(
        pnp,
        n_match,
        min_inliers=cfg.min_inliers,
        min_inlier_ratio=cfg.min_inlier_ratio,
        max_reprojection_error_px=cfg.max_reprojection_error_px,
    )
    if not pnp.success:
        return Assessment(floor, 0.0, False, {})
    T = pnp.cam_from_world
    inl = pnp.inlier_mask
    n_in = int(inl.sum())
    ev: dict[str, float] = {
        "log_inliers": math.log(max(n_in, 1)),
        "inlier_ratio": n_in / max(n_match, 1),
        "coverage": _coverage(points2d[inl], camera, cfg.grid),
        "reprojection": pnp.reprojection_error_px / pnp_options.threshold_px,
    }
    # second hypothesis on what pose A leaves unexplained
    p2 = points2d if first_points2d is None else first_points2d
    lid = landmark_ids if first_landmark_ids is None else first_landmark_ids
    second = gap = rival = rival_gap = 0.0
    if cfg.ambiguity_ratio <= 1.0 and not floor:  # a rejected pose needs no rival
        second, gap = _rival(T, p2, landmarks[lid], camera, cfg, pnp_options)
        if rivals is not None:
            rp2, rlid = rivals(np.unique(landmark_ids[inl]))
            rival, rival_gap = _rival(T, rp2, landmarks[rlid], camera, cfg, pnp_options)
            ev["map_second_inliers"] = float(rival)
            ev["map_second_distance_m"] = rival_gap
    ev["second_ratio"] = min(second / max(n_in, 1), 2.0)
    # keyframe visibility and retrieval agreement
    agree = recall = retr = 0.0
    if keyframes is not None and len(keyframes.centres):
        near = keyframes.nearest(T, cfg.nearest_keyframes, cfg.keyframe_angle_m_per_deg)
        seen = np.unique(
            np.concatenate(
                [
                    keyframes.indices[keyframes.offsets[k] : keyframes.offsets[k + 1]]
                    for k in near
                ]
            )
        ).astype(np.int64)
        in_ids = np.unique(landmark_ids[inl])
        hit = np.isin(in_ids, seen, assume_unique=True)
        agree = float(hit.mean()) if len(in_ids) else 0.0
        if len(seen):
            pc = landmarks[seen].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
            uv, z = camera.project(pc)
            inside = (
                (z > 0)
                & (uv[:, 0] >= 0)
                & (uv[:, 0] <= camera.width - 1)
                & (uv[:, 1] >= 0)
                & (uv[:, 1] <= camera.height - 1)
            )
            n_pred = int(inside.sum())
            if n_pred:
                pred_hit = np.isin(seen[inside], in_ids, assume_unique=True).sum()
                recall = float(pred_hit / n_pred)
        # None: no retrieval ran (video prior), nothing to disagree with
        retr = (
            1.0
            if retrieved is None
            else float(bool({int(k) for k in near} & set(retrieved)))
        )
    ev["keyframe_agreement"] = agree
    ev["predicted_recall"] = recall
    ev["retrieval_agrees"] = retr
    conf = confidence_of(ev, cfg.weights)
    enough = max(cfg.min_inliers, cfg.ambiguity_ratio * n_in)
    ambiguous = max(second, rival) >= enough
    ev["second_inliers"] = float(second)
    ev["second_distance_m"] = gap
    off_gravity = ""
    if gravity is not None and keyframes is not None and keyframes.down is not None:
        ev["gravity_deg"] = gravity_tilt_deg(T, gravity, keyframes.down)
        off_gravity = gravity_reason(ev["gravity_deg"], cfg.max_gravity_deg)
    if floor:
        reason = floor
    elif off_gravity:
        reason = off_gravity
    elif ambiguous:
        where, k, d = (
            ("", second, gap)
            if second >= enough
            else (" among the map-wide rivals", rival, rival_gap)
        )
        reason = (
            f"ambiguous: a second pose {d:.2f} m away{where} has {k:.0f} inliers "
            f"against {n_in} (>= ambiguity_ratio {cfg.ambiguity_ratio})"
        )
    elif conf < cfg.min_confidence:
        reason = f"confidence {conf:.2f} < min_confidence {cfg.min_confidence}"
    else:
        reason = ""
    return Assessment(reason, conf, ambiguous, ev)
