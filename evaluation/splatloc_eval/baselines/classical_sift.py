"""Classical baseline: OpenCV SIFT + PnP against depth-lifted keyframe keypoints.

The map is what an hloc-style SIFT pipeline would store: per mapping keyframe (every
``keyframe_step``-th valid training frame, as the trainer picks them) its SIFT
descriptors, kept as SIFT's native uint8 (OpenCV's float descriptors hold the
integers 0..255, so this is lossless), the world point of each keypoint lifted with
the keyframe's depth and pose, and a VLAD global descriptor over RootSIFT (L1
normalise, square root: unit L2 vectors whose Euclidean distance is Hellinger's)
with a small k-means codebook. A query is SIFT -> VLAD retrieval of the top-k
keyframes -> RootSIFT nearest neighbours with Lowe's ratio test, per retrieved
keyframe (hloc's pairwise matching: against the union of keyframes the same surface
point seen twice fails its own ratio test; on ``tiny`` the union gives a third of the
inliers), keeping each query keypoint's most similar match -> the runtime's RANSAC
PnP + LM and the same acceptance function as ``splatloc_rt.localizer.Localizer``
(:func:`splatloc_rt.accept.assess`, same thresholds and confidence model; a keyframe
"sees" the points lifted from it), so the comparison isolates the features and the map.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from splatloc_rt.accept import (
    AcceptConfig,
    KeyframeIndex,
    assess,
    exposure_reason,
    unit_gravity,
)
from splatloc_rt.blas import one_thread
from splatloc_rt.camera import Camera
from splatloc_rt.localizer import LocalizeResult, LocalizerOptions
from splatloc_rt.match import match_descriptors
from splatloc_rt.pnp import PnPOptions, estimate_pose
from splatloc_rt.retrieval import rank, vlad
from splatloc_train.codebook import learn_codebook
from splatloc_train.data import Sequence
from splatloc_train.keyframes import select_keyframes

SIFT_DIM = 128


@dataclass(frozen=True)
class SiftMapConfig:
    """How the SIFT map is built and queried (defaults are ``LocalizerOptions``'
    where the two pipelines share a stage)."""

    n_features: int = 2000
    """SIFT keypoints kept per keyframe (OpenCV's ``nfeatures``, strongest first)."""
    query_features: int = 2000
    """SIFT keypoints kept per query."""
    keyframe_step: int = 5
    """Every n-th valid training frame is a keyframe (the trainer's default)."""
    depth_edge_tolerance: float = 0.05
    """A keypoint is lifted only if its 4 depth neighbours are valid and within this
    relative spread (max/min - 1): keypoints on depth edges have no single depth."""
    codebook_size: int = 16
    """VLAD codebook centroids (global descriptor of codebook_size x 128 values)."""
    codebook_samples: int = 100_000
    """At most this many keyframe descriptors (random, seeded) train the codebook."""
    retrieval_top_k: int = 3
    """Keyframes retrieved per query."""
    ratio_test: float = 0.8
    """Lowe ratio on RootSIFT distances (>= 1 disables)."""
    mutual: bool = False
    """Also require the keyframe keypoint's nearest query keypoint to be the match."""
    ransac_threshold_px: float = LocalizerOptions.ransac_threshold_px
    """PnP inlier threshold in pixels."""
    ransac_iterations: int = LocalizerOptions.ransac_iterations
    """Maximum RANSAC iterations."""
    ransac_confidence: float = LocalizerOptions.ransac_confidence
    """RANSAC stopping confidence."""
    pnp_backend: str = PnPOptions.backend
    """"usac_magsac" or "ransac_p3p" (see :mod:`splatloc_rt.pnp`); not the
    localizer's PROSAC, which needs matches best first: these come in query
    keypoint order."""
    min_inliers: int = LocalizerOptions.min_inliers
    """Fewest PnP inliers to accept a pose."""
    min_inlier_ratio: float = LocalizerOptions.min_inlier_ratio
    """Fewest inliers per match to accept a pose."""
    max_reprojection_error_px: float = LocalizerOptions.max_reprojection_error_px
    """Largest mean inlier reprojection error to accept a pose."""
    min_confidence: float = LocalizerOptions.min_confidence
    """Smallest confidence accepted (:mod:`splatloc_rt.accept`)."""
    ambiguity_ratio: float = LocalizerOptions.ambiguity_ratio
    """Second-hypothesis support share that makes a frame ambiguous."""
    max_clipped_fraction: float = LocalizerOptions.max_clipped_fraction
    """Frames with more clipped pixels are rejected before extraction."""
    threads: int = 2
    """OpenCV threads (SIFT and PnP), and the matching's (its query rows in chunks
    over them, as the runtime's localizer)."""
    seed: int = 0
    """Seed of the codebook's k-means and its descriptor sample."""

    def __post_init__(self) -> None:
        for name in (
            "n_features",
            "query_features",
            "keyframe_step",
            "codebook_size",
            "codebook_samples",
            "retrieval_top_k",
            "ransac_iterations",
            "min_inliers",
            "threads",
        ):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"SiftMapConfig.{name} must be an integer >= 1")
        if not self.depth_edge_tolerance >= 0:
            raise ValueError("SiftMapConfig.depth_edge_tolerance must be >= 0")
        if not self.ratio_test > 0:
            raise ValueError("SiftMapConfig.ratio_test must be > 0 (>= 1 disables)")
        # PnPOptions and AcceptConfig validate their fields with their own messages.
        self.pnp_options()
        self.accept_config()

    def accept_config(self) -> AcceptConfig:
        """The acceptance rule, the Localizer's own with these thresholds."""
        return AcceptConfig(
            min_inliers=self.min_inliers,
            min_inlier_ratio=self.min_inlier_ratio,
            max_reprojection_error_px=self.max_reprojection_error_px,
            min_confidence=self.min_confidence,
            ambiguity_ratio=self.ambiguity_ratio,
            max_clipped_fraction=self.max_clipped_fraction,
        )

    def pnp_options(self) -> PnPOptions:
        return PnPOptions(
            threshold_px=self.ransac_threshold_px,
            iterations=self.ransac_iterations,
            confidence=self.ransac_confidence,
            backend=self.pnp_backend,
        )


