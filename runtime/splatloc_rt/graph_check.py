"""Rules for a map's ONNX graphs, checked before any onnxruntime session exists.

Creating a session is already dangerous: onnxruntime opens external-data files
relative to the working directory while it loads the model. So the extractor and
decoder graphs are parsed here (:mod:`splatloc_rt.onnx_wire`) and must follow what
our exporter writes (``splatloc_export.onnx_extractor``, ``onnx_decoder``):

- all data inside the model: no external data in initializers or attribute tensors,
  no sparse initializers, subgraphs, model-local functions or training info;
- only the default-domain ops our two graphs use (no control flow: Loop, If and Scan
  could run unbounded) at the pinned opset :data:`OPSET`;
- the section's contract: input name, dtype and static shape (the frame size comes
  from the section, never from the graph's metadata), output names, dtypes and
  shapes, and the metadata's model name and ``weights_sha256`` equal to the section's
  (which the reader already ties to the provenance);
- a bound on tensor sizes: every initializer and attribute tensor holds exactly the
  data its dims claim and at most :func:`element_bound` elements; Expand's constant
  shape and Resize's sizes (which must be constant) are bounded the same way, and
  Pad's constant pads are at most :data:`MAX_PAD` each. The bound is derived from
  the input size: 256 elements per input pixel for the extractor (its widest
  activation has 128 channels at full resolution), 2^24 for the decoder, whose batch
  is set by the runtime.

What is not bounded statically: sizes computed at run time (our extractor's Expand
takes the number of detected keypoints, the decoder's takes the batch), and products
of two bounded tensors (broadcasting, Gather). onnxruntime's failure on such a graph
is reported by the runtime as a MapFormatError. Any failure here is a MapFormatError
naming the section, the node (when there is one) and the rule.
"""

from __future__ import annotations

import math

import numpy as np

from .mapfile import MapFormatError
from .onnx_wire import Attribute, Model, Node, Tensor, ValueInfo, WireError, read_model
from .schema.sections import DecoderGraph, ExtractorGraph

OPSET = 18
"""Default-domain opset of every graph we export (``splatloc_export.onnx_export``)."""
IR_VERSIONS = range(7, 11)
"""ONNX IR versions accepted (torch 2.x writes 10)."""

_OPS = (
    "Add And AveragePool BatchNormalization BitwiseXor Cast Clip Concat Conv "
    "DepthToSpace Div Equal Expand Floor Gather GatherND Gemm Greater GridSample "
    "InstanceNormalization Less MatMul Max MaxPool Min Mod Mul Not Or Pad ReduceL2 "
    "ReduceMean ReduceProd ReduceSum Relu Reshape Resize Selu Shape Sigmoid Slice "
    "Softmax Sub TopK Transpose Unsqueeze Where"
)
ALLOWED_OPS = frozenset(_OPS.split())
"""The union of the ops in our exported extractor (ALIKED and XFeat) and decoder
graphs. XFeat adds three that keep or shrink their input's size:
InstanceNormalization, DepthToSpace and ReduceMean."""

_FLOAT, _UINT8, _INT32, _INT64, _BOOL, _FLOAT16 = 1, 2, 6, 7, 9, 10
_ITEMSIZE = {_FLOAT: 4, _UINT8: 1, _INT32: 4, _INT64: 8, _BOOL: 1, _FLOAT16: 2}
"""Tensor element types allowed in initializers, attributes and Cast targets
(float16: the decoder's table and MLP weights, cast to float32 in the graph)."""
_NUMPY = {
    _FLOAT: "<f4",
    _UINT8: "u1",
    _INT32: "<i4",
    _INT64: "<i8",
    _BOOL: "u1",
    _FLOAT16: "<f2",
}
_SIZE_INPUTS = {"Expand": (1,), "Pad": (1,), "Resize": (2, 3)}
"""Inputs whose values set an output size: they must be constant (Resize's scales
absent), except Expand's shape, which our graphs compute."""
MAX_PAD = 1024
"""Largest constant pad of a Pad node (ours pad by at most 8)."""
_ROWS = "rows"
"""Contract dim of a keypoint count: dynamic, or static and <= max_keypoints."""

_EXTRACTOR_ELEMENTS_PER_PIXEL = 256
_DECODER_ELEMENTS = 1 << 24


