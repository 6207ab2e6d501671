"""The supported feature networks and what differs between them.

Every network offers the dense interface of :class:`.aliked.Aliked` (``encode``,
``score_map``, ``descriptor_map``, ``describe``, ``dim``, ``name``), so
:class:`.extractor.TorchExtractor`, fusion and the exported query graph use any of
them alike. What cannot be shared is listed here: the weights' licence notice and the
scale of the score map.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import nn

from .aliked import Aliked
from .xfeat import XFeat


@dataclass(frozen=True)
class Network:
    """One supported network."""

    module: type[nn.Module]
    """The class implementing it (``pretrained(name)`` loads verified weights)."""
    key_score_threshold: float
    """Score above which a mapping pixel spawns a key point (a landmark candidate),
    chosen so that about 3 % of the room scene's pixels do (measured over six of its
    frames: ALIKED's sigmoid map at 0.2 keeps 3.1 %, 0.1 4.6 %, 0.35 2.0 %; XFeat's
    probability x reliability at 0.015 keeps 3.1 %, 0.01 4.7 %, 0.02 2.3 %)."""
    licence: str
    """Notice carried in every exported graph, as the weights' licence requires."""


ALIKED_LICENCE = (
    "ALIKED weights: BSD-3-Clause, Copyright (c) 2022, Zhao Xiaoming; "
    "see LICENSES/ALIKED-BSD-3.txt"
)
XFEAT_LICENCE = (
    "XFeat weights: Apache-2.0, verlab/accelerated_features (Potje et al., CVPR "
    "2024); see LICENSES/XFeat-Apache-2.0.txt"
)

NETWORKS = {
    "aliked-n16": Network(Aliked, 0.2, ALIKED_LICENCE),
    "aliked-t16": Network(Aliked, 0.2, ALIKED_LICENCE),
    "xfeat": Network(XFeat, 0.015, XFEAT_LICENCE),
}
"""Network name (the key of :data:`.weights.WEIGHTS`) -> what differs."""


def network(name: str) -> Network:
    """The entry of :data:`NETWORKS`, with an error naming the choices."""
    try:
        return NETWORKS[name]
    except KeyError:
        raise ValueError(
            f"extractor must be one of {sorted(NETWORKS)}, got {name!r}"
        ) from None


def pretrained(name: str, **weights_kwargs) -> nn.Module:
    """The network ``name`` with its verified published weights, in eval mode."""
    return network(name).module.pretrained(name, **weights_kwargs)
