"""``Localizer``: one map, one camera frame in, a pose out — with no torch.

Per frame: validate -> extract (the map's ONNX extractor) -> retrieve keyframes (VLAD
over the query's descriptors) -> cull landmarks (the retrieved keyframes' visibility
lists, or the prior pose in video mode) -> descriptors of the candidates (baked, or the
ONNX decoder behind a cache) -> nearest-neighbour matching -> PROSAC PnP + LM ->
guided re-matching -> accept or reject; a rejected query is tried again with 20
keyframes, then turned in-plane, zoomed out or stretched
(``LocalizerOptions.query_warps``). The result carries per-stage timings and, on
failure, the reason.

Errors: ``ValueError`` for bad input (image, camera, timestamp), ``MapFormatError``
(a ValueError) for a bad map, including an embedded graph that fails or breaks its
contract at run time, ``RuntimeError`` after ``close()``.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from .accept import (
    DEFAULT_WEIGHTS,
    EXTRACTOR_WEIGHTS,
    AcceptConfig,
    Assessment,
    KeyframeIndex,
    assess,
    exposure_reason,
    gravity_reason,
    gravity_tilt_deg,
    unit_gravity,
)
from .blas import one_thread
from .camera import Camera
from .cull import in_frustum, limit, visible_from_keyframes
from .decode import DescriptorSource
from .extract import Extractor, Features, check_rgb
from .geometry import camera_center, matrix_to_quat_wxyz, pose_error
from .graph_check import check_decoder
from .mapfile import MapFile
from .match import MUTUAL, RATIO, layered_similarity, match_descriptors, match_guided
from .memory import release_free_heap, resident_bytes
from .pnp import PnPOptions, PnPResult, estimate_pose, refine_pose
from .retrieval import rank, vlad
from .track import Tracks, follow
from .track import gray as to_gray
from .track import start as start_tracks
from .warp import extract_warped

QUICK_SUPPORT: int = 2
"""The quick first match (``LocalizerOptions.quick_keypoints``) goes on only from a
pose with this many times ``min_inliers`` inliers: guided re-matching locks onto a
near miss found by fewer (room viewpoint split, frame 60: 50 quick inliers 7 cm off
became 194 guided, confidence 0.98; in full 160 inliers, 0.2 cm)."""

WIDE_TOP_K: int = 20
"""Default ``LocalizerOptions.wide_top_k``: keyframes the wide try retrieves."""

LOOKALIKES: int = 8
"""Per landmark, the most similar other landmarks the rival search
(``rival_search="map"``) keeps in its table. Room seed 7's viewpoint split, in a
probe: 8 kept 4 of the 5 wrong poses a search over every landmark flags, and no
right one, with a median 600 landmarks per pose instead of 5000; the search over
every landmark turned 9 wrong poses right on two scenes (the shortlist 5) but
cost 84 instead of 21 ms (README, "Held-out scenes")."""

STRETCH: float = math.sqrt(2.0)
"""The default warps' one-axis stretch: ASIFT's tilt step (a floor seen at 45 deg
instead of frontally is foreshortened by this much)."""

QUICK_KEYPOINTS: dict[str, int] = {"xfeat": 0}
"""Default ``LocalizerOptions.quick_keypoints`` per extractor network (the map's
``model_name``); 768 for the others. ALIKED maps, quick against full (``splatloc-eval
M.slmap DATA --option quick_keypoints=0``), 5cm/5deg and wrong poses: room test
150 / 0 both, room viewpoint 129 / 0 both, apartment test 225 / 0 both, apartment
viewpoint 183 / 6 against 182 / 6, Kinect-depth apartment viewpoint 162 / 0 both,
must-reject 0 of 350 both; stages after extraction on the room test 47 -> 26 ms
(README, "Decisions"). XFeat edge map (its two options): room test 149 / 1
against 150 / 0, two quick poses 3 and 9 cm off that guided re-matching held (first
inliers 83 and 72, inside the range of right ones), so off by default."""

RIVAL_SEARCH: dict[str, str] = {"xfeat": "candidates"}
"""Default ``LocalizerOptions.rival_search`` per extractor network (the map's
``model_name``); "map" for the others. On XFeat maps of room seed 7 and apartment
seed 8 (viewpoint splits, 512x384 queries) the look-alike search changes no verdict
(55 / 9 and 95 / 10 right / wrong either way) and takes the accept stage from 6.5
to 11.5-12.3 ms median, time the edge configuration's 100 ms budget lacks (README,
"Held-out scenes")."""

RATIO_TEST = {"xfeat": 0.9}
"""Default Lowe ratio per extractor network (the map's ``model_name``); 1.0 (off)
for the others. ALIKED's neighbouring landmarks have similar descriptors, so a ratio
test drops more right matches than wrong ones (:mod:`splatloc_rt.match`). XFeat's
descriptors come from a 1/8-resolution map, and almost every query keypoint finds a
landmark above the 0.6 similarity floor: on the room's test split 1536 of 1536
matched on the frames that failed, and the ratio test at 0.9 raises recall at
5cm/5deg from 91.3 to 98.7 % (README, "XFeat")."""


@dataclass(frozen=True)
class LocalizerOptions:
    """Per-frame knobs; ``None`` takes the map's default budget."""

    max_keypoints: int | None = None
    """Query keypoints to match, best first (<= the extractor graph's top-K)."""
    retrieval_top_k: int | None = None
    """Keyframes retrieved per query."""
    wide_top_k: int = WIDE_TOP_K
    """Keyframes retrieved by one more try of a frame the first attempt rejects,
    on its keypoints (no new extraction), before the warps; 0 (or a value not
    above ``retrieval_top_k``) disables it. Global descriptors rank the right
    place low for views far from the mapping path: on a held-out apartment
    (seed 4) 6 keyframes left 5 of 6 feasible misses with 7-9 inliers, 20 gave
    them 111-323 (README, "Decisions"). Its candidates are still capped by
    ``max_candidates``; retrieval agreement (:mod:`.accept`) reads only the
    first ``retrieval_top_k`` of them, as for the first attempt."""
    max_candidates: int | None = None
    """Candidate landmarks matched per query."""
    mutual: bool = MUTUAL
    """Keep only mutual nearest neighbours (off: see :mod:`splatloc_rt.match`)."""
    quick_keypoints: int | None = None
    """A frame's first attempt matches first only its best this many keypoints,
    against the landmarks' fused descriptors (no view layers: an eighth of the
    products at 768 of 1536); guided re-matching then uses every keypoint and
    layer. That first pose's RANSAC is lean (no USAC local optimisation): it
    only seeds the guided step. Only when it has ``QUICK_SUPPORT`` times
    ``min_inliers`` inliers and the guided pose is accepted does the attempt stop
    there; otherwise it matches in full. 0 (or >= ``max_keypoints``): always in
    full; None: the map's extractor's own (:data:`QUICK_KEYPOINTS`)."""
    ratio_test: float | None = None
    """Lowe ratio on descriptor distances (>= 1 disables); None: the map's
    extractor's own (:data:`RATIO_TEST`, else ``match.RATIO``: off)."""
    min_similarity: float = 0.6
    """Smallest cosine similarity of a kept match."""
    ransac_threshold_px: float = PnPOptions.threshold_px
    """PnP inlier threshold in pixels (at the extractor's resolution)."""
    ransac_iterations: int = PnPOptions.iterations
    """Maximum RANSAC iterations."""
    ransac_confidence: float = PnPOptions.confidence
    """RANSAC stopping confidence."""
    pnp_backend: str = "usac_prosac"
    """"usac_prosac", "usac_magsac" or "ransac_p3p" (see :mod:`splatloc_rt.pnp`).
    Matches go to PnP most similar first, and PROSAC samples those first: views
    far from the mapping path keep 5-10 % inliers among 1500 nearest-neighbour
    matches, too few for 2000 uniform samples (room viewpoint split: 55.3 % at
    5cm/5deg against MAGSAC's 50.7 %, test split 93.3 % against 86.7 %)."""
    prosac_order: str = "margin"
    """The order matches go to PnP (PROSAC samples the first ones first): "margin",
    by how much more similar the landmark is than the query's second most similar
    one, or "similarity", by cosine. In a close-up most matches are wrong at
    similarity 0.85-0.95, and similar-looking neighbours of the right landmark rank
    about as high as it; the margin puts 2-3x more right ones among the first 100.
    Room demo maps, 5cm/5deg, similarity -> margin (``splatloc-eval MAP DATA
    --option prosac_order=similarity`` for the first): test split 99.3 -> 100 %
    (field-baked 90.0 -> 100 %, decoder 92.0 -> 100 %), viewpoint split 74.0 ->
    76.7 % (2-3x closer 58.3 -> 83.3 %), with one wrong pose on an infeasible
    frame where there was none."""
    guided_radius_px: float = 6.0
    """After a first pose with ``min_inliers`` inliers, every keypoint is re-matched
    among the landmarks that project within this radius, and the pose refined on
    those matches (0 disables). A weaker first pose is not refined: re-matching
    around a wrong one finds matches consistent with it and gets it accepted (on
    the room's 150 test frames, refining from 12 inliers accepted 9 poses more than
    5 cm off instead of 2, at the same recall)."""
    guided_polish_px: float = 2.0
    """The guided pose's last refinement uses only the guided matches within this
    many pixels (inliers still counted at ``ransac_threshold_px``; 0 disables,
    :func:`.pnp.refine_pose`). Median error on the room test split 0.22 -> 0.18 cm,
    the apartment's 0.54 -> 0.43 cm (README, Benchmarks, ``splatloc-bench``)."""
    min_inliers: int = AcceptConfig.min_inliers
    """Fewest PnP inliers to accept a pose (and to refine it by guided matching)."""
    min_inlier_ratio: float = AcceptConfig.min_inlier_ratio
    """Fewest inliers per match to accept a pose (see ``AcceptConfig``)."""
    max_reprojection_error_px: float = AcceptConfig.max_reprojection_error_px
    """Largest mean inlier reprojection error to accept a pose."""
    query_warps: tuple[tuple[float, ...], ...] = (
        (45.0, 1.0, 1.0),
        (-45.0, 1.0, 1.0),
        (0.0, 0.5, 0.5),
        (0.0, 1.0, STRETCH),
    )
    """(angle_deg, scale_x, scale_y) warps of a query the unwarped attempt rejects
    (an (angle_deg, scale) pair means (angle_deg, scale, scale)): each turns it
    in-plane (counter-clockwise, about the image centre), then scales it across and
    down (:mod:`splatloc_rt.warp`) before extraction; the accepted pose with most
    inliers wins, rival poses elsewhere reject the frame as ambiguous; () disables.
    ALIKED descriptors are neither rotation- nor scale-invariant: a phone in
    portrait or a steep look down at a wall sees the mapped textures turned, a
    view 3x closer than the mapping sees them at a scale the extractor's two
    pyramid levels do not reach (the zoom out, equal scales < 1), and a floor seen
    more steeply than the mapping saw it is foreshortened down the image (the
    stretch x sqrt 2 down: ASIFT's tilt simulation along one axis; the same
    across, ``(0, STRETCH, 1)``, adds right poses and near misses alike, so it is
    not a default). On the room's viewpoint split the turns took 5cm/5deg from
    60.7 to 66.0 % and the zoom to 74.0 % (test split 98.0 to 99.3 %), 0 wrong
    poses (demo report; README, "Decisions"); the stretch: README, "Decisions".
    No quarter turns (90, 1) by default: a phone held in portrait is turned
    upright by its ``gravity`` (rolled test views, ``splatloc-synth --roll 90``:
    100 % of the room's test path, 188 ms median, with gravity and with or
    without them), while without gravity they cost 8 wrong poses on room seed 7's
    viewpoint split (28 -> 20, right 107 -> 109; three other splits unchanged
    frame for frame). Without gravity, portrait queries need them back: 22 % of
    that path without, 100 % with, at 1.5 s a frame (README, "Decisions").
    Each warp costs one extraction, paid only by frames the first attempt rejects
    (with a measured gravity, the first attempt is already turned upright); flat
    (blank) frames are not retried, nor video frames localized from a prior; with
    ``latency_budget_ms`` set, no warp starts once the frame has spent it."""
    max_clipped_fraction: float = AcceptConfig.max_clipped_fraction
    """Frames with more of their pixels clipped (over- or under-exposed) are
    rejected before extraction, with the reason (1 disables; ``AcceptConfig``)."""
    min_confidence: float = AcceptConfig.min_confidence
    """Smallest ``LocalizeResult.confidence`` accepted (0: only the three rules above
    and the ambiguity test); see :mod:`splatloc_rt.accept`."""
    ambiguity_ratio: float = AcceptConfig.ambiguity_ratio
    """A pose far from the first with this share of its inliers (RANSAC on the
    matches the first does not explain) flags the frame ambiguous and rejects it
    (> 1 disables the test)."""
    rival_search: str | None = None
    """Where that second pose is looked for: ``"candidates"``, the first-round
    matches to the retrieved keyframes' landmarks; ``"map"``, also every keypoint
    matched to the look-alikes of the first pose's inliers anywhere in the map
    (:data:`LOOKALIKES` each, the inliers left out): the copy of a tiled wall
    that every keypoint's nearest landmark missed. A rejected attempt goes on to
    the retries (``wide_top_k``, the warps). None: the map's extractor's default
    (:data:`RIVAL_SEARCH`). ALIKED maps, against "candidates": room seed 7's
    viewpoint split 103 / 32 -> 107 / 28 right / wrong, apartment seed 8's 182 / 5
    -> 183 / 4, room seeds 5 and 0 unchanged frame for frame; 198 -> 215 ms
    median per frame on the room map and 0.3 s more to create the Localizer
    (README, "Held-out scenes")."""
    max_gravity_deg: float = AcceptConfig.max_gravity_deg
    """With a measured ``gravity`` passed to ``localize``, the largest angle between
    it and the pose's gravity (the map's down seen from the pose) accepted."""
    threads: int = 2
    """Threads for onnxruntime (intra-op), OpenCV and the first match (its chunks
    of query rows, :func:`~splatloc_rt.match.match_descriptors`); numpy's BLAS
    runs on one during a call (:mod:`splatloc_rt.blas`)."""
    memory_arena: bool = True
    """Keep onnxruntime's memory arena between frames (faster; False frees the
    extractor's activations after each run and hands the freed pages back to the
    OS after each frame: XFeat room map 225 -> 130 MB resident between frames in
    a fresh process, for 3-5 ms of release plus the next frame's page faults;
    ``splatloc-bench`` measures both)."""
    latency_budget_ms: float | None = None
    """Per-frame latency target in ms. A warp (``query_warps``) starts only when the
    frame's time so far plus one attempt (the median of recent first attempts) fits
    in it; and after a frame over it, the next frames run PnP without USAC's local
    optimisation (half its time; ``degraded``) until one is well under it — unless
    extraction alone exceeds it, which nothing later can mend (a warning says so,
    once). XFeat room map, 100 ms: median 84 ms, recall 98.7 % as without a
    budget (README, "Decisions"). None: no budget; the map's suggested budget
    (``map_budgets``) is not enforced."""
    memory_budget_mb: float | None = None
    """Resident-memory target; :meth:`Localizer.memory_report` compares against it."""
    video_max_gap_ms: float = 500.0
    """In video mode, a prior pose older than this is not used."""
    video_margin_px: float = 48.0
    """In video mode, landmarks projecting this far outside the image are kept."""
    video_tracking: bool = True
    """In video mode, follow the last pose's inlier landmarks into the next frame by
    optical flow (:mod:`splatloc_rt.track`) and solve PnP on them, with no
    extraction; a full localization (culled by the prior) runs instead when fewer
    than ``video_min_tracks`` survive, when the tracked pose fails the checks, or
    after ``video_refresh_frames`` tracked frames. README, "Video"."""
    video_min_tracks: int = 100
    """Fewest surviving tracks to solve a frame from them. Fewer, bunched where
    the view is leaving the mapped surfaces, let the error grow: XFeat apartment
    map, 92.4 % of the frames within 5cm/5deg at 50, 99.6 % at 100 (README,
    "Video")."""
    video_refresh_frames: int = 15
    """Tracked frames (0.5 s at 30 fps) before a full localization renews the
    tracks: new landmarks come into view, and slipped tracks are replaced."""
    descriptors: str = "auto"
    """Landmark descriptors from the map's baked table ("baked"), its ONNX decoder
    ("decoder"), or baked when present ("auto")."""
    decoder_cache_size: int = 50_000
    """Landmark descriptors the decoder cache keeps (decoder maps only)."""

    def __post_init__(self) -> None:
        for name in ("max_keypoints", "retrieval_top_k", "max_candidates"):
            v = getattr(self, name)
            if v is not None and (int(v) != v or v < 1):
                raise ValueError(f"LocalizerOptions.{name} must be >= 1 or None")
        if int(self.wide_top_k) != self.wide_top_k or self.wide_top_k < 0:
            raise ValueError(
                "LocalizerOptions.wide_top_k must be an int >= 0 (0 disables the "
                f"wide try), got {self.wide_top_k!r}"
            )
        q = self.quick_keypoints
        if q is not None and (int(q) != q or q < 0):
            raise ValueError(
                "LocalizerOptions.quick_keypoints must be an int >= 0 or None"
            )
        for name in (
            "min_inliers",
            "ransac_iterations",
            "threads",
            "video_min_tracks",
            "video_refresh_frames",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"LocalizerOptions.{name} must be >= 1")
        if not 0 <= self.min_inlier_ratio <= 1:
            raise ValueError("LocalizerOptions.min_inlier_ratio must be in [0, 1]")
        given = self.query_warps
        warps = tuple(map(_as_warp, given)) if isinstance(given, tuple) else (None,)
        if None in warps:
            raise ValueError(
                "LocalizerOptions.query_warps must be a tuple of (angle_deg, "
                "scale_x, scale_y) (or (angle_deg, scale)) with angle in (-180, 180],"
                " scales in [0.25, 2], equal scales at most 1 (a zoom out), not "
                f"(0, 1, 1) (the unwarped attempt), got {given!r}"
            )
        object.__setattr__(self, "query_warps", warps)  # one form inside
        if len(set(warps)) != len(warps):
            raise ValueError(f"LocalizerOptions.query_warps repeats a warp: {warps!r}")
        if not 0 <= self.min_confidence <= 1:
            raise ValueError(
                "LocalizerOptions.min_confidence must be in [0, 1] (0: rules only)"
            )
        if not 0 < self.max_clipped_fraction <= 1:
            raise ValueError(
                "LocalizerOptions.max_clipped_fraction must be in (0, 1] (1 disables)"
                f", got {self.max_clipped_fraction!r}"
            )
        if not (math.isfinite(self.ambiguity_ratio) and self.ambiguity_ratio > 0):
            raise ValueError(
                "LocalizerOptions.ambiguity_ratio must be a finite number > 0 "
                "(> 1 disables the second-hypothesis test)"
            )
        if self.rival_search not in (None, "candidates", "map"):
            raise ValueError(
                "LocalizerOptions.rival_search must be 'candidates', 'map' or None "
                f"(the extractor's default), got {self.rival_search!r}"
            )
        if not (math.isfinite(self.max_gravity_deg) and self.max_gravity_deg > 0):
            raise ValueError(
                "LocalizerOptions.max_gravity_deg must be a finite number > 0, got "
                f"{self.max_gravity_deg!r}"
            )
        if not self.ransac_threshold_px > 0:
            raise ValueError("LocalizerOptions.ransac_threshold_px must be > 0")
        if not 0 <= self.guided_polish_px < self.ransac_threshold_px:
            raise ValueError(
                "LocalizerOptions.guided_polish_px must be in [0, ransac_threshold_px)"
                f" (0 disables), got {self.guided_polish_px}"
            )
        if self.prosac_order not in ("margin", "similarity"):
            raise ValueError(
                "LocalizerOptions.prosac_order must be 'margin' or 'similarity', "
                f"got {self.prosac_order!r}"
            )
        for name in ("latency_budget_ms", "memory_budget_mb"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"LocalizerOptions.{name} must be > 0 or None")


@dataclass(frozen=True)
class LocalizeResult:
    """What one query produced (pycolmap-style pose: world-to-camera)."""

    success: bool
    cam_from_world: np.ndarray = field(repr=False)
    """4x4 world-to-camera; identity when ``success`` is False."""
    num_keypoints: int = 0
    num_candidates: int = 0
    num_matches: int = 0
    num_inliers: int = 0
    reprojection_error_px: float = float("inf")
    """Mean reprojection error of the inliers (at the extractor's resolution)."""
    retrieved: tuple[int, ...] = ()
    """Keyframe ids retrieved (empty when the video prior was used)."""
    used_prior: bool = False
    """True when the previous pose culled the landmarks (video mode)."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    """Milliseconds per stage and ``total``."""
    reason: str = ""
    """Why the query failed, or why it ran degraded; empty otherwise."""
    degraded: bool = False
    """True when the latency budget made this frame's PnP lean (no USAC local
    optimisation; ``reason`` says so)."""
    inliers: np.ndarray | None = field(default=None, repr=False)
    """(num_matches, 4) float32 rows (u, v, landmark id, inlier) for drawing."""
    query_warp: tuple[float, float, float] = (0.0, 1.0, 1.0)
    """(angle_deg, scale_x, scale_y) warp of the query that gave this pose, or this
    hypothesis when PnP ran ((0, 1, 1): none; see ``LocalizerOptions.query_warps``;
    with a measured gravity the turns start from the upright one,
    :func:`upright_turn_deg`). Keypoints are in the given image."""
    confidence: float = 0.0
    """Calibrated probability in [0, 1] that the pose is within 5 cm / 5 deg
    (:mod:`splatloc_rt.accept`; fitted on scenes the reported tests never see). Set
    for rejected hypotheses too; 0 when PnP found none."""
    ambiguous: bool = False
    """True when a second pose far from this one had comparable support (a twin
    place or repeated object): the frame is rejected, whatever the inlier count."""
    evidence: dict[str, float] = field(default_factory=dict, repr=False)
    """The acceptance evidence (:data:`splatloc_rt.accept.FEATURES` and more)."""
    hypothesis_from_world: np.ndarray | None = field(default=None, repr=False)
    """The pose PnP found, also when it was rejected (None: no pose). For
    evaluation curves only: a rejected hypothesis must not anchor content."""
    tracked: bool = False
    """True when the pose came from following the previous frame's landmarks by
    optical flow (video mode, ``LocalizerOptions.video_tracking``), with no
    extraction; ``confidence`` is then that of the localization they came from."""
    quick: bool = False
    """True when the quick first match decided the frame
    (``LocalizerOptions.quick_keypoints``): the full match did not run."""
    retries: tuple[LocalizeResult, ...] = field(default=(), repr=False)
    """Each retry of a frame whose first attempt was rejected (the wide retrieval,
    the warps; ``LocalizerOptions.wide_top_k``, ``query_warps``), in order, accepted
    or not, without ``inliers``. The confidence model judges every try, so its
    calibration needs them all (``splatloc-eval`` records them): the rejected tries
    of turned queries were the wrong poses that a fit on first attempts accepted."""

    @property
    def quat_wxyz(self) -> np.ndarray:
        return matrix_to_quat_wxyz(self.cam_from_world[:3, :3])

    @property
    def t(self) -> np.ndarray:
        return self.cam_from_world[:3, 3].copy()

    def to_hloc_line(self, name: str) -> str:
        """``name qw qx qy qz tx ty tz`` (world-to-camera), hloc's pose format."""
        if not self.success:
            raise ValueError(f"{name}: no pose to write ({self.reason})")
        vals = [*self.quat_wxyz, *self.t]
        return " ".join([name, *(repr(float(v)) for v in vals)])


