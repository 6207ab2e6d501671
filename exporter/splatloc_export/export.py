"""Workspace -> map contents -> ``.slmap`` bytes.

The workspace is the only thing read, through its typed artifacts
(:mod:`splatloc_train.artifacts`): landmarks and their saliency, their
descriptors (baked from the fused feature volume by default, or from the distilled
field or the Gaussians, ``ExportConfig.baked_from``) and/or the field as an ONNX
decoder, the keyframe database and retrieval codebook. The query extractor graph
is exported from the same ALIKED weights the trainer used, so map and query
descriptors share one space.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from splatloc_rt import __version__
from splatloc_rt.camera import Camera
from splatloc_rt.mapfile import (
    Budgets,
    DecoderGraph,
    ExtractorGraph,
    Keyframes,
    Provenance,
    Retrieval,
    Scene,
)
from splatloc_train.workspace import Workspace, WorkspaceError

from .pack import MapContents

DescriptorMode = Literal["baked", "decoder", "both"]
Precision = Literal["fp32", "fp16", "int8"]
BakedFrom = Literal["fused", "field", "alpha", "alpha-rendered"]
CHOICES: dict[str, tuple[str, ...]] = {
    "descriptors": get_args(DescriptorMode),
    "precision": get_args(Precision),
    "baked_from": get_args(BakedFrom),
}
"""The allowed values of each string field of ``ExportConfig``, from its types
(the checks below and ``splatloc-export``'s choices use this)."""


@dataclass(frozen=True)
class ExportConfig:
    """What goes into the map and how it is stored."""

    descriptors: DescriptorMode = "baked"
    """Landmark descriptors pre-decoded into the map ("baked"), the field shipped as
    an ONNX decoder the runtime evaluates ("decoder"), or both."""
    precision: Precision = "int8"
    """Storage of baked descriptors (int8: one byte per value and a float32 scale
    per row). Room demo: fp16 6.42 MB against int8 4.37 MB, both 100 % on the test
    split and 129 of 150 viewpoint frames at 5cm/5deg (README, "Decisions")."""
    baked_from: BakedFrom = "fused"
    """Baked descriptors from the fused feature volume at the landmarks, merged with
    the workspace's novel views when it has them (default: on the room 98.0 %
    against the field's 88.7 % at 5cm/5deg, README "Decisions"), from the distilled
    field (the paper's decoder), or from
    the Gaussians' alpha-blended latents (the LangSplat-style baseline; needs a
    workspace with Gaussians): the landmarks' key Gaussians' own latents ("alpha")
    or the latent maps rendered at the landmarks' spawning keyframes
    ("alpha-rendered")."""
    close_ups: bool = True
    """Pack the workspace's close-up descriptors (stage ``novel_views``) with the
    fused ones as section ``view_descriptors``: room demo map (int8) 2.80 -> 4.37
    MB, viewpoint split 111 -> 129 of 150 right (README, "Decisions"). Only beside
    descriptors baked from the fused volume, whose pipeline made them."""
    extractor_size: tuple[int, int] | None = None
    """(width, height) of the extractor graph; None = the keyframes' image size."""
    max_keypoints: int | None = None
    """Keypoints the extractor graph returns at full resolution (each pyramid level
    adds ``round(max_keypoints * scale)``). None: the workspace's
    ``retrieval_keypoints``, the count its keyframes' global descriptors were made
    from, so a query's is made alike. The network and its pyramid levels are never
    chosen here: they are what the workspace recorded (:func:`query_extractor`)."""

    def __post_init__(self) -> None:
        for name, allowed in CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"ExportConfig.{name} must be one of {', '.join(allowed)}, "
                    f"got {getattr(self, name)!r}"
                )
        if self.max_keypoints is not None and self.max_keypoints < 1:
            raise ValueError("ExportConfig.max_keypoints must be >= 1 or None")


REQUIRED_STAGES = ("observe", "field", "landmarks", "keyframes")


def query_extractor(ws: Workspace) -> tuple[str, tuple[float, ...], int]:
    """(network, pyramid scales, keypoints per full-resolution level) of the
    workspace's sparse extractor, as its ``observe`` stage recorded them: the query
    extractor must be the same, or query and keyframe descriptors differ with no
    error at all."""
    config = ws.stage_record("observe")["config"]
    missing = [
        k for k in ("extractor", "extractor_scales", "retrieval_keypoints")
        if k not in config
    ]  # fmt: skip
    if missing:
        raise WorkspaceError(
            f"workspace {ws.root}: its observe stage does not record {missing} "
            "(an older splatloc-train); re-run splatloc-train into a new folder"
        )
    scales = tuple(float(s) for s in config["extractor_scales"])
    return str(config["extractor"]), scales, int(config["retrieval_keypoints"])


