"""The one way this toolkit turns a torch module into an ONNX graph."""

from __future__ import annotations

import logging
import warnings

OPSET = 18
"""ONNX opset of every graph we write (BitwiseXor for the hash grid needs 18)."""


def export_module(
    module, args: tuple, *, input_names, output_names, dynamic_shapes=None
):
    """ONNX ModelProto of ``module(*args)``: dynamo exporter, opset 18, weights inside
    the graph (no external data file), checked with ``onnx.checker``."""
    import onnx
    import torch

    # The exporter warns about every torchvision op it cannot find; none is used.
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                module,
                args,
                dynamo=True,
                opset_version=OPSET,
                external_data=False,
                input_names=list(input_names),
                output_names=list(output_names),
                dynamic_shapes=dynamic_shapes,
                verbose=False,
            )
    finally:
        quiet.setLevel(level)
    model = program.model_proto
    _strip_provenance(model)
    onnx.checker.check_model(model)
    return model


def _strip_provenance(model) -> None:
    """Drop the exporter's per-node debugging metadata (source stack traces with
    absolute paths of the exporting machine, FX node text, module scopes): it would
    make a map differ between checkouts and leak where it was made, and it is
    ~0.35 MB of an XFeat graph. Only our own ``metadata_props`` on the model stay."""
    for node in model.graph.node:
        node.doc_string = ""
        del node.metadata_props[:]
    for info in (*model.graph.input, *model.graph.output, *model.graph.value_info):
        info.doc_string = ""
        del info.metadata_props[:]
    model.graph.doc_string = ""