_RIVAL_DISTANCE_M, _RIVAL_ANGLE_DEG = 0.05, 5.0
"""Two warps' poses farther apart than this, the second with ``ambiguity_ratio`` of
the first's inliers, make the frame ambiguous. The recall bar, tighter than the
second-hypothesis test's 0.5 m / 10 deg (:mod:`.accept`): both poses passed every
rule already, so any disagreement beyond the error users accept is a twin."""
_ZOOM_SLACK = 4.0 / 3.0
"""A pose from a query zoomed out by s must be within (4/3) s of its inliers'
keyframe distance: at least 1.5x closer for s = 0.5, where the unwarped query's
own half-resolution level stops reaching."""
_LOOKALIKE_ROWS = 256
"""Rows of the look-alike table computed at a time (bounded scratch memory)."""


_TUNABLE_SHARE = 0.25
"""PnP goes lean only when the stages after extraction took more than this share
of an exceeded budget: otherwise extraction alone is over it, and a leaner PnP
would cost accuracy for nothing."""
_RECOVER_BELOW = 0.7
"""A frame this far under budget brings the full PnP back; the gap to 1 keeps the
choice from flipping at every frame around the budget."""
_ATTEMPT_WINDOW = 8
"""Recent first attempts whose median time predicts what one more (a warp) costs."""

