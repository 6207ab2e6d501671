"""2D features: ALIKED and XFeat dense maps from the published weights, and keypoint
selection shared by mapping and the exported query extractor."""

from .aliked import Aliked
from .extractor import TorchExtractor
from .keypoints import KeypointConfig, detect, select_keypoints
from .weights import WEIGHTS, WeightsError, weights_path

__all__ = [
    "WEIGHTS",
    "Aliked",
    "KeypointConfig",
    "TorchExtractor",
    "WeightsError",
    "detect",
    "select_keypoints",
    "weights_path",
]
