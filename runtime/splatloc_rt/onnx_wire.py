"""A strict reader of the ONNX ``ModelProto`` protobuf wire format, for validating a
map's graphs before onnxruntime sees them.

Why not ``onnx``: it is an export-time dependency (``pyproject.toml``), not a runtime
one, and the device runtime stays at numpy, OpenCV, onnxruntime and flatbuffers.
onnxruntime itself exposes nothing before a session exists, and creating the session
is what already opens external-data files. The wire format is small (varints,
fixed-width words, length-delimited fields), so this module reads the messages the
validator needs (model, graph, node, attribute, tensor, value info, type, shape,
opset, string pair) with one generic field loop and a table of field numbers per
message. It reads a 2 MB extractor graph in ~30 ms.

It is stricter than protobuf, so that it cannot read a graph differently from
onnxruntime: unknown field numbers, wire types other than the field's, a singular
field given twice (protobuf would merge or overwrite), groups, invalid UTF-8 and
truncated fields are all errors. Tensor payloads are not copied: ``Tensor.raw`` is a
memoryview into the model bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5


class WireError(ValueError):
    """The bytes are not a well-formed ONNX message (as this reader accepts them)."""


# Field number -> (name, wire type, repeated). The names are onnx.proto's.
_MODEL = {
    1: ("ir_version", _VARINT, False),
    2: ("producer_name", _LEN, False),
    3: ("producer_version", _LEN, False),
    4: ("domain", _LEN, False),
    5: ("model_version", _VARINT, False),
    6: ("doc_string", _LEN, False),
    7: ("graph", _LEN, False),
    8: ("opset_import", _LEN, True),
    14: ("metadata_props", _LEN, True),
    20: ("training_info", _LEN, True),
    25: ("functions", _LEN, True),
    26: ("configuration", _LEN, True),
}
_GRAPH = {
    1: ("node", _LEN, True),
    2: ("name", _LEN, False),
    5: ("initializer", _LEN, True),
    10: ("doc_string", _LEN, False),
    11: ("input", _LEN, True),
    12: ("output", _LEN, True),
    13: ("value_info", _LEN, True),
    14: ("quantization_annotation", _LEN, True),
    15: ("sparse_initializer", _LEN, True),
    16: ("metadata_props", _LEN, True),
}
_NODE = {
    1: ("input", _LEN, True),
    2: ("output", _LEN, True),
    3: ("name", _LEN, False),
    4: ("op_type", _LEN, False),
    5: ("attribute", _LEN, True),
    6: ("doc_string", _LEN, False),
    7: ("domain", _LEN, False),
    8: ("overload", _LEN, False),
    9: ("metadata_props", _LEN, True),
    10: ("device_configurations", _LEN, True),
}
_ATTRIBUTE = {
    1: ("name", _LEN, False),
    2: ("f", _I32, False),
    3: ("i", _VARINT, False),
    4: ("s", _LEN, False),
    5: ("t", _LEN, False),
    6: ("g", _LEN, False),
    7: ("floats", _I32, True),
    8: ("ints", _VARINT, True),
    9: ("strings", _LEN, True),
    10: ("tensors", _LEN, True),
    11: ("graphs", _LEN, True),
    13: ("doc_string", _LEN, False),
    14: ("tp", _LEN, False),
    15: ("type_protos", _LEN, True),
    20: ("type", _VARINT, False),
    21: ("ref_attr_name", _LEN, False),
    22: ("sparse_tensor", _LEN, False),
    23: ("sparse_tensors", _LEN, True),
}
_TENSOR = {
    1: ("dims", _VARINT, True),
    2: ("data_type", _VARINT, False),
    3: ("segment", _LEN, False),
    4: ("float_data", _I32, True),
    5: ("int32_data", _VARINT, True),
    6: ("string_data", _LEN, True),
    7: ("int64_data", _VARINT, True),
    8: ("name", _LEN, False),
    9: ("raw_data", _LEN, False),
    10: ("double_data", _I64, True),
    11: ("uint64_data", _VARINT, True),
    12: ("doc_string", _LEN, False),
    13: ("external_data", _LEN, True),
    14: ("data_location", _VARINT, False),
    16: ("metadata_props", _LEN, True),
}
_VALUE_INFO = {
    1: ("name", _LEN, False),
    2: ("type", _LEN, False),
    3: ("doc_string", _LEN, False),
    4: ("metadata_props", _LEN, True),
}
_TYPE = {
    1: ("tensor_type", _LEN, False),
    4: ("sequence_type", _LEN, False),
    5: ("map_type", _LEN, False),
    6: ("denotation", _LEN, False),
    7: ("opaque_type", _LEN, False),
    8: ("sparse_tensor_type", _LEN, False),
    9: ("optional_type", _LEN, False),
}
_TENSOR_TYPE = {1: ("elem_type", _VARINT, False), 2: ("shape", _LEN, False)}
_SHAPE = {1: ("dim", _LEN, True)}
_DIM = {
    1: ("dim_value", _VARINT, False),
    2: ("dim_param", _LEN, False),
    3: ("denotation", _LEN, False),
}
_OPSET = {1: ("domain", _LEN, False), 2: ("version", _VARINT, False)}
_PAIR = {1: ("key", _LEN, False), 2: ("value", _LEN, False)}


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(buf):
            raise WireError("truncated varint")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, pos
        shift += 7
        if shift >= 70:
            raise WireError("varint longer than 10 bytes")


def _signed(v: int) -> int:
    """int64 fields are two's complement varints."""
    v &= (1 << 64) - 1
    return v - (1 << 64) if v >> 63 else v


