"""The descriptor field (hash grid + MLP) as one ONNX graph: xyz [B, 3] -> [B, D].

The field is written with ONNX-exportable ops only (gather, integer arithmetic,
bitwise xor), so the dynamo exporter translates it at opset 18 with a dynamic batch.
The hash table is stored as an fp16 initializer (gathered, then cast to fp32: half
the file), and the rows no surface point interpolates from
are zeroed: the runtime only decodes on the surface, and zero rows compress.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from .onnx_export import export_module

INPUT_NAME = "xyz"
OUTPUT_NAME = "descriptors"


def decoder_field(field, surface_points: np.ndarray | None = None):
    """A copy of ``field`` as the map ships it: rows untouched by ``surface_points``
    zeroed (None keeps all), table and MLP weights stored in fp16."""
    out = copy.deepcopy(field).eval()
    with torch.no_grad():
        if surface_points is not None:
            unused = torch.from_numpy(~out.touched_rows(surface_points))
            out.grid.table[unused] = 0.0
        out.grid.table.data = out.grid.table.data.half()
        for i, m in enumerate(out.mlp):
            if isinstance(m, torch.nn.Linear):
                out.mlp[i] = _HalfLinear(m.weight)
    return out


class _HalfLinear(torch.nn.Module):
    """A bias-free linear layer whose weight is stored in fp16, computed in fp32."""

    def __init__(self, weight: torch.Tensor):
        super().__init__()
        self.register_buffer("weight", weight.detach().half())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.linear(x, self.weight.float())


def export_decoder(field, surface_points: np.ndarray | None = None) -> bytes:
    """Serialised ONNX graph of a :class:`splatloc_train.field.DescriptorField`,
    pruned to ``surface_points`` and with an fp16 table (:func:`decoder_field`)."""
    field = decoder_field(field, surface_points)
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
