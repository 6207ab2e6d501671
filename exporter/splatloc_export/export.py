"""Workspace -> map contents -> ``.slmap`` bytes.

The workspace is the only thing read: landmarks and their saliency, the distilled
field (baked at the landmarks and/or exported as an ONNX decoder), the keyframe
database and retrieval codebook. The query extractor graph is exported from the same
ALIKED weights the trainer used, so map and query descriptors share one space.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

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
from splatloc_train.workspace import Workspace

from .pack import MapContents

DescriptorMode = Literal["baked", "decoder", "both"]


@dataclass(frozen=True)
class ExportConfig:
    """What goes into the map and how it is stored."""

    descriptors: DescriptorMode = "baked"
    """Landmark descriptors pre-decoded into the map ("baked"), the field shipped as
    an ONNX decoder the runtime evaluates ("decoder"), or both."""
    precision: Literal["fp32", "fp16", "int8"] = "fp16"
    """Storage of baked descriptors."""
    baked_from: Literal["fused", "field", "alpha", "alpha-rendered"] = "fused"
    """Baked descriptors from the fused feature volume at the landmarks, merged with
    the workspace's novel views when it has them (default: on the room 98.0 %
    against the field's 88.7 % at 5cm/5deg, README "Decisions"), from the distilled
    field (the paper's decoder), or from
    the Gaussians' alpha-blended latents (the LangSplat-style baseline; needs a
    workspace with Gaussians): the landmarks' key Gaussians' own latents ("alpha")
    or the latent maps rendered at the landmarks' spawning keyframes
    ("alpha-rendered")."""
    extractor_size: tuple[int, int] | None = None
    """(width, height) of the extractor graph; None = the keyframes' image size."""
    max_keypoints: int = 1024
    """Keypoints the extractor graph returns at full resolution (each pyramid level
    adds ``round(max_keypoints * scale)``)."""
    extractor_scales: tuple[float, ...] = (1.0, 0.5)
    """Pyramid levels of the query extractor: the half-resolution level matches
    close-up queries (README, "Scale")."""

    def __post_init__(self) -> None:
        if self.descriptors not in ("baked", "decoder", "both"):
            raise ValueError(
                f"descriptors must be 'baked', 'decoder' or 'both', "
                f"got {self.descriptors!r}"
            )
        if self.precision not in ("fp32", "fp16", "int8"):
            raise ValueError(
                f"precision must be fp32, fp16 or int8, not {self.precision}"
            )
        if self.baked_from not in ("fused", "field", "alpha", "alpha-rendered"):
            raise ValueError(
                "baked_from must be fused, field, alpha or alpha-rendered, "
                f"not {self.baked_from}"
            )
        if self.max_keypoints < 1:
            raise ValueError("max_keypoints must be >= 1")


REQUIRED_STAGES = ("observe", "field", "landmarks", "keyframes")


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
    from splatloc_train.features.weights import WEIGHTS_SHA256
    from splatloc_train.train import (
        landmark_descriptors,
        load_alpha_features,
        load_field,
        scene_box,
    )

    from .onnx_decoder import export_decoder
    from .onnx_extractor import export_extractor

    cfg = config or ExportConfig()
    for name in REQUIRED_STAGES:
        ws.stage_record(name)  # names the missing stage and the fix
    extractor_name = ws.stage_record("observe")["config"]["extractor"]
    lm = ws.load_arrays("landmarks")
    kf = ws.load_arrays("keyframes")
    field = load_field(ws)
    xyz = lm["xyz"].astype(np.float64)
    lo, hi = scene_box(ws.load_arrays("surface")["vertices"])
    box_min, box_max = np.minimum(lo, xyz.min(0)), np.maximum(hi, xyz.max(0))
    w, h = (int(x) for x in kf["size"])
    ew, eh = cfg.extractor_size or (w, h)
    graph = export_extractor(
        extractor_name,
        width=ew,
        height=eh,
        max_keypoints=cfg.max_keypoints,
        scales=cfg.extractor_scales,
    )
    total_kp = sum(max(1, round(cfg.max_keypoints * s)) for s in cfg.extractor_scales)
    extractor = ExtractorGraph(
        model=graph,
        model_name=extractor_name,
        weights_sha256=WEIGHTS_SHA256[extractor_name],
        input_width=ew,
        input_height=eh,
        max_keypoints=total_kp,
        descriptor_dim=field.descriptor_dim,
        pixel_type="uint8",
        channel_order="rgb",
    )
    n_kf = len(kf["names"])
    keyframes = Keyframes(
        names=tuple(str(n) for n in kf["names"]),
        camera_to_world=kf["T_wc"].astype(np.float64),
        intrinsics=np.tile(kf["intrinsics"].astype(np.float64), (n_kf, 1)),
        image_size=np.tile(kf["size"].astype(np.uint32), (n_kf, 1)),
        global_descriptors=kf["global_descriptors"],
        visible_offsets=kf["visible_offsets"],
        visible_indices=kf["visible_indices"],
    )
    baked = decoder = None
    if cfg.descriptors in ("baked", "both"):
        if cfg.baked_from == "fused":
            baked = landmark_descriptors(ws)
        elif cfg.baked_from == "field":
            baked = field.predict(xyz.astype(np.float32))
        elif cfg.baked_from == "alpha":
            model, feats = load_alpha_features(ws)
            baked = feats.at(model, xyz)
        else:
            model, feats = load_alpha_features(ws)
            view = ws.load_arrays("keypoints")["keyframe"][lm["point_index"]]
            cam = Camera(
                *(float(v) for v in kf["intrinsics"]), *(int(v) for v in kf["size"])
            )
            baked = feats.rendered_at(model, xyz, view, kf["T_wc"], cam)
    if cfg.descriptors in ("decoder", "both"):
        samples = ws.load_arrays("samples")["points"]
        on_surface = np.concatenate([samples, xyz.astype(np.float32)])
        decoder = DecoderGraph(export_decoder(field, on_surface), field.descriptor_dim)
    return MapContents(
        scene=Scene(box_min, box_max),
        landmark_xyz=xyz,
        landmark_saliency=lm["saliency"].astype(np.float32),
        landmark_score=lm["score"].astype(np.float32),
        extractor=extractor,
        keyframes=keyframes,
        retrieval=Retrieval(kf["codebook"].astype(np.float32)),
        provenance=Provenance(
            toolkit_version=__version__,
            source_workspace_hash=workspace_hash(ws),
            extractor_name=extractor_name,
            weights_sha256=WEIGHTS_SHA256[extractor_name],
            created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        ),
        budgets=Budgets(
            max_keypoints=total_kp,
            max_candidates=min(5000, len(xyz)),
        ),
        descriptors=baked,
        decoder=decoder,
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