def _fields(buf: memoryview, schema: dict, message: str) -> dict:
    """Field name -> value (repeated: list). Scalars are ints, floats or
    memoryviews (length-delimited, left for the caller to decode)."""
    out: dict = {}
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if number not in schema:
            raise WireError(f"{message} has unknown field number {number}")
        name, want, repeated = schema[number]
        if wire == _LEN:
            n, pos = _varint(buf, pos)
            if pos + n > len(buf):
                raise WireError(f"{message}.{name} runs past the end of its message")
            raw = buf[pos : pos + n]
            pos += n
            if want != _LEN:  # packed repeated scalars
                if not repeated:
                    raise WireError(f"{message}.{name} has the wrong wire type")
                out.setdefault(name, []).extend(_packed(raw, want, message, name))
                continue
            value = raw
        elif wire == _VARINT and want == _VARINT:
            value, pos = _varint(buf, pos)
        elif wire in (_I32, _I64) and wire == want:
            size = 4 if wire == _I32 else 8
            if pos + size > len(buf):
                raise WireError(f"{message}.{name} is truncated")
            value = np.frombuffer(buf[pos : pos + size], "<f4" if size == 4 else "<f8")
            value = float(value[0])
            pos += size
        else:
            raise WireError(f"{message}.{name} has wire type {wire}, expected {want}")
        if repeated:
            out.setdefault(name, []).append(value)
        elif name in out:
            raise WireError(f"{message}.{name} appears twice")
        else:
            out[name] = value
    return out


def _packed(raw: memoryview, wire: int, message: str, name: str) -> list:
    if wire == _VARINT:
        values, pos = [], 0
        while pos < len(raw):
            v, pos = _varint(raw, pos)
            values.append(v)
        return values
    size = 4 if wire == _I32 else 8
    if len(raw) % size:
        raise WireError(f"{message}.{name}: packed length is not a multiple of {size}")
    return np.frombuffer(raw, "<f4" if size == 4 else "<f8").tolist()


def _text(raw, what: str) -> str:
    if raw is None:
        return ""
    try:
        return bytes(raw).decode("utf-8")
    except UnicodeDecodeError as e:
        raise WireError(f"{what} is not valid UTF-8") from e


def _pairs(items: list, what: str) -> dict[str, str]:
    out = {}
    for raw in items:
        f = _fields(raw, _PAIR, what)
        out[_text(f.get("key"), what)] = _text(f.get("value"), what)
    return out


@dataclass(frozen=True)
class Tensor:
    """A TensorProto: name, dims, element type and where its data lives."""

    name: str
    dims: tuple[int, ...]
    data_type: int
    raw: memoryview | None
    """``raw_data``, if the tensor uses it."""
    typed: tuple
    """Values of whichever typed ``*_data`` field is set (empty when none)."""
    external: bool
    """True when the data lives outside the model (``data_location`` or
    ``external_data`` set)."""
    has_segment: bool
    has_strings: bool


@dataclass(frozen=True)
class Attribute:
    name: str
    type: int
    i: int | None
    ints: tuple[int, ...]
    s: str | None
    tensors: tuple[Tensor, ...]
    """``t`` and ``tensors``."""
    has_graph: bool
    """``g`` or ``graphs`` set: a subgraph."""
    has_other: bool
    """Sparse tensors, type protos or a function reference (``ref_attr_name``)."""


@dataclass(frozen=True)
class Node:
    name: str
    op_type: str
    domain: str
    overload: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    attributes: tuple[Attribute, ...]

    def label(self, index: int) -> str:
        """How error messages name the node."""
        return f"node {self.name or '#' + str(index)!r} ({self.op_type})"


@dataclass(frozen=True)
class ValueInfo:
    """A graph input or output: name, element type and dims (int, name or None)."""

    name: str
    elem_type: int | None
    """None when the type is not a tensor."""
    dims: tuple[int | str | None, ...] | None
    """None when the shape is absent (any rank)."""


@dataclass(frozen=True)
class Graph:
    nodes: tuple[Node, ...]
    initializers: tuple[Tensor, ...]
    inputs: tuple[ValueInfo, ...]
    outputs: tuple[ValueInfo, ...]
    num_sparse_initializers: int


@dataclass(frozen=True)
class Model:
    ir_version: int
    opsets: dict[str, int]
    metadata: dict[str, str]
    graph: Graph
    num_functions: int
    num_training_infos: int
    num_configurations: int