def element_bound(section: ExtractorGraph | DecoderGraph) -> int:
    """Largest element count a constant-sized tensor of this graph may have."""
    if isinstance(section, ExtractorGraph):
        return (
            _EXTRACTOR_ELEMENTS_PER_PIXEL * section.input_width * section.input_height
        )
    return _DECODER_ELEMENTS


def check_extractor(section: ExtractorGraph) -> None:
    """Validate the extractor graph against its section (MapFormatError)."""
    w, h = section.input_width, section.input_height
    if w == 0:
        _fail(
            "extractor",
            "the section declares any input size (0 x 0); the runtime needs the "
            "fixed size the graph was exported for",
        )
    channels = 1 if section.channel_order == "gray" else 3
    dtype = _FLOAT if section.pixel_type == "float32" else _UINT8
    k = section.max_keypoints
    want_in = {section.input_name: (dtype, (h, w, channels))}
    want_out = {
        section.keypoints_output: (_FLOAT, (_ROWS, 2)),
        section.scores_output: (_FLOAT, (_ROWS,)),
        section.descriptors_output: (_FLOAT, (_ROWS, section.descriptor_dim)),
    }
    model = _check_model("extractor", section, want_in, want_out, dynamic_rows=k)
    meta = model.metadata
    for key, value in (
        ("model", section.model_name),
        ("weights_sha256", section.weights_sha256),
    ):
        if meta.get(key) != value:
            _fail(
                "extractor",
                f"graph metadata {key!r} is {meta.get(key)!r}, the section says "
                f"{value!r}; the graph is not the one the map describes",
            )


def check_decoder(section: DecoderGraph) -> None:
    """Validate the decoder graph against its section (MapFormatError)."""
    if section.max_batch:
        _fail(
            "decoder",
            f"the section declares a fixed batch of {section.max_batch}; the runtime "
            "decodes any number of landmarks at once and needs a dynamic batch",
        )
    b = None
    want_in = {section.input_name: (_FLOAT, (b, 3))}
    want_out = {section.output_name: (_FLOAT, (b, section.dim))}
    _check_model("decoder", section, want_in, want_out, dynamic_rows=None)


def _fail(graph: str, message: str):
    raise MapFormatError(f"section {graph!r}: {message}")


def _check_model(graph, section, want_in, want_out, dynamic_rows) -> Model:
    try:
        model = read_model(section.model)
    except WireError as e:
        _fail(graph, f"the graph is not a valid ONNX model: {e}")
    if section.opset != OPSET:
        _fail(graph, f"the section declares opset {section.opset}; we export {OPSET}")
    if model.opsets != {"": OPSET} and model.opsets != {"ai.onnx": OPSET}:
        _fail(
            graph,
            f"the graph imports opsets {model.opsets}; only the default domain at "
            f"opset {OPSET} is allowed",
        )
    if model.ir_version not in IR_VERSIONS:
        _fail(graph, f"IR version {model.ir_version} is outside {IR_VERSIONS}")
    for what, n in (
        ("model-local functions", model.num_functions),
        ("training info", model.num_training_infos),
        ("device configurations", model.num_configurations),
        ("sparse initializers", model.graph.num_sparse_initializers),
    ):
        if n:
            _fail(graph, f"the graph has {what}, which our exporter never writes")
    bound = element_bound(section)
    constants = {}
    for t in model.graph.initializers:
        constants[t.name] = _check_tensor(graph, f"initializer {t.name!r}", t, bound)
    _check_io(graph, "input", model.graph.inputs, want_in, constants, dynamic_rows)
    _check_io(graph, "output", model.graph.outputs, want_out, {}, dynamic_rows)
    for i, node in enumerate(model.graph.nodes):
        _check_node(graph, node, node.label(i), constants, bound)
    return model