def detect_sift(image: np.ndarray, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """SIFT on an RGB or gray uint8 image -> keypoints (N, 2) float64 (OpenCV's
    integer pixel centres) and native descriptors (N, 128) uint8."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    kps, desc = cv2.SIFT_create(nfeatures=n_features).detectAndCompute(gray, None)
    if desc is None or not kps:
        return np.zeros((0, 2)), np.zeros((0, SIFT_DIM), np.uint8)
    uv = np.array([k.pt for k in kps], np.float64)
    return uv, np.rint(desc).clip(0, 255).astype(np.uint8)


def root_sift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelovic & Zisserman 2012): L1-normalise, square root; unit L2
    rows (all-zero rows stay zero)."""
    d = np.asarray(desc, np.float32)
    s = d.sum(axis=1, keepdims=True)
    return np.sqrt(np.divide(d, s, out=np.zeros_like(d), where=s > 0))


def lift_keypoints(
    uv: np.ndarray,
    depth: np.ndarray,
    T_wc: np.ndarray,
    camera: Camera,
    edge_tolerance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """World points (M, 3) float64 of the keypoints with a reliable depth, and the
    mask (N,) of those keypoints. Depth is bilinear over the 4 neighbouring pixels,
    used only when all 4 are valid and agree within ``edge_tolerance``."""
    depth = camera.check_depth(depth)
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    u0 = np.floor(uv[:, 0]).astype(np.int64)
    v0 = np.floor(uv[:, 1]).astype(np.int64)
    inside = (u0 >= 0) & (v0 >= 0) & (u0 + 1 < camera.width) & (v0 + 1 < camera.height)
    u0, v0 = np.where(inside, u0, 0), np.where(inside, v0, 0)
    d = np.stack(
        [depth[v0, u0], depth[v0, u0 + 1], depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]],
        axis=1,
    ).astype(np.float64)
    lo, hi = d.min(axis=1), d.max(axis=1)
    ok = inside & (lo > 0) & (hi <= lo * (1.0 + edge_tolerance))
    a, b = uv[:, 0] - u0, uv[:, 1] - v0
    z = (
        d[:, 0] * (1 - a) * (1 - b)
        + d[:, 1] * a * (1 - b)
        + d[:, 2] * (1 - a) * b
        + d[:, 3] * a * b
    )
    pc = camera.backproject(uv[ok], z[ok])
    T = np.asarray(T_wc, np.float64)
    return pc @ T[:3, :3].T + T[:3, 3], ok


@dataclass(frozen=True)
class SiftMap:
    """Per-keyframe SIFT descriptors, their world points and VLAD global descriptors.

    Keyframe k owns rows ``offsets[k]:offsets[k + 1]`` of ``descriptors``, ``points``
    and ``uv``; a row's index is its point id.
    """

    config: SiftMapConfig
    keyframe_names: tuple[str, ...]
    T_wc: np.ndarray = field(repr=False)
    """(K, 4, 4) keyframe camera-to-world poses."""
    offsets: np.ndarray = field(repr=False)
    """(K + 1,) int64 row offsets per keyframe."""
    descriptors: np.ndarray = field(repr=False)
    """(N, 128) uint8 native SIFT descriptors."""
    points: np.ndarray = field(repr=False)
    """(N, 3) float32 world points."""
    uv: np.ndarray = field(repr=False)
    """(N, 2) float32 keypoint pixel in its keyframe (for checks and drawing; not
    needed to localize, so not counted in :attr:`size_bytes`)."""
    global_descriptors: np.ndarray = field(repr=False)
    """(K, codebook_size * 128) float16 unit VLAD vectors (fp16 as in our map)."""
    codebook: np.ndarray = field(repr=False)
    """(codebook_size, 128) float32 RootSIFT centroids."""

    @classmethod
    def build(
        cls,
        sequence: Sequence,
        config: SiftMapConfig | None = None,
        progress: bool = True,
    ) -> SiftMap:
        """Detect, lift and describe every keyframe of a training sequence."""
        from splatloc_rt.cli_support import progress as progress_bar

        if not isinstance(sequence, Sequence):
            raise ValueError(
                "sequence must be a splatloc_train.data.Sequence (e.g. "
                f"open_dataset(path).train), got {type(sequence).__name__}"
            )
        cfg = config or SiftMapConfig()
        cv2.setNumThreads(cfg.threads)
        kf = select_keyframes(sequence, cfg.keyframe_step)
        desc, pts, uvs, counts = [], [], [], []
        for i in progress_bar(
            kf, desc="SIFT keyframes", unit="kf", disable=not progress
        ):
            f = sequence[int(i)]
            uv, d = detect_sift(f.rgb, cfg.n_features)
            xyz, ok = lift_keypoints(
                uv, f.depth, f.T_wc, f.camera, cfg.depth_edge_tolerance
            )
            desc.append(d[ok])
            pts.append(xyz.astype(np.float32))
            uvs.append(uv[ok].astype(np.float32))
            counts.append(int(ok.sum()))
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        descriptors = np.concatenate(desc)
        if len(descriptors) == 0:
            raise ValueError(
                "no SIFT keypoint with valid depth in any keyframe: the training "
                "frames are textureless or their depth is missing"
            )
        rs = root_sift(descriptors)
        rng = np.random.default_rng(cfg.seed)
        sample = rs
        if len(rs) > cfg.codebook_samples:
            sample = rs[np.sort(rng.choice(len(rs), cfg.codebook_samples, False))]
        codebook = learn_codebook(
            sample, min(cfg.codebook_size, len(sample)), seed=cfg.seed
        )
        glob = np.stack(
            [vlad(rs[offsets[k] : offsets[k + 1]], codebook) for k in range(len(kf))]
        )
        return cls(
            cfg,
            tuple(sequence.names[int(i)] for i in kf),
            sequence.T_wc[kf].copy(),
            offsets,
            descriptors,
            np.concatenate(pts),
            np.concatenate(uvs),
            glob.astype(np.float16),
            codebook,
        )

    @property
    def num_keyframes(self) -> int:
        return len(self.offsets) - 1

    @property
    def num_points(self) -> int:
        return len(self.points)

    @property
    def size_bytes(self) -> int:
        """Bytes a device stores to localize: uint8 descriptors, float32 points,
        uint32 offsets, fp16 global descriptors, float32 codebook."""
        return int(
            self.descriptors.nbytes
            + self.points.nbytes
            + 4 * len(self.offsets)
            + self.global_descriptors.nbytes
            + self.codebook.nbytes
        )

    def memory_bytes(self) -> int:
        """Bytes of the arrays this object holds in memory."""
        return int(
            sum(
                a.nbytes
                for a in (
                    self.T_wc,
                    self.offsets,
                    self.descriptors,
                    self.points,
                    self.uv,
                    self.global_descriptors,
                    self.codebook,
                )
            )
        )


class SiftLocalizer:
    """Localize frames against a :class:`SiftMap`, with the ``Localizer.localize``
    interface (so ``splatloc_eval.evaluate.evaluate_sequence`` takes it).

    ``config`` defaults to the map's; its map-building fields (``n_features``,
    ``keyframe_step``, ``depth_edge_tolerance``, ``codebook_*``) have no effect here.
    """

    def __init__(self, sift_map: SiftMap, config: SiftMapConfig | None = None):
        if not isinstance(sift_map, SiftMap):
            raise ValueError(
                f"sift_map must be a SiftMap (SiftMap.build(...)), got "
                f"{type(sift_map).__name__}"
            )
        self.map = sift_map
        self.config = config or sift_map.config
        self._pnp = self.config.pnp_options()
        self._accept = self.config.accept_config()
        m = sift_map
        self._kf_index = KeyframeIndex.from_poses(
            m.T_wc, m.offsets, np.arange(m.num_points)
        )
        t = self.config.threads
        self._pool = ThreadPoolExecutor(t, "sift-match") if t > 1 else None

    def __enter__(self) -> SiftLocalizer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the match threads (as :meth:`splatloc_rt.Localizer.close`); the
        map stays readable, further ``localize`` calls match on one thread."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def memory_bytes(self) -> int:
        """Bytes of the map arrays held (the localizer keeps no other state)."""
        return self.map.memory_bytes()

    def localize(
        self, image: np.ndarray, camera: Camera, gravity=None
    ) -> LocalizeResult:
        """Localize one RGB (or gray) uint8 frame seen by ``camera`` (``gravity``
        as in :meth:`splatloc_rt.Localizer.localize`: the same rule; numpy's BLAS
        on one thread, as there: :mod:`splatloc_rt.blas`)."""
        with one_thread():
            return self._localize(image, camera, gravity)

    def _localize(self, image: np.ndarray, camera: Camera, gravity) -> LocalizeResult:
        t0 = time.perf_counter()
        gravity = unit_gravity(gravity)  # ignored by assess where down is unknown
        if not isinstance(camera, Camera):
            raise ValueError(
                f"camera must be a splatloc_rt Camera (Camera.pinhole(...)), "
                f"got {type(camera).__name__}"
            )
        camera.check_image(image)
        cfg, m = self.config, self.map
        cv2.setNumThreads(cfg.threads)
        ms: dict[str, float] = {}

        def lap(stage: str, t: float) -> float:
            now = time.perf_counter()
            ms[stage] = 1e3 * (now - t)
            return now

        def result(success: bool, pose=None, **kw) -> LocalizeResult:
            return LocalizeResult(
                success,
                np.eye(4) if pose is None else pose,
                timings_ms={**ms, "total": 1e3 * (time.perf_counter() - t0)},
                **kw,
            )

        t = t0
        if reason := exposure_reason(image, cfg.max_clipped_fraction):
            t = lap("accept", t)
            return result(False, reason=reason)
        uv, raw = detect_sift(image, cfg.query_features)
        desc = root_sift(raw)
        t = lap("extract", t)
        n_kp = len(uv)
        if n_kp < 4:
            return result(
                False,
                num_keypoints=n_kp,
                reason="too few keypoints: the image is textureless or blank",
            )
        top, _ = rank(vlad(desc, m.codebook), m.global_descriptors, cfg.retrieval_top_k)
        retrieved = tuple(int(k) for k in top)
        t = lap("retrieve", t)
        qi, pid, sim = [], [], []
        for k in retrieved:
            a, b = int(m.offsets[k]), int(m.offsets[k + 1])
            q, j, s, _ = match_descriptors(
                desc,
                root_sift(m.descriptors[a:b]),
                mutual=cfg.mutual,
                ratio=cfg.ratio_test,
                pool=self._pool,
            )
            qi.append(q)
            pid.append(j + a)
            sim.append(s)
        qi, pid, sim = (np.concatenate(x) for x in (qi, pid, sim))
        # One 3D point per query keypoint (its most similar across keyframes), so
        # inlier counts mean what they mean for our map.
        order = np.lexsort((-sim, qi))
        qi, pid = qi[order], pid[order]
        first = np.ones(len(qi), bool)
        first[1:] = qi[1:] != qi[:-1]
        qi, pid = qi[first], pid[first]
        t = lap("match", t)
        n_cand = int(sum(m.offsets[k + 1] - m.offsets[k] for k in retrieved))
        common = {
            "num_keypoints": n_kp,
            "num_candidates": n_cand,
            "num_matches": len(qi),
            "retrieved": retrieved,
        }
        if len(qi) < cfg.min_inliers:
            return result(
                False,
                **common,
                reason=f"{len(qi)} matches, fewer than min_inliers {cfg.min_inliers}: "
                "an unmapped or textureless view",
            )
        pnp = estimate_pose(uv[qi], m.points[pid], camera, self._pnp)
        t = lap("pnp", t)
        rows = np.c_[uv[qi], pid, pnp.inlier_mask].astype(np.float32)
        n_in, err = pnp.num_inliers, pnp.reprojection_error_px
        verdict = assess(
            pnp, uv[qi], pid, m.points, camera, self._accept, self._pnp,
            keyframes=self._kf_index, retrieved=retrieved, gravity=gravity,
        )  # fmt: skip
        reason = verdict.reason
        t = lap("accept", t)
        return result(
            not reason,
            None if reason else pnp.cam_from_world,
            **common,
            num_inliers=n_in,
            reprojection_error_px=err,
            inliers=rows,
            reason=reason,
            confidence=verdict.confidence,
            ambiguous=verdict.ambiguous,
            evidence=verdict.evidence,
            hypothesis_from_world=pnp.cam_from_world if pnp.success else None,
        )