def _tensor(raw: memoryview) -> Tensor:
    f = _fields(raw, _TENSOR, "TensorProto")
    name = _text(f.get("name"), "TensorProto.name")
    typed: tuple = ()
    for key in ("float_data", "int32_data", "int64_data", "double_data", "uint64_data"):
        values = f.get(key)
        if values:
            if typed:
                raise WireError(f"tensor {name!r} sets two typed data fields")
            signed = key in ("int32_data", "int64_data")
            typed = tuple(_signed(v) for v in values) if signed else tuple(values)
    return Tensor(
        name=name,
        dims=tuple(_signed(d) for d in f.get("dims", [])),
        data_type=f.get("data_type", 0),
        raw=f.get("raw_data"),
        typed=typed,
        external=bool(f.get("external_data")) or f.get("data_location", 0) != 0,
        has_segment="segment" in f,
        has_strings=bool(f.get("string_data")),
    )


def _attribute(raw: memoryview) -> Attribute:
    f = _fields(raw, _ATTRIBUTE, "AttributeProto")
    tensors = [f["t"]] if "t" in f else []
    tensors += f.get("tensors", [])
    return Attribute(
        name=_text(f.get("name"), "AttributeProto.name"),
        type=f.get("type", 0),
        i=_signed(f["i"]) if "i" in f else None,
        ints=tuple(_signed(v) for v in f.get("ints", [])),
        s=_text(f["s"], "AttributeProto.s") if "s" in f else None,
        tensors=tuple(_tensor(t) for t in tensors),
        has_graph="g" in f or bool(f.get("graphs")),
        has_other=any(
            k in f
            for k in ("sparse_tensor", "sparse_tensors", "tp", "type_protos")
            + ("ref_attr_name",)
        ),
    )


def _node(raw: memoryview) -> Node:
    f = _fields(raw, _NODE, "NodeProto")
    return Node(
        name=_text(f.get("name"), "NodeProto.name"),
        op_type=_text(f.get("op_type"), "NodeProto.op_type"),
        domain=_text(f.get("domain"), "NodeProto.domain"),
        overload=_text(f.get("overload"), "NodeProto.overload"),
        inputs=tuple(_text(s, "NodeProto.input") for s in f.get("input", [])),
        outputs=tuple(_text(s, "NodeProto.output") for s in f.get("output", [])),
        attributes=tuple(_attribute(a) for a in f.get("attribute", [])),
    )


def _value_info(raw: memoryview) -> ValueInfo:
    f = _fields(raw, _VALUE_INFO, "ValueInfoProto")
    name = _text(f.get("name"), "ValueInfoProto.name")
    t = _fields(f["type"], _TYPE, "TypeProto") if "type" in f else {}
    if "tensor_type" not in t:
        return ValueInfo(name, None, None)
    tt = _fields(t["tensor_type"], _TENSOR_TYPE, "TypeProto.Tensor")
    dims = None
    if "shape" in tt:
        dims = []
        for d in _fields(tt["shape"], _SHAPE, "TensorShapeProto").get("dim", []):
            df = _fields(d, _DIM, "Dimension")
            if "dim_value" in df:
                dims.append(_signed(df["dim_value"]))
            elif "dim_param" in df:
                dims.append(_text(df["dim_param"], "Dimension.dim_param"))
            else:
                dims.append(None)
        dims = tuple(dims)
    return ValueInfo(name, tt.get("elem_type", 0), dims)


def _graph(raw: memoryview) -> Graph:
    f = _fields(raw, _GRAPH, "GraphProto")
    return Graph(
        nodes=tuple(_node(n) for n in f.get("node", [])),
        initializers=tuple(_tensor(t) for t in f.get("initializer", [])),
        inputs=tuple(_value_info(v) for v in f.get("input", [])),
        outputs=tuple(_value_info(v) for v in f.get("output", [])),
        num_sparse_initializers=len(f.get("sparse_initializer", [])),
    )


def read_model(data) -> Model:
    """Parse serialised ``ModelProto`` bytes (WireError when malformed)."""
    f = _fields(memoryview(data).cast("B"), _MODEL, "ModelProto")
    if "graph" not in f:
        raise WireError("ModelProto has no graph")
    opsets: dict[str, int] = {}
    for raw in f.get("opset_import", []):
        o = _fields(raw, _OPSET, "OperatorSetIdProto")
        domain = _text(o.get("domain"), "OperatorSetIdProto.domain")
        if domain in opsets:
            raise WireError(f"opset_import lists domain {domain!r} twice")
        opsets[domain] = _signed(o.get("version", 0))
    return Model(
        ir_version=_signed(f.get("ir_version", 0)),
        opsets=opsets,
        metadata=_pairs(f.get("metadata_props", []), "metadata_props"),
        graph=_graph(f["graph"]),
        num_functions=len(f.get("functions", [])),
        num_training_infos=len(f.get("training_info", [])),
        num_configurations=len(f.get("configuration", [])),
    )
