"""Absolute pose from 2D-3D matches: RANSAC PnP, then Levenberg-Marquardt on inliers.

One signature for every backend (as glue-factory does for its robust estimators):
``estimate_pose(points2d, points3d, camera, options) -> PnPResult``. Backends are
OpenCV's USAC with MAGSAC++ scoring and OpenCV's classic RANSAC with a P3P minimal
solver; both finish with the same LM refinement and inlier re-selection.
``refine_pose`` runs that refinement alone, from a pose the matches were made around.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from .camera import Camera
from .geometry import make_pose

Backend = Literal["usac_magsac", "usac_prosac", "ransac_p3p"]
_FLAGS = {
    "usac_magsac": cv2.USAC_MAGSAC,
    "usac_prosac": cv2.USAC_PROSAC,
    "ransac_p3p": cv2.SOLVEPNP_P3P,
}
_USAC = {
    "usac_magsac": (cv2.SAMPLING_UNIFORM, cv2.SCORE_METHOD_MAGSAC),
    "usac_prosac": (cv2.SAMPLING_PROSAC, cv2.SCORE_METHOD_MSAC),
}
"""(sampler, score) of the USAC backends, for ``local_optimization=False``."""


@dataclass(frozen=True)
class PnPOptions:
    """RANSAC PnP settings."""

    threshold_px: float = 4.0
    """Inlier threshold on the reprojection error, in pixels."""
    iterations: int = 2000
    """Maximum RANSAC iterations."""
    confidence: float = 0.9999
    """RANSAC stopping confidence."""
    backend: Backend = "usac_magsac"
    """Minimal-solver loop: OpenCV USAC with MAGSAC++ scoring, USAC with PROSAC
    sampling (correspondences must come best first: it draws from the top ones
    before the rest), or classic RANSAC with P3P."""
    local_optimization: bool = True
    """USAC's local optimisation of each new best model (USAC backends; False:
    OpenCV's ``UsacParams`` with the same sampler and score and no LO). LO is
    half of a USAC call's time; the LM ``refine`` below runs either way."""
    refine: bool = True
    """Levenberg-Marquardt refinement on the inliers, then inliers re-selected."""
    seed: int = 0
    """OpenCV RNG seed, so results are repeatable."""

    def __post_init__(self) -> None:
        if not self.threshold_px > 0:
            raise ValueError(f"threshold_px must be > 0, got {self.threshold_px}")
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")
        if self.backend not in _FLAGS:
            raise ValueError(
                f"backend must be one of {sorted(_FLAGS)}, got {self.backend!r}"
            )


@dataclass(frozen=True)
class PnPResult:
    """Outcome of one pose estimate."""

    success: bool
    cam_from_world: np.ndarray = field(repr=False)
    """4x4 world-to-camera; identity when ``success`` is False."""
    inlier_mask: np.ndarray = field(repr=False)
    """(N,) bool over the input correspondences."""
    num_inliers: int = 0
    reprojection_error_px: float = float("inf")
    """Mean reprojection error of the inliers."""