log = logging.getLogger("splatloc_rt")


def _as_warp(w) -> tuple[float, float, float] | None:
    """One ``query_warps`` entry, (angle, scale) or (angle, scale_x, scale_y), as
    the float triple (an (angle, scale) pair scales both ways); None when it is not
    a valid warp (see ``LocalizerOptions.query_warps``)."""
    if not (
        isinstance(w, tuple)
        and len(w) in (2, 3)
        and all(isinstance(v, int | float) and math.isfinite(v) for v in w)
    ):
        return None
    angle, sx, sy = map(float, w if len(w) == 3 else (*w, w[1]))
    ok = (
        -180 < angle <= 180
        and 0.25 <= sx <= 2
        and 0.25 <= sy <= 2
        and (sx != sy or sx <= 1)
        and (angle, sx, sy) != (0, 1, 1)
    )
    return (angle, sx, sy) if ok else None


def _warp_name(warp: tuple[float, float, float]) -> str:
    angle, sx, sy = warp
    parts = [f"turn {angle:g} deg"] if angle else []
    if sx == sy != 1:
        parts.append(f"zoom x{sx:g}")
    elif sx != sy:
        parts.append(
            f"stretch down x{sy:.2f}" if sx == 1
            else f"stretch across x{sx:.2f}" if sy == 1
            else f"scale x{sx:.2f} across, x{sy:.2f} down"
        )  # fmt: skip
    return " + ".join(parts)