def workspace_hash(ws: Workspace) -> str:
    """Identity of a workspace's content: the hash of its stages' config hashes and
    output file sizes (cheap, and changes whenever a stage is redone differently)."""
    h = hashlib.sha256()
    for name in REQUIRED_STAGES:
        rec = ws.stage_record(name)
        h.update(name.encode() + rec["config_hash"].encode())
        for f in rec["files"]:
            h.update(f.encode() + str(ws.path(f).stat().st_size).encode())
    return h.hexdigest()[:32]


def map_contents(ws: Workspace, config: ExportConfig | None = None) -> MapContents:
    """Collect everything a map holds from a finished workspace."""
    from splatloc_train import artifacts as art
    from splatloc_train.features.weights import WEIGHTS

    from .onnx_decoder import export_decoder
    from .onnx_extractor import export_extractor

    cfg = config or ExportConfig()
    for name in REQUIRED_STAGES:
        ws.stage_record(name)  # names the missing stage and the fix
    extractor_name, scales, recorded_keypoints = query_extractor(ws)
    max_keypoints = cfg.max_keypoints or recorded_keypoints
    lm = art.Landmarks.load(ws)
    kf = art.Keyframes.load(ws)
    field = art.load_field(ws)
    xyz = lm.xyz.astype(np.float64)
    lo, hi = art.Surface.load(ws).box()
    box_min, box_max = np.minimum(lo, xyz.min(0)), np.maximum(hi, xyz.max(0))
    w, h = (int(x) for x in kf.size)
    ew, eh = cfg.extractor_size or (w, h)
    graph = export_extractor(
        extractor_name,
        width=ew,
        height=eh,
        max_keypoints=max_keypoints,
        scales=scales,
    )
    total_kp = sum(max(1, round(max_keypoints * s)) for s in scales)
    extractor = ExtractorGraph(
        model=graph,
        model_name=extractor_name,
        weights_sha256=WEIGHTS[extractor_name].sha256,
        input_width=ew,
        input_height=eh,
        max_keypoints=total_kp,
        descriptor_dim=field.descriptor_dim,
        pixel_type="uint8",
        channel_order="rgb",
    )
    n_kf = len(kf.names)
    keyframes = Keyframes(
        names=tuple(str(n) for n in kf.names),
        camera_to_world=kf.T_wc.astype(np.float64),
        intrinsics=np.tile(kf.intrinsics.astype(np.float64), (n_kf, 1)),
        image_size=np.tile(kf.size.astype(np.uint32), (n_kf, 1)),
        global_descriptors=kf.global_descriptors,
        visible_offsets=kf.visible_offsets,
        visible_indices=kf.visible_indices,
    )
    baked = decoder = close_ups = None
    if cfg.descriptors in ("baked", "both"):
        if cfg.baked_from == "fused":
            baked = art.landmark_descriptors(ws)
            close_ups = art.close_up_descriptors(ws) if cfg.close_ups else None
        elif cfg.baked_from == "field":
            baked = field.predict(xyz.astype(np.float32))
        elif cfg.baked_from == "alpha":
            model, feats = art.load_alpha_features(ws)
            baked = feats.at(model, xyz)
        else:
            model, feats = art.load_alpha_features(ws)
            view = art.Keypoints.load(ws).keyframe[lm.point_index]
            cam = Camera(*(float(v) for v in kf.intrinsics), *(int(v) for v in kf.size))
            baked = feats.rendered_at(model, xyz, view, kf.T_wc, cam)
    if cfg.descriptors in ("decoder", "both"):
        samples = art.Samples.load(ws).points
        on_surface = np.concatenate([samples, xyz.astype(np.float32)])
        decoder = DecoderGraph(export_decoder(field, on_surface), field.descriptor_dim)
    return MapContents(
        scene=Scene(box_min, box_max),
        landmark_xyz=xyz,
        landmark_saliency=lm.saliency.astype(np.float32),
        landmark_score=lm.score.astype(np.float32),
        extractor=extractor,
        keyframes=keyframes,
        retrieval=Retrieval(kf.codebook.astype(np.float32)),
        provenance=Provenance(
            toolkit_version=__version__,
            source_workspace_hash=workspace_hash(ws),
            extractor_name=extractor_name,
            weights_sha256=WEIGHTS[extractor_name].sha256,
            created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        ),
        budgets=Budgets(
            max_keypoints=total_kp,
            max_candidates=min(Budgets.max_candidates, len(xyz)),
        ),
        descriptors=baked,
        decoder=decoder,
        view_descriptors=None if close_ups is None else close_ups[0],
        view_landmark_ids=None if close_ups is None else close_ups[1],
    )


def export_map(
    workspace: Path | str, out: Path | str, config: ExportConfig | None = None
) -> MapContents:
    """Export a workspace to a map file (atomic write); returns what was packed."""
    from .pack import PackOptions, write_map

    cfg = config or ExportConfig()
    contents = map_contents(Workspace.open(workspace), cfg)
    write_map(contents, out, PackOptions(descriptor_precision=cfg.precision))
    return contents
