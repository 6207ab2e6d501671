"""The context every stage runs in, and the dense keyframe maps two stages recompute."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from splatloc_rt.cli_support import progress as progress_bar

from ..artifacts import Observations
from ..data import Dataset, Sequence
from ..features.extractor import TorchExtractor
from ..keyframes import select_keyframes
from ..workspace import Workspace

if TYPE_CHECKING:
    from ..train import TrainConfig


@dataclass
class Run:
    """One training run: the workspace being written, the dataset, the config, how
    to report progress."""

    ws: Workspace
    dataset: Dataset
    config: TrainConfig
    progress: bool
    log: Callable[[str], None]

    @property
    def train(self) -> Sequence:
        return self.dataset.train

    def keyframes(self) -> np.ndarray:
        return select_keyframes(self.train, self.config.keyframe_step)

    def bar(self, it, **kw):
        return progress_bar(it, disable=not self.progress, **kw)


def dense_keyframes(ctx: Run, what: str):
    """Each keyframe with its dense ALIKED descriptor and score maps, recomputed
    (the observe stage does not keep 60 full-size maps)."""
    kf = Observations.load(ctx.ws).keyframe_index
    extractor = TorchExtractor.pretrained(ctx.config.extractor)
    for i in ctx.bar(kf, desc=what, unit="kf"):
        f = ctx.train[int(i)]
        with torch.inference_mode():
            desc, score = extractor.dense(torch.from_numpy(f.rgb))
        yield f, desc, score