UPRIGHT_MIN_DEG = 15.0
"""A measured gravity this far (or more) from the image's down turns the query
upright before its first extraction; closer, the descriptors take the roll."""


def upright_turn_deg(gravity: np.ndarray | None) -> float:
    """The in-plane turn (``warp.warp_matrix``'s sense) that brings a measured
    ``gravity`` (camera axes) onto the image's down, as the map's level keyframes
    saw the world; 0 without gravity, under ``UPRIGHT_MIN_DEG``, or for a camera
    looking straight up or down (no image-plane gravity to turn)."""
    if gravity is None or math.hypot(gravity[0], gravity[1]) < 0.2:
        return 0.0
    turn = -math.degrees(math.atan2(gravity[0], gravity[1]))
    return turn if abs(turn) >= UPRIGHT_MIN_DEG else 0.0


def _wrapped(angle_deg: float) -> float:
    """An angle in (-180, 180]."""
    a = (angle_deg + 180.0) % 360.0 - 180.0
    return 180.0 if a == -180.0 else a


def _flat(image: np.ndarray) -> bool:
    """No texture a turn could change: every 8th pixel within 1 grey level."""
    return float(image[::8, ::8].std()) < 1.0


_SAME_POSE_M, _SAME_POSE_DEG = 0.01, 1.0
"""Two poses of one frame (its tracks', a full localization's or older tracks')
agree within this, and only then do new tracks localize frames on their own. At
2 cm / 2 deg two XFeat near-misses 2-3.5 cm off confirmed each other and the
tracks carried them 5-8 cm off for 15 frames (apartment: 92.0 % within 5cm/5deg,
99.6 % at 1 cm / 1 deg; README, "Video")."""


def _same_pose(a: np.ndarray, b: np.ndarray) -> bool:
    dt, dr = pose_error(a, b)
    return dt <= _SAME_POSE_M and dr <= _SAME_POSE_DEG