def reprojection_errors(
    cam_from_world: np.ndarray,
    points2d: np.ndarray,
    points3d: np.ndarray,
    camera: Camera,
) -> np.ndarray:
    """Pixel distance of each projected 3D point to its 2D point (inf behind camera)."""
    T = np.asarray(cam_from_world, dtype=np.float64)
    pc = np.asarray(points3d, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    uv, z = camera.project(pc)
    err = np.linalg.norm(uv - points2d, axis=1)
    return np.where(z > 0, err, np.inf)


def _pose_and_errors(rvec, tvec, p2, p3, camera) -> tuple[np.ndarray, np.ndarray]:
    """4x4 pose of OpenCV's (rvec, tvec) and its reprojection errors, computed
    once per pose (the final inliers reuse the last refinement's)."""
    R, _ = cv2.Rodrigues(rvec)
    T = make_pose(R, tvec.ravel())
    return T, reprojection_errors(T, p2, p3, camera)


def _failure(n: int) -> PnPResult:
    return PnPResult(False, np.eye(4), np.zeros(n, bool))


def _correspondences(points2d, points3d) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixels and (N, 3) world points as contiguous float64, checked."""
    p2 = np.ascontiguousarray(points2d, dtype=np.float64)
    p3 = np.ascontiguousarray(points3d, dtype=np.float64)
    if p2.ndim != 2 or p2.shape[1] != 2 or p3.shape != (len(p2), 3):
        raise ValueError(
            f"points2d must be (N, 2) and points3d (N, 3), got {p2.shape}, {p3.shape}"
        )
    if not (np.all(np.isfinite(p2)) and np.all(np.isfinite(p3))):
        raise ValueError("correspondences contain NaN or Inf")
    return p2, p3


def estimate_pose(
    points2d: np.ndarray,
    points3d: np.ndarray,
    camera: Camera,
    options: PnPOptions | None = None,
) -> PnPResult:
    """RANSAC PnP on (N, 2) pixels and (N, 3) world points, best matches first;
    needs N >= 4."""
    opt = options or PnPOptions()
    p2, p3 = _correspondences(points2d, points3d)
    n = len(p2)
    if n < 4:
        return _failure(n)
    K = camera.K
    cv2.setRNGSeed(opt.seed)
    try:
        ok, rvec, tvec, inl = _ransac(p3, p2, K, opt)
    except cv2.error:
        # degenerate samples (e.g. all points collinear) make OpenCV throw
        return _failure(n)
    if not ok or inl is None or len(inl) < 4:
        return _failure(n)
    mask = np.zeros(n, bool)
    mask[inl.ravel()] = True
    if not opt.refine:
        T, err = _pose_and_errors(rvec, tvec, p2, p3, camera)
        return _final(T, err, mask, opt.threshold_px)
    return _refined(rvec, tvec, mask, p2, p3, camera, opt.threshold_px)


def refine_pose(
    cam_from_world: np.ndarray,
    points2d: np.ndarray,
    points3d: np.ndarray,
    camera: Camera,
    threshold_px: float,
    polish_px: float = 0.0,
) -> PnPResult:
    """Levenberg-Marquardt from a known pose on the matches it explains within
    ``threshold_px``, inliers re-selected: for matches made around that pose's own
    projections (guided re-matching), where RANSAC from scratch would only find the
    same pose again, at several times the cost. With ``polish_px`` (0 < polish_px
    < threshold_px), a last step refines on the matches within ``polish_px`` only
    and counts the inliers at ``threshold_px`` again: such matches include keypoints
    of neighbouring landmarks, 2-4 px off, that pull the pose."""
    p2, p3 = _correspondences(points2d, points3d)
    T = np.asarray(cam_from_world, dtype=np.float64)
    mask = reprojection_errors(T, p2, p3, camera) < threshold_px
    if mask.sum() < 4:
        return _failure(len(p2))
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    res = _refined(
        rvec, T[:3, 3].reshape(3, 1).copy(), mask, p2, p3, camera, threshold_px
    )
    if not (res.success and 0 < polish_px < threshold_px):
        return res
    T = res.cam_from_world
    close = reprojection_errors(T, p2, p3, camera) < polish_px
    if close.sum() < 4:
        return res
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    _, _, T, err = _lm_step(rvec, T[:3, 3].reshape(3, 1).copy(), close, p2, p3, camera)
    polished = _final(T, err, err < threshold_px, threshold_px)
    return polished if polished.success else res


def _refined(rvec, tvec, mask, p2, p3, camera, threshold_px) -> PnPResult:
    """Refine on ``mask``, re-select the inliers with the better pose, refine."""
    for _ in range(2):
        rvec, tvec, T, err = _lm_step(rvec, tvec, mask, p2, p3, camera)
        new = err < threshold_px
        if new.sum() < 4:
            break
        mask = new
    return _final(T, err, mask, threshold_px)


def _lm_step(rvec, tvec, mask, p2, p3, camera):
    """One Levenberg-Marquardt refinement on ``mask``: (rvec, tvec, pose, errors of
    every correspondence)."""
    rvec, tvec = cv2.solvePnPRefineLM(p3[mask], p2[mask], camera.K, None, rvec, tvec)
    T, err = _pose_and_errors(rvec, tvec, p2, p3, camera)
    return rvec, tvec, T, err


def _final(T, err, mask, threshold_px) -> PnPResult:
    """The pose with the inliers within the threshold (a failure below 4)."""
    mask = mask & (err < threshold_px)
    if mask.sum() < 4:
        return _failure(len(mask))
    return PnPResult(True, T, mask, int(mask.sum()), float(err[mask].mean()))


def _ransac(p3: np.ndarray, p2: np.ndarray, K: np.ndarray, opt: PnPOptions):
    """OpenCV's RANSAC PnP as ``opt`` says: (ok, rvec, tvec, inlier indices)."""
    if opt.local_optimization or opt.backend not in _USAC:
        return cv2.solvePnPRansac(
            p3,
            p2,
            K,
            None,
            iterationsCount=opt.iterations,
            reprojectionError=opt.threshold_px,
            confidence=opt.confidence,
            flags=_FLAGS[opt.backend],
        )
    params = cv2.UsacParams()
    params.sampler, params.score = _USAC[opt.backend]
    params.loMethod = cv2.LOCAL_OPTIM_NULL
    params.threshold = opt.threshold_px
    params.confidence = opt.confidence
    params.maxIterations = opt.iterations
    ok, _, rvec, tvec, inl = cv2.solvePnPRansac(p3, p2, K, None, params=params)
    return ok, rvec, tvec, inl


def rejection_reason(
    result: PnPResult,
    num_matches: int,
    *,
    min_inliers: int,
    min_inlier_ratio: float,
    max_reprojection_error_px: float,
) -> str:
    """Why a pose must not be reported (empty string: accept it). A confident wrong
    pose is worse for AR than none, so all three rules must hold."""
    n = result.num_inliers
    if not result.success:
        return "PnP RANSAC found no consistent pose"
    if n < min_inliers:
        return f"{n} inliers < min_inliers {min_inliers}"
    if n < min_inlier_ratio * num_matches:
        return (
            f"inlier ratio {n / num_matches:.2f} < min_inlier_ratio {min_inlier_ratio}"
        )
    if result.reprojection_error_px > max_reprojection_error_px:
        return (
            f"mean reprojection error {result.reprojection_error_px:.2f} px > "
            f"max_reprojection_error_px {max_reprojection_error_px}"
        )
    return ""
