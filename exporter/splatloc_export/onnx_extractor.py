"""Export the feature extractor to one self-contained ONNX graph for the device.

Image in, keypoints out: the graph contains the network (ALIKED or XFeat), NMS,
border removal, threshold, top-K, sub-pixel refinement and descriptor sampling (the
exact torch code of
:class:`splatloc_train.features.extractor.TorchExtractor`), so the device never holds
a dense map (a 128-d float map of a 640x480 image is 157 MB). One graph per image size:
the size is fixed, which lets the exporter fold every shape computation.
"""

from __future__ import annotations

import json
import os

import numpy as np

from splatloc_rt.extract import INPUT_NAME, OUTPUT_NAMES

from .onnx_export import export_module


def export_extractor(
    name: str = "aliked-n16",
    *,
    width: int = 640,
    height: int = 480,
    max_keypoints: int = 1024,
    score_threshold: float = 0.0,
    nms_radius: int = 2,
    scales: tuple[float, ...] = (1.0,),
    path: str | os.PathLike | None = None,
) -> bytes:
    """Serialised ONNX extractor graph for ``width`` x ``height`` uint8 RGB images.

    Args:
        name: ``"aliked-n16"`` (128-d), ``"aliked-t16"`` or ``"xfeat"`` (64-d);
            see :mod:`splatloc_train.features.networks`.
        width, height: the fixed input size in pixels.
        max_keypoints, score_threshold, nms_radius: see
            :class:`splatloc_train.features.keypoints.KeypointConfig`
            (``max_keypoints`` is per full-resolution level).
        scales: pyramid levels, e.g. ``(1.0, 0.5)``; see
            :class:`splatloc_train.features.extractor.TorchExtractor`.
        path: if given, the bytes are also written there (atomically).

    Returns:
        The model bytes: input ``image`` uint8 [height, width, 3] RGB; outputs
        ``keypoints`` float32 [N, 2], ``scores`` [N], ``descriptors`` [N, D] with
        N <= max_keypoints. The contract is repeated in ``metadata_props``.
    """
    import onnx
    import torch

    from splatloc_train.features.extractor import TorchExtractor
    from splatloc_train.features.keypoints import KeypointConfig
    from splatloc_train.features.networks import network
    from splatloc_train.features.weights import WEIGHTS
    from splatloc_train.workspace import write_bytes

    for arg, v in (("width", width), ("height", height)):
        if int(v) != v or v < 2 * nms_radius + 1:
            raise ValueError(
                f"{arg} must be an integer >= {2 * nms_radius + 1}, got {v!r}"
            )
    config = KeypointConfig(
        max_keypoints=max_keypoints,
        score_threshold=score_threshold,
        nms_radius=nms_radius,
    )
    module = TorchExtractor.pretrained(name, config, tuple(scales))
    example = torch.from_numpy(_example_image(int(height), int(width)))
    model = export_module(
        module, (example,), input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES)
    )
    metadata = {
        "model": name,
        "weights_sha256": WEIGHTS[name].sha256,
        "width": str(int(width)),
        "height": str(int(height)),
        "input": f"{INPUT_NAME}: uint8 [{height}, {width}, 3], RGB, HWC, 0-255",
        "outputs": (
            "keypoints float32 [N, 2] (x, y pixels, pixel centres at integer "
            "coordinates); scores float32 [N]; descriptors float32 [N, D] unit norm; "
            "ordered by decreasing peak score, N <= max_keypoints"
        ),
        "descriptor_dim": str(module.dim),
        "scales": json.dumps(list(module.scales)),
        "max_keypoints": str(module.max_keypoints),
        "keypoint_config": json.dumps(
            {
                "max_keypoints": config.max_keypoints,
                "score_threshold": config.score_threshold,
                "nms_radius": config.nms_radius,
                "temperature": config.temperature,
            }
        ),
        # the weights' licences require their notice with every copy
        "license": network(name).licence,
    }
    del model.metadata_props[:]
    for key, value in metadata.items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    data = model.SerializeToString()
    if path is not None:
        write_bytes(path, data)
    return data


def _example_image(height: int, width: int) -> np.ndarray:
    """A textured example input, so tracing sees non-degenerate maxima."""
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