def _added(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """Stage timings of two tries of one frame, added up."""
    return {k: a.get(k, 0.0) + b.get(k, 0.0) for k in {*a, *b}}


def _failed(reason: str, facts: dict, **measured) -> LocalizeResult:
    """A rejected try: what the stages before the failing one counted, and why."""
    return LocalizeResult(False, np.eye(4), reason=reason, **facts, **measured)


def _judged(
    pnp: PnPResult,
    verdict: Assessment,
    rows: np.ndarray,
    facts: dict,
    warp: tuple[float, float, float],
) -> LocalizeResult:
    """The try's result once :func:`.accept.assess` has judged its pose."""
    measured = {
        "num_inliers": pnp.num_inliers,
        "reprojection_error_px": pnp.reprojection_error_px,
        "inliers": rows,
        "confidence": verdict.confidence,
        "ambiguous": verdict.ambiguous,
        "evidence": verdict.evidence,
        "hypothesis_from_world": pnp.cam_from_world if pnp.success else None,
        "query_warp": warp,
    }
    if verdict.reason:
        return _failed(verdict.reason, facts, **measured)
    degraded = "degraded: lean PnP for the latency budget" if facts["degraded"] else ""
    return LocalizeResult(
        True, pnp.cam_from_world, reason=degraded, **facts, **measured
    )


STAGES: tuple[str, ...] = (
    "extract",
    "retrieve",
    "cull",
    "decode",
    "match",
    "pnp",
    "guided",
    "accept",
    "track",
    "release",
)
"""The stages ``LocalizeResult.timings_ms`` times, in pipeline order (plus "total");
"track" runs instead of the rest on frames video mode tracks; "release" (handing
freed memory back to the OS) only with ``memory_arena=False``."""


class _Timer:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t0 = time.perf_counter()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t = time.perf_counter()
        yield
        self.ms[name] = self.ms.get(name, 0.0) + 1e3 * (time.perf_counter() - t)

    def total(self) -> dict[str, float]:
        return {**self.ms, "total": 1e3 * (time.perf_counter() - self._t0)}


@dataclass(frozen=True)
class _Try:
    """One try of a frame, as every stage after the first match reads it: the
    query's keypoints (original image pixels) and unit descriptors, the candidate
    landmarks with their descriptors and view layers (``views``; [] in the quick
    match, which uses the fused descriptors alone), the frame's ``timer``, and how
    the try was asked for: ``retrieved``, the keyframes retrieval agreement reads
    (the first ``retrieval_top_k``, also of a wide try), the prior, gravity, warp."""

    kp: np.ndarray
    desc: np.ndarray
    cam: Camera
    ids: np.ndarray
    lm_desc: np.ndarray
    views: list[np.ndarray]
    timer: _Timer
    retrieved: tuple[int, ...]
    prior: np.ndarray | None
    gravity: np.ndarray | None
    warp: tuple[float, float, float]


class Localizer:
    """Localize camera frames against one ``.slmap``. Create with :meth:`from_file`
    or :meth:`from_bytes`; use as a context manager or call :meth:`close`.

    Thread safety: a Localizer may be shared between threads. Each public call holds
    its lock, so calls run one at a time (results equal those of the same calls made
    in sequence; for parallel speed use one Localizer per thread), and ``close()``
    waits for a running call; calls after it raise RuntimeError."""

    def __init__(self, map_file: MapFile, options: LocalizerOptions | None) -> None:
        self._lock = threading.RLock()
        self._map = map_file
        opt = options or LocalizerOptions()
        b = map_file.budgets
        self.options = replace(
            opt,
            max_keypoints=opt.max_keypoints or b.max_keypoints,
            retrieval_top_k=opt.retrieval_top_k or b.retrieval_top_k,
            max_candidates=opt.max_candidates or b.max_candidates,
            memory_budget_mb=opt.memory_budget_mb or b.memory_mb,
            ratio_test=(
                RATIO_TEST.get(map_file.extractor.model_name, RATIO)
                if opt.ratio_test is None
                else opt.ratio_test
            ),
            quick_keypoints=(
                QUICK_KEYPOINTS.get(map_file.extractor.model_name, 768)
                if opt.quick_keypoints is None
                else opt.quick_keypoints
            ),
            rival_search=opt.rival_search
            or RIVAL_SEARCH.get(map_file.extractor.model_name, "map"),
        )
        cv2.setNumThreads(self.options.threads)
        # the first match's chunks of query rows run on these (match_descriptors)
        self._pool = (
            ThreadPoolExecutor(self.options.threads, thread_name_prefix="splatloc")
            if self.options.threads > 1
            else None
        )
        rss0 = resident_bytes()
        ex = map_file.extractor
        if map_file.decoder is not None:  # every graph is checked before any session
            check_decoder(map_file.decoder)
        self._extractor = Extractor.from_section(
            ex,
            threads=self.options.threads,
            memory_arena=self.options.memory_arena,
        )
        rss1 = resident_bytes()
        self._xyz = map_file.landmarks.positions().astype(np.float32)
        self._saliency = np.asarray(map_file.landmarks.saliency, np.float64)
        self._descriptors = DescriptorSource(
            map_file,
            self._xyz,
            self.options.threads,
            self.options.decoder_cache_size,
            self.options.descriptors,
        )
        self._session_bytes = {
            "extractor_session": max(0, rss1 - rss0),
            "decoder_session": self._descriptors.session_bytes,
        }
        o = self.options
        self._pnp = PnPOptions(
            threshold_px=o.ransac_threshold_px,
            iterations=o.ransac_iterations,
            confidence=o.ransac_confidence,
            backend=o.pnp_backend,
        )
        self._accept = AcceptConfig(
            min_inliers=o.min_inliers,
            min_inlier_ratio=o.min_inlier_ratio,
            max_reprojection_error_px=o.max_reprojection_error_px,
            min_confidence=o.min_confidence,
            ambiguity_ratio=o.ambiguity_ratio,
            max_gravity_deg=o.max_gravity_deg,
            max_clipped_fraction=o.max_clipped_fraction,
            weights=EXTRACTOR_WEIGHTS.get(ex.model_name, DEFAULT_WEIGHTS),
        )
        kf = map_file.keyframes
        self._kf_index = KeyframeIndex.from_poses(
            kf.camera_to_world, kf.visible_offsets, kf.visible_indices
        )
        self.map_budgets = b
        """The map's suggested budgets (informational; options decide)."""
        self._codebook = np.asarray(map_file.retrieval.codebook, np.float32)
        # fp32 once, not per query (rank converts fp16 storage each call)
        self._global = np.asarray(map_file.keyframes.global_descriptors, np.float32)
        self._attempt_ms: deque[float] = deque(maxlen=_ATTEMPT_WINDOW)
        self._features: dict[tuple[float, float], Features] = {}  # this frame's
        self._extract_ms: deque[float] = deque(maxlen=_ATTEMPT_WINDOW)
        self._warned_unreachable = False
        self._warned_down = False
        self._prior: tuple[np.ndarray, float] | None = None
        self._tracks: Tracks | None = None
        self._witness: Tracks | None = None  # old confirmed tracks checking new ones
        # PnP without USAC's local optimisation, half its time: for tracked frames,
        # and frames after one over the latency budget (:meth:`_finish`)
        self._lean_pnp = replace(self._pnp, local_optimization=False)
        self._lean = False  # the budget runs PnP lean
        self._last_ts: float | None = None
        self._closed = False
        self._kf_distance: np.ndarray | None = None
        self._lookalike: np.ndarray | None = None
        if o.rival_search == "map":  # at start-up, not on the first frame
            self._lookalikes()

    @classmethod
    def from_file(
        cls, path: str | os.PathLike, options: LocalizerOptions | None = None
    ) -> Localizer:
        """Open and validate a map file (``MapFormatError`` when it is bad)."""
        if not Path(path).exists():
            raise FileNotFoundError(f"map file {path} does not exist")
        return cls(MapFile.open(path), options)

    @classmethod
    def from_bytes(cls, data, options: LocalizerOptions | None = None) -> Localizer:
        """Validate a map held in memory (``MapFormatError`` when it is bad)."""
        return cls(MapFile.from_bytes(data), options)

    def __enter__(self) -> Localizer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release the sessions and the map (after a running call); further calls
        raise RuntimeError."""
        with self._lock:
            if not self._closed:
                self._closed = True
                if self._pool is not None:
                    self._pool.shutdown()
                self._extractor = None
                self._descriptors = None
                self._map.close()

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) the extractor runs at (the map's extractor section);
        other sizes are resized to it. RuntimeError after ``close()``."""
        with self._lock:
            self._check_open()
            return self._extractor.width, self._extractor.height

    # ------------------------------------------------------------------ public
    def localize(
        self, image: np.ndarray, camera: Camera, gravity=None
    ) -> LocalizeResult:
        """Localize one frame from scratch (retrieval, no prior).

        ``gravity``: the device's measured gravity at this frame (ARKit, ARCore and
        headsets give it), a 3-vector pointing down in the camera's OpenCV axes
        (x right, y down, z forward; ``(0, 1, 0)`` for a level camera), any length.
        A pose that tilts the map's down direction more than ``max_gravity_deg``
        from it is rejected (:mod:`splatloc_rt.accept`), and a query rolled
        ``UPRIGHT_MIN_DEG`` or more (a phone in portrait) is turned upright before
        its first extraction, the warps' turns counting from there. None: neither."""
        with self._lock, one_thread():
            self._check_open()
            image, camera = self._prepare(image, camera)
            g = self._gravity(gravity)
            res = self._too_clipped(image) or self._run(image, camera, None, g)
            return self._released(res)

    def localize_for_video(
        self, image: np.ndarray, camera: Camera, timestamp_ms: float, gravity=None
    ) -> LocalizeResult:
        """Localize a frame of a stream: the last accepted pose, if recent, culls the
        landmarks directly and retrieval is skipped; on failure it falls back to
        retrieval. Timestamps must be finite and increase. ``gravity`` as in
        :meth:`localize` (it checks tracked poses too)."""
        with self._lock, one_thread():
            return self._released(self._video(image, camera, timestamp_ms, gravity))

    def _released(self, res: LocalizeResult) -> LocalizeResult:
        """With the arena off, hand the frame's freed memory back to the OS before
        returning; its time is the "release" stage, counted in the total."""
        if self.options.memory_arena:
            return res
        t = time.perf_counter()
        release_free_heap()
        ms = 1e3 * (time.perf_counter() - t)
        total = res.timings_ms.get("total", 0.0) + ms
        return replace(
            res, timings_ms={**res.timings_ms, "release": ms, "total": total}
        )

    def _video(self, image, camera, timestamp_ms, gravity) -> LocalizeResult:
        """One frame of a stream. Confirmed tracks younger than
        ``video_refresh_frames`` give the pose alone. New tracks with a witness
        (the old tracks, after a renewal) give it when the witness agrees.
        Otherwise a full localization runs (the prior culls, retrieval if that
        fails); the tracks it starts are confirmed when the tracked pose of this
        frame agreed with it, except at a renewal, where the old tracks become the
        witness of the next frame; if a renewal fails, the old tracks go on."""
        self._check_open()
        ts = float(timestamp_ms)
        if not math.isfinite(ts):
            raise ValueError(f"timestamp_ms must be a finite number, got {ts}")
        if self._last_ts is not None and ts <= self._last_ts:
            raise ValueError(
                f"timestamp_ms must increase: got {ts} after {self._last_ts}"
            )
        self._last_ts = ts
        prior = None
        if (
            self._prior is not None
            and ts - self._prior[1] <= self.options.video_max_gap_ms
        ):
            prior = self._prior[0]
        image, camera = self._prepare(image, camera)
        g = self._gravity(gravity)
        if (clipped := self._too_clipped(image)) is not None:
            return clipped  # the tracks wait for the exposure to settle
        o, t, w = self.options, self._tracks, self._witness
        if prior is None:
            t = w = None
        tracked, follows = self._tracked(image, camera, t, g) if t else (None, None)
        if follows is not None and t.confirmed and t.age < o.video_refresh_frames:
            self._tracks = follows
            self._prior = (tracked.cam_from_world, ts)
            return tracked
        spent = tracked.timings_ms if tracked is not None else {}
        if follows is not None and w is not None:  # new tracks, old ones to check
            seen, w_follows = self._tracked(image, camera, w, g)
            spent = _added(spent, seen.timings_ms)
            if w_follows is not None and _same_pose(
                seen.cam_from_world, tracked.cam_from_world
            ):
                self._tracks, self._witness = replace(follows, confirmed=True), None
                self._prior = (tracked.cam_from_world, ts)
                return replace(tracked, timings_ms=spent)
        res = self._run(image, camera, prior, g)
        if prior is not None and not res.success:
            first = res
            res = self._run(image, camera, None, g)
            spent = _added(spent, first.timings_ms)
            why = f"prior failed ({first.reason}), retrieval used"
            res = replace(res, reason=res.reason or why)
        agree = follows is not None and res.success
        agree = agree and _same_pose(tracked.cam_from_world, res.cam_from_world)
        renewal = agree and t.confirmed
        self._tracks, self._witness = None, follows if renewal else None
        if res.success and o.video_tracking:
            # new tracks localize on their own once a second, independent pose
            # agrees with theirs: this one (first tracks) or, at a renewal, that
            # of the old tracks on the next frame (the old ones checking them)
            confirmed = agree and not renewal
            self._tracks = start_tracks(image, res.inliers, res.confidence, confirmed)
        elif follows is not None and t.confirmed:  # renewal failed: keep tracking
            self._tracks = follows
            res, spent = replace(tracked, timings_ms=_added(spent, res.timings_ms)), {}
        if spent:
            res = replace(res, timings_ms=_added(res.timings_ms, spent))
        if res.success:
            self._prior = (res.cam_from_world, ts)
        return res

    def _tracked(
        self, image: np.ndarray, cam: Camera, t: Tracks, gravity: np.ndarray | None
    ) -> tuple[LocalizeResult, Tracks | None]:
        """(the pose from tracks ``t`` followed into ``image``, the tracks it
        leaves) (:mod:`.track`), or (a failure saying why, None): too few tracks
        left, PnP counting too few of them as inliers, or a pose off ``gravity``."""
        o, timer = self.options, _Timer()
        with timer.stage("track"):
            g = to_gray(image)
            pts, ids = follow(t, g)
        n = len(pts)
        if n < o.video_min_tracks:
            return _failed(f"{n} tracks left", {}, timings_ms=timer.total()), None
        with timer.stage("pnp"):
            pnp = estimate_pose(pts, self._xyz[ids], cam, self._lean_pnp)
        # most tracks must agree: a tracked frame skips the acceptance model
        need = max(o.min_inliers, n // 2)
        if (
            not pnp.success
            or pnp.num_inliers < need
            or pnp.reprojection_error_px > o.max_reprojection_error_px
        ):
            reason = f"{pnp.num_inliers} of {n} tracks fit a pose"
            return _failed(reason, {}, timings_ms=timer.total()), None
        if gravity is not None and (
            off := gravity_reason(
                gravity_tilt_deg(pnp.cam_from_world, gravity, self._kf_index.down),
                self._accept.max_gravity_deg,
            )
        ):
            return _failed(f"tracked: {off}", {}, timings_ms=timer.total()), None
        keep = pnp.inlier_mask
        follows = replace(
            t, gray=g, points=pts[keep], landmark_ids=ids[keep], age=t.age + 1
        )
        res = LocalizeResult(
            True,
            pnp.cam_from_world,
            num_keypoints=n,
            num_candidates=len(t.points),
            num_matches=n,
            num_inliers=pnp.num_inliers,
            reprojection_error_px=pnp.reprojection_error_px,
            used_prior=True,
            timings_ms=timer.total(),
            inliers=np.c_[pts, ids, keep].astype(np.float32),
            confidence=t.confidence,
            hypothesis_from_world=pnp.cam_from_world,
            tracked=True,
        )
        return res, follows

    def memory_report(self) -> dict[str, int]:
        """Resident bytes per component: map sections, ONNX sessions, caches, and the
        whole process."""
        with self._lock:
            return self._memory_report()

    def _memory_report(self) -> dict[str, int]:
        self._check_open()
        rep = {f"map.{k}": int(v) for k, v in self._map.section_sizes.items()}
        rep.update(self._session_bytes)
        rep["landmark_positions"] = self._xyz.nbytes
        rep["descriptor_cache"] = self._descriptors.cache_bytes
        table = self._lookalike
        rep["lookalike_table"] = 0 if table is None else table.nbytes
        rep["process_resident"] = resident_bytes()
        return rep

    # ---------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this Localizer is closed; create a new one")

    def _prepare(self, image: np.ndarray, camera: Camera) -> tuple[np.ndarray, Camera]:
        if not isinstance(camera, Camera):
            raise ValueError(
                f"camera must be a splatloc_rt Camera (Camera.pinhole(...)), "
                f"got {type(camera).__name__}"
            )
        if (
            isinstance(image, np.ndarray)
            and image.ndim == 2
            and image.dtype == np.uint8
        ):
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        check_rgb(image)
        camera.check_image(image)
        if image.size == 0:
            raise ValueError("image is empty")
        w, h = self.input_size
        if (camera.width, camera.height) != (w, h):
            image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
            camera = camera.scaled(w, h)
        return np.ascontiguousarray(image), camera

    def _gravity(self, gravity) -> np.ndarray | None:
        """``gravity`` as a unit float64 3-vector (None stays None); warns once when
        the map's keyframes leave its down direction unknown, and ignores it."""
        g = unit_gravity(gravity)
        if g is not None and self._kf_index.down is None:
            if not self._warned_down:
                self._warned_down = True
                log.warning(
                    "gravity is ignored with this map: %s",
                    self._kf_index.down_reason,
                )
            return None
        return g

    @property
    def _pose_pnp(self) -> PnPOptions:
        """PnP settings of the first pose under the budget."""
        return self._lean_pnp if self._lean else self._pnp

    def _too_clipped(self, image: np.ndarray) -> LocalizeResult | None:
        """The rejection of a frame too clipped to localize (timed as "accept"),
        or None (:func:`.accept.exposure_reason`)."""
        t = time.perf_counter()
        reason = exposure_reason(image, self.options.max_clipped_fraction)
        if not reason:
            return None
        ms = 1e3 * (time.perf_counter() - t)
        return _failed(reason, {}, timings_ms={"accept": ms, "total": ms})

    def _run(
        self,
        image: np.ndarray,
        cam: Camera,
        prior: np.ndarray | None,
        gravity: np.ndarray | None,
    ) -> LocalizeResult:
        """Localize a prepared frame (:meth:`_prepare`, :meth:`_gravity`)."""
        timer = _Timer()
        turn = upright_turn_deg(gravity)
        self._features.clear()
        try:
            res = self._attempt(image, cam, prior, gravity, timer, turn, quick=True)
            self._attempt_ms.append(timer.total()["total"])
            if not res.success and prior is None and not _flat(image):
                res = self._warped(image, cam, gravity, turn, timer, res)
        finally:
            self._features.clear()  # this frame's; nothing kept between frames
        return self._finish(replace(res, timings_ms=timer.total()))

    def _warped(
        self,
        image: np.ndarray,
        cam: Camera,
        gravity: np.ndarray | None,
        turn: float,
        timer: _Timer,
        first: LocalizeResult,
    ) -> LocalizeResult:
        """The wide try (``wide_top_k``, on the first attempt's keypoints), then
        every warp of ``query_warps``, turned on from ``turn`` (the upright turn,
        :func:`upright_turn_deg`), within the latency budget; the accepted
        pose with most inliers wins, unless another try accepted a pose elsewhere
        with ``ambiguity_ratio`` (0.5) of its support: repeated textures seen
        turned make such twins (room viewpoint split: a -90deg turn gave 213
        inliers 36 cm off, -45deg 352 on the right pose); that frame is rejected."""
        o = self.options
        budget = o.latency_budget_ms
        one_more = float(np.median(self._attempt_ms))
        tries: list[tuple[str, float, tuple[float, float], int | None]] = [
            (_warp_name(w), _wrapped(turn + w[0]), w[1:], None) for w in o.query_warps
        ]
        if o.wide_top_k > o.retrieval_top_k:  # first: it extracts nothing
            tries.insert(
                0, (f"retrieval of {o.wide_top_k}", turn, (1.0, 1.0), o.wide_top_k)
            )
        tried: list[str] = []
        retries: list[LocalizeResult] = []
        accepted: list[tuple[str, LocalizeResult]] = []
        stopped = ""
        for name, angle, scale, top_k in tries:
            if budget is not None and timer.total()["total"] + one_more > budget:
                more = "more retries" if tried else "a retry"
                stopped = (
                    f"; latency budget {budget:g} ms: no room for {more} "
                    f"(~{one_more:.0f} ms each)"
                )
                break
            tried.append(name)
            res = self._attempt(
                image, cam, None, gravity, timer, angle, scale, top_k=top_k
            )
            zoom = scale[0] == scale[1] < 1
            if res.success and zoom and not self._zoom_agrees(res, scale[0]):
                res = replace(
                    res,
                    success=False,
                    cam_from_world=np.eye(4),
                    reason="zoomed out, yet no closer to its inliers than their "
                    "keyframes",
                )
            retries.append(replace(res, inliers=None))
            if res.success:
                accepted.append((name, res))
        first = replace(first, retries=tuple(retries))
        if not accepted:  # report the first attempt, say what else ran
            if not (tried or stopped):
                return first
            also = f"also rejected after {', '.join(tried)}" if tried else ""
            note = f"{also}{stopped}".lstrip("; ")
            return replace(first, reason=f"{first.reason} ({note})")
        accepted.sort(key=lambda t: -t[1].num_inliers)
        best_name, best = accepted[0]
        for name, other in accepted[1:]:
            dt, dr = pose_error(other.cam_from_world, best.cam_from_world)
            support = o.ambiguity_ratio * best.num_inliers
            if other.num_inliers >= support and (
                dt > _RIVAL_DISTANCE_M or dr > _RIVAL_ANGLE_DEG
            ):
                return replace(
                    first,
                    ambiguous=True,
                    reason=(
                        f"ambiguous: {best_name} and {name} give poses "
                        f"{100 * dt:.0f} cm / {dr:.0f} deg apart with "
                        f"{best.num_inliers} and {other.num_inliers} inliers"
                    ),
                )
        return replace(best, retries=tuple(retries))

    def _zoom_agrees(self, res: LocalizeResult, scale: float) -> bool:
        """A zoomed-out query claims to be closer to its inliers than the
        keyframes that saw them, by about 1/scale; a pose that is not, is a twin
        found at the wrong scale (room viewpoint split, zoom 0.5: right poses have
        a median distance ratio of 0.30-0.58, the one wrong pose 0.72, 1.4 m off)."""
        ids = res.inliers[res.inliers[:, 3] > 0, 2].astype(np.int64)
        centre = camera_center(res.cam_from_world)
        seen = self._keyframe_distance()[ids]
        ok = np.isfinite(seen)
        if not ok.any():
            return False
        d = np.linalg.norm(self._xyz[ids[ok]] - centre, axis=1)
        return float(np.median(d / seen[ok])) <= _ZOOM_SLACK * scale

    def _keyframe_distance(self) -> np.ndarray:
        """Per landmark, its distance to the nearest keyframe that sees it (inf for
        none); computed once, on the first zoomed query."""
        if self._kf_distance is None:
            kf = self._kf_index
            owner = np.repeat(np.arange(len(kf.offsets) - 1), np.diff(kf.offsets))
            idx = np.asarray(kf.indices, np.int64)
            dist = np.linalg.norm(self._xyz[idx] - kf.centres[owner], axis=1)
            best = np.full(len(self._xyz), np.inf)
            np.minimum.at(best, idx, dist)
            self._kf_distance = best
        return self._kf_distance

    def _attempt(
        self,
        image: np.ndarray,
        cam: Camera,
        prior: np.ndarray | None,
        gravity: np.ndarray | None,
        timer: _Timer,
        angle_deg: float = 0.0,
        scale: tuple[float, float] = (1.0, 1.0),
        quick: bool = False,
        top_k: int | None = None,
    ) -> LocalizeResult:
        """One try on the query warped by ``angle_deg`` and ``scale`` (across, down;
        :mod:`.warp`; (0, (1, 1)): as given); stage timings add up in ``timer``
        over the tries. Each stage that leaves too little for the next ends the try
        with its reason.
        ``quick``: first with ``LocalizerOptions.quick_keypoints`` (the first
        attempt of a frame); ``top_k``: keyframes retrieved instead of
        ``retrieval_top_k`` (the wide try)."""
        o = self.options
        kp, desc = self._extract(image, angle_deg, scale, o.max_keypoints, timer)
        facts = {"num_keypoints": len(kp), "degraded": self._lean}
        if len(kp) < 4:
            return _failed(
                "too few keypoints: the image is textureless or blank", facts
            )
        retrieved, ids = self._candidates(
            desc, cam, prior, top_k or o.retrieval_top_k, timer
        )
        facts.update(retrieved=retrieved, used_prior=prior is not None)
        if len(ids) < 4:
            return _failed(
                "no landmarks visible from the retrieved keyframes or the prior", facts
            )
        facts["num_candidates"] = len(ids)
        with timer.stage("decode"):
            lm_desc = self._descriptors(ids)
        warp = (float(angle_deg), *map(float, scale))
        # the first retrieval_top_k of a wide retrieval are the first attempt's
        agree = retrieved[: o.retrieval_top_k]
        t = _Try(kp, desc, cam, ids, lm_desc, [], timer, agree, prior, gravity, warp)
        views = None  # the view layers, decoded when first needed
        if quick and 0 < o.quick_keypoints < len(kp):
            with timer.stage("match"):
                qi, li = self._match(desc[: o.quick_keypoints], lm_desc, [])
            first = self._first_pose(t, qi, li, lean=True)
            if first.num_inliers >= QUICK_SUPPORT * o.min_inliers:
                views = self._views(ids, timer)
                res = self._solve(replace(t, views=views), qi, li, facts, first)
                if res.success:
                    return replace(res, quick=True)
        t = replace(t, views=self._views(ids, timer) if views is None else views)
        with timer.stage("match"):
            qi, li = self._match(desc, lm_desc, t.views)
        return self._solve(t, qi, li, facts)

    def _solve(
        self, t: _Try, qi: np.ndarray, li: np.ndarray, facts: dict, first=None
    ) -> LocalizeResult:
        """The try's pose from first-round matches (query indices ``qi``,
        candidate indices ``li``, best first): PnP (unless ``first``, the quick
        branch's, is given), guided re-matching over every keypoint and layer, the
        acceptance rules."""
        facts = {**facts, "num_matches": len(qi)}
        if len(qi) < self.options.min_inliers:
            return _failed(
                f"{len(qi)} matches, fewer than min_inliers "
                f"{self.options.min_inliers}: an unmapped or textureless view",
                facts,
            )
        if first is None:
            first = self._first_pose(t, qi, li)
        pnp, pq, pl = self._pose(t, first, qi, li)
        facts["num_matches"] = len(pq)
        kp, ids = t.kp, t.ids
        with t.timer.stage("accept"):
            verdict = assess(
                pnp, kp[pq], ids[pl], self._xyz, t.cam, self._accept, self._pnp,
                keyframes=self._kf_index,
                retrieved=t.retrieved if t.prior is None else None,
                first_points2d=kp[qi], first_landmark_ids=ids[li], gravity=t.gravity,
                rivals=(
                    (lambda inl: self._map_rivals(t, inl))
                    if self.options.rival_search == "map" else None
                ),
            )  # fmt: skip
        rows = np.c_[kp[pq], ids[pl], pnp.inlier_mask].astype(np.float32)
        return _judged(pnp, verdict, rows, facts, t.warp)

    def _extract(
        self,
        image: np.ndarray,
        angle_deg: float,
        scale: tuple[float, float],
        n_kp: int,
        timer: _Timer,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(keypoints, descriptors) of the warped query, the best ``n_kp``; each
        warp extracted once per frame (the wide try reuses the first attempt's)."""
        key = (angle_deg, *scale)
        feats = self._features.get(key)
        if feats is None:
            with timer.stage("extract"):
                feats = (
                    extract_warped(self._extractor, image, angle_deg, *scale)
                    if key != (0.0, 1.0, 1.0)
                    else self._extractor(image)
                )
            self._features[key] = feats
        return feats.keypoints[:n_kp], feats.descriptors[:n_kp]

    def _views(self, ids: np.ndarray, timer: _Timer) -> list[np.ndarray]:
        """The candidates' view descriptor layers (virtual close-ups)."""
        with timer.stage("decode"):
            return self._descriptors.views(ids)

    def _match(
        self, desc: np.ndarray, lm_desc: np.ndarray, views: list[np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(query indices, candidate indices): the nearest-neighbour matches best
        first, as PROSAC samples them (``LocalizerOptions.prosac_order``). A
        candidate with view descriptors (``views``: virtual close-ups) matches by
        the most similar of its own."""
        o = self.options
        m = match_descriptors(
            desc,
            lm_desc,
            mutual=o.mutual,
            ratio=o.ratio_test,
            min_similarity=o.min_similarity,
            views=views,
            pool=self._pool,
        )
        quality = m.margin if o.prosac_order == "margin" else m.similarity
        order = np.argsort(-quality, kind="stable")
        return m.query[order], m.landmark[order]

    def _map_rivals(self, t: _Try, inliers: np.ndarray):
        """(pixels, landmark ids): the try's keypoints matched to the look-alikes
        of pose A's ``inliers`` (:meth:`_lookalikes`) but those inliers, most
        similar first (``rival_search="map"``): where the copy of a tiled wall
        shows that every keypoint's nearest landmark missed."""
        table = self._lookalikes()
        short = np.setdiff1d(np.unique(table[inliers]), inliers)
        m = match_descriptors(
            t.desc,
            self._descriptors(short),
            min_similarity=self.options.min_similarity,
            views=self._descriptors.views(short),
            pool=self._pool,
        )
        order = np.argsort(-m.similarity, kind="stable")
        return t.kp[m.query[order]], short[m.landmark[order]]

    def _lookalikes(self) -> np.ndarray:
        """(N, LOOKALIKES) int32: per landmark, the landmarks most similar to its
        fused descriptor (the largest over their view layers), itself left out;
        computed once, when the Localizer is created (5000 landmarks: 160 kB,
        about 13 G multiply-adds in row chunks of bounded scratch memory, 0.34 s
        on 2 cores)."""
        if self._lookalike is None:
            every = np.arange(len(self._xyz))
            base = self._descriptors(every)
            layers = [base, *self._descriptors.views(every)]
            k = max(0, min(LOOKALIKES, len(every) - 1))
            out = np.zeros((len(every), k), np.int32)
            for a in range(0, len(every) if k else 0, _LOOKALIKE_ROWS):
                rows = base[a : a + _LOOKALIKE_ROWS]
                sim = layered_similarity(rows, layers)
                sim[np.arange(len(rows)), every[a : a + len(rows)]] = -np.inf
                out[a : a + len(rows)] = np.argpartition(-sim, k - 1, axis=1)[:, :k]
            self._lookalike = out
        return self._lookalike

    def _first_pose(self, t: _Try, qi, li, lean: bool = False) -> PnPResult:
        """RANSAC PnP on first-round matches, lean (no USAC local optimisation)
        under the latency budget or when ``lean``: the quick match's pose is only
        the seed of guided re-matching, whose refinement on every keypoint decides
        (room test split beside LO: PnP 13.6 -> 4.9 ms median; on five splits no
        verdict changed, poses within 0.4 cm: README, "Decisions")."""
        opt = self._lean_pnp if lean else self._pose_pnp
        with t.timer.stage("pnp"):
            return estimate_pose(t.kp[qi], self._xyz[t.ids[li]], t.cam, opt)

    def _pose(self, t: _Try, pnp: PnPResult, qi, li):
        """(pose, query indices, candidate indices) from the first pose ``pnp``:
        with ``min_inliers`` inliers, guided re-matching (``guided_radius_px``) and
        the better of the two poses with its matches."""
        o = self.options
        if o.guided_radius_px > 0 and pnp.success and pnp.num_inliers >= o.min_inliers:
            with t.timer.stage("guided"):
                pnp, qi, li = self._guided(t, pnp, qi, li)
        return pnp, qi, li

    def _candidates(
        self,
        desc: np.ndarray,
        cam: Camera,
        prior: np.ndarray | None,
        top_k: int,
        timer: _Timer,
    ) -> tuple[tuple[int, ...], np.ndarray]:
        """(retrieved keyframes, candidate landmark ids): the landmarks the ``top_k``
        retrieved keyframes see, or those in the prior pose's frustum, at most
        ``max_candidates``."""
        n_cand = self.options.max_candidates
        retrieved: tuple[int, ...] = ()
        with timer.stage("retrieve"):
            if prior is None:
                g = vlad(desc, self._codebook)
                top, _ = rank(g, self._global, top_k)
                retrieved = tuple(int(i) for i in top)
        with timer.stage("cull"):
            if prior is None:
                kf = self._map.keyframes
                ids, seen_by = visible_from_keyframes(
                    kf.visible_offsets, kf.visible_indices, np.array(retrieved)
                )
                prio = seen_by + self._saliency[ids] / (1.0 + self._saliency.max())
            else:
                mask = in_frustum(
                    self._xyz, prior, cam, margin_px=self.options.video_margin_px
                )
                ids = np.flatnonzero(mask)
                prio = self._saliency[ids]
            ids = limit(ids, prio, n_cand) if len(ids) else ids
        return retrieved, ids

    def _guided(self, t: _Try, pnp: PnPResult, qi, li):
        """Re-match with the first pose's projections, refine that pose on the new
        matches (Levenberg-Marquardt, :func:`.pnp.refine_pose`); keep the result
        whose inliers hold more distinct landmarks. A wrong first pose finds few
        consistent neighbours, a right one recovers the matches nearest-neighbour
        search missed. Refining instead of a second RANSAC: 8.7 -> 2.6 ms median,
        and on the room and apartment viewpoint splits 265 -> 268 of 375 right,
        7 -> 5 wrong (README, Benchmarks, ``splatloc-bench``). Distinct landmarks,
        not inliers: nearest-neighbour matching lets several keypoints take one
        landmark, and counting each made the first pose win against guided support
        that was larger (apartment test frame 33, novel-view map: 405 first-round
        inliers on 339 landmarks against 391 guided; its inlier ratio of 0.26, over
        all 1536 matches, then failed the confidence model). Similarity is the
        first round's: the most similar of a landmark's descriptors (``views``)."""
        o = self.options
        T = pnp.cam_from_world
        pc = self._xyz[t.ids].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        uv, _ = t.cam.project(pc)
        gq, gl, gsim = match_guided(
            t.desc,
            t.kp,
            t.lm_desc,
            uv,
            radius_px=o.guided_radius_px,
            min_similarity=o.min_similarity,
            views=t.views,
        )
        order = np.argsort(-gsim, kind="stable")
        gq, gl = gq[order], gl[order]
        support = len(np.unique(li[pnp.inlier_mask]))
        if len(gq) < max(4, support):
            return pnp, qi, li
        second = refine_pose(
            T, t.kp[gq], self._xyz[t.ids[gl]], t.cam, self._pnp.threshold_px,
            polish_px=o.guided_polish_px,
        )  # fmt: skip
        # guided matches are one-to-one: their inliers are distinct landmarks
        if second.success and second.num_inliers > support:
            return second, gq, gl
        return pnp, qi, li

    def _finish(self, res: LocalizeResult) -> LocalizeResult:
        """Adapt the next frames' PnP to this frame's latency: lean after a frame
        over budget whose stages after extraction took a real share (> 1/4) of it,
        full again after one well under it; never lean when extraction alone
        exceeds the budget (nothing after it could reach it). Fewer keypoints or
        candidates are not a cut: on the XFeat room map they cost 19 points of
        recall for the same budget (README, "Decisions")."""
        budget = self.options.latency_budget_ms
        if budget is None:
            return res
        total = res.timings_ms.get("total", 0.0)
        extract = res.timings_ms.get("extract", 0.0)
        tunable = total - extract
        self._extract_ms.append(extract)
        if extract >= budget:
            typical = float(np.median(self._extract_ms))
            full = len(self._extract_ms) == self._extract_ms.maxlen
            if full and typical >= budget and not self._warned_unreachable:
                self._warned_unreachable = True  # not for one slow frame
                log.warning(
                    "latency_budget_ms=%g is out of reach: extraction alone took "
                    "a median %.0f ms over the last %d frames (a lighter "
                    "extractor, e.g. a map trained with --extractor xfeat, is the "
                    "way under it); PnP stays full",
                    budget,
                    typical,
                    len(self._extract_ms),
                )
        elif total > budget and tunable > _TUNABLE_SHARE * budget:
            self._lean = True
        elif total < _RECOVER_BELOW * budget:
            self._lean = False
        return res
