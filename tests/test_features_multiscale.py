"""The extractor pyramid: half-resolution keypoints map back to full-image pixels,
and the ONNX graph equals the torch path with two levels."""

import numpy as np
import pytest
import torch

from splatloc_train.features.extractor import TorchExtractor
from splatloc_train.features.keypoints import KeypointConfig


@pytest.fixture(scope="module")
def image():
    from skimage import data
    from skimage.transform import resize

    img = resize(data.astronaut(), (120, 160), anti_aliasing=True)
    return (img * 255).astype(np.uint8)


def test_half_level_is_the_pooled_image_mapped_back(image):
    cfg = KeypointConfig(max_keypoints=100)
    half = TorchExtractor.pretrained("aliked-n16", cfg, scales=(0.5,)).extract(image)
    pooled = torch.nn.functional.avg_pool2d(
        torch.from_numpy(image).permute(2, 0, 1)[None].float(), 2
    )[0].permute(1, 2, 0)
    plain = TorchExtractor.pretrained("aliked-n16", KeypointConfig(max_keypoints=50))
    with torch.inference_mode():
        # feed the pooled float image through the single-level path
        enc = plain.net.encode(pooled.permute(2, 0, 1)[None] / 255.0)
        from splatloc_train.features.keypoints import detect

        xy, _ = detect(plain.net.score_map(enc), plain.config)
    want = np.sort((xy.numpy() + 0.5) * 2 - 0.5, axis=0)
    assert len(half) == 50
    assert np.abs(np.sort(half.keypoints, axis=0) - want).max() < 1e-3


@pytest.mark.slow  # exports the two-level graph (~20 s)
def test_pyramid_onnx_equals_torch(image):
    from splatloc_export.onnx_extractor import export_extractor
    from splatloc_rt.extract import Extractor

    cfg = KeypointConfig(max_keypoints=200)
    torch_ex = TorchExtractor.pretrained("aliked-t16", cfg, scales=(1.0, 0.5))
    assert torch_ex.max_keypoints == 300
    graph = export_extractor(
        "aliked-t16", width=160, height=120, max_keypoints=200, scales=(1.0, 0.5)
    )
    a = Extractor.from_bytes(graph)(image)
    b = torch_ex.extract(image)
    assert len(a) == len(b) <= 300
    ia, ib = np.lexsort(a.keypoints.T), np.lexsort(b.keypoints.T)
    assert np.abs(a.keypoints[ia] - b.keypoints[ib]).max() < 1e-3
    assert np.abs(a.descriptors[ia] - b.descriptors[ib]).max() < 1e-4
    assert np.all(np.diff(a.scores) <= 1e-6)  # sorted by score across levels


def test_bad_scales_are_explained():
    with pytest.raises(ValueError, match="scales must be distinct"):
        TorchExtractor.pretrained("aliked-t16", scales=(1.0, 0.3))