def _check_tensor(graph: str, where: str, t: Tensor, bound: int) -> np.ndarray | None:
    """Check a constant's storage and size; its values when it is a small integer
    tensor (the ones that can feed a size input)."""
    if t.external:
        _fail(graph, f"{where} stores its data outside the model (external data)")
    if t.has_segment or t.has_strings:
        _fail(graph, f"{where} is segmented or holds strings")
    if t.data_type not in _ITEMSIZE:
        _fail(graph, f"{where} has element type {t.data_type}, not an allowed one")
    if any(d < 0 for d in t.dims):
        _fail(graph, f"{where} has negative dims {t.dims}")
    n = math.prod(t.dims)
    if n > bound:
        _fail(graph, f"{where} has {n:,} elements, more than the bound {bound:,}")
    if t.raw is not None:
        if t.typed or len(t.raw) != n * _ITEMSIZE[t.data_type]:
            _fail(graph, f"{where}: raw data of {len(t.raw)} bytes for dims {t.dims}")
        values = np.frombuffer(t.raw, _NUMPY[t.data_type])
    else:
        if len(t.typed) != n:
            _fail(graph, f"{where}: {len(t.typed)} values for dims {t.dims}")
        values = np.array(t.typed)
    return values if t.data_type == _INT64 and n <= 64 else None


def _check_io(graph, kind, infos: tuple[ValueInfo, ...], want, constants, rows):
    infos = tuple(v for v in infos if v.name not in constants)
    names = [v.name for v in infos]
    if sorted(names) != sorted(want):
        _fail(graph, f"graph {kind}s are {names}; the section declares {list(want)}")
    for v in infos:
        dtype, dims = want[v.name]
        if v.elem_type != dtype:
            _fail(
                graph,
                f"{kind} {v.name!r} has element type {v.elem_type}, the section's "
                f"contract needs {dtype}",
            )
        if (
            v.dims is None
            or len(v.dims) != len(dims)
            or not all(
                _dim_ok(got, exp, rows) for got, exp in zip(v.dims, dims, strict=True)
            )
        ):
            _fail(
                graph,
                f"{kind} {v.name!r} has shape {v.dims}, the section's contract is "
                f"{dims} (None: dynamic, {_ROWS!r}: at most {rows})",
            )


def _dim_ok(got, expected, rows) -> bool:
    """A static dim must equal the contract; a dynamic one is allowed where the
    contract is dynamic, and a keypoint count may be dynamic or at most ``rows``."""
    if expected is None:
        return isinstance(got, str) or got is None
    if expected == _ROWS:
        return isinstance(got, str) or (isinstance(got, int) and 0 <= got <= rows)
    return got == expected


def _check_node(graph: str, node: Node, where: str, constants, bound: int) -> None:
    for a in node.attributes:  # first: external data and subgraphs in any node
        _check_attribute(graph, f"{where} attribute {a.name!r}", a, bound)
    if node.domain not in ("", "ai.onnx") or node.overload:
        _fail(graph, f"{where}: domain {node.domain!r} is not allowed")
    if node.op_type not in ALLOWED_OPS:
        _fail(
            graph,
            f"{where}: op {node.op_type!r} is not on the allow-list (our exported "
            "graphs use no control flow or generators)",
        )
    for a in node.attributes:
        if node.op_type == "Cast" and a.name == "to" and a.i not in _ITEMSIZE:
            _fail(graph, f"{where}: casts to element type {a.i}, not an allowed one")
    for i in _SIZE_INPUTS.get(node.op_type, ()):
        name = node.inputs[i] if i < len(node.inputs) else ""
        if not name:
            continue
        values = constants.get(name)
        if node.op_type == "Resize" and i == 2:
            _fail(graph, f"{where}: scales are not allowed; use constant sizes")
        if values is None:
            if node.op_type == "Expand" and name not in constants:
                continue  # a computed shape: not bounded statically (see above)
            _fail(graph, f"{where}: input {i} must be a small constant int64 tensor")
        _check_size_values(graph, where, node.op_type, values, bound)


def _check_size_values(graph, where, op, v: np.ndarray, bound: int) -> None:
    if np.any(v < 0):
        _fail(graph, f"{where}: negative sizes {v.tolist()}")
    if op == "Pad":
        if np.any(v > MAX_PAD):
            _fail(graph, f"{where}: pads {v.tolist()} exceed {MAX_PAD}")
        return
    n = math.prod(int(x) for x in v)
    if n > bound:
        _fail(
            graph,
            f"{where}: a constant size of {n:,} elements exceeds the bound {bound:,}",
        )


def _check_attribute(graph: str, where: str, a: Attribute, bound: int) -> None:
    if a.has_graph:
        _fail(graph, f"{where} holds a subgraph (control flow is not allowed)")
    if a.has_other:
        _fail(graph, f"{where} holds sparse tensors, types or a function reference")
    for t in a.tensors:
        _check_tensor(graph, where, t, bound)
