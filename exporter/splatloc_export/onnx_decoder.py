"""The descriptor field (hash grid + MLP) as one ONNX graph: xyz [B, 3] -> [B, D].

The field is written with ONNX-exportable ops only (gather, integer arithmetic,
bitwise xor), so the dynamo exporter translates it at opset 18 with a dynamic batch.
The hash table is stored as fp32 initializers; storing it as fp16 (half the file,
research/raster.md §3) is not done yet, because the baked-descriptor map is smaller
still and is the default.
"""

from __future__ import annotations

import numpy as np

from .onnx_export import export_module

INPUT_NAME = "xyz"
OUTPUT_NAME = "descriptors"


def export_decoder(field) -> bytes:
    """Serialised ONNX graph of a :class:`splatloc_train.field.DescriptorField`."""
    import torch

    field = field.eval()
    example = torch.zeros(64, 3, dtype=torch.float32) + field.box_min
    model = export_module(
        field,
        (example,),
        input_names=[INPUT_NAME],
        output_names=[OUTPUT_NAME],
        dynamic_shapes=({0: torch.export.Dim("batch", min=1)},),
    )
    return model.SerializeToString()


def run_decoder(model: bytes, xyz: np.ndarray, threads: int = 2) -> np.ndarray:
    """Evaluate a decoder graph with onnxruntime (for parity checks and baking)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    return sess.run(None, {INPUT_NAME: np.asarray(xyz, np.float32)})[0]
