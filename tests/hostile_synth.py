"""A tiny map that really localizes, with hand-built ONNX graphs, for the hostile-map
tests: every hostile variant is this map with one thing changed, packed by the
project's own writer.

The scene: 160 landmarks in front of a camera at the origin, in two groups of 80 seen
by two keyframes. The extractor graph returns the projections and decoder
descriptors of group A for a white frame and of group B for a black one (a mix for
anything else), so the map's pose is the identity and two threads can ask for two
different candidate sets. The decoder is a small MLP on xyz.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from splatloc_export.pack import MapContents, pack_map
from splatloc_rt.camera import Camera
from splatloc_rt.mapfile import (
    Budgets,
    DecoderGraph,
    ExtractorGraph,
    Keyframes,
    Provenance,
    Retrieval,
    Scene,
)
from splatloc_rt.retrieval import vlad

W, H, D, N = 64, 48, 16, 160
CAMERA = Camera(50.0, 50.0, 31.5, 23.5, W, H)
SHA = hashlib.sha256(b"hostile-suite weights").hexdigest()
WHITE = np.full((H, W, 3), 255, np.uint8)
BLACK = np.zeros((H, W, 3), np.uint8)

_rng = np.random.default_rng(16)
_uv = np.c_[_rng.uniform(2, W - 3, N), _rng.uniform(2, H - 3, N)]
_z = _rng.uniform(2.0, 4.0, N)
XYZ = np.c_[(_uv[:, 0] - CAMERA.cx) * _z / 50, (_uv[:, 1] - CAMERA.cy) * _z / 50, _z]
"""(N, 3) landmarks; group A is rows 0-79, group B rows 80-159."""


def model(nodes, inputs, outputs, inits, *, opset: int = 18, meta=None) -> bytes:
    """Serialised ModelProto (IR 10, like torch's exporter)."""
    graph = helper.make_graph(
        nodes, "g", inputs, outputs, [numpy_helper.from_array(v, k) for k, v in inits]
    )
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 10
    for key, value in (meta or {"model": "aliked-n16", "weights_sha256": SHA}).items():
        m.metadata_props.add(key=key, value=value)
    return m.SerializeToString()


def decoder_graph() -> bytes:
    """xyz [batch, 3] -> unit descriptors [batch, D]: Gemm, Relu, Gemm, L2 norm."""
    rng = np.random.default_rng(1)
    inits = [
        ("w1", (rng.standard_normal((3, 64)) * 4).astype(np.float32)),
        ("b1", rng.standard_normal(64).astype(np.float32)),
        ("w2", rng.standard_normal((64, D)).astype(np.float32)),
        ("axes", np.array([1], np.int64)),
    ]
    nodes = [
        helper.make_node("Gemm", ["xyz", "w1", "b1"], ["h"]),
        helper.make_node("Relu", ["h"], ["r"]),
        helper.make_node("Gemm", ["r", "w2"], ["o"]),
        helper.make_node("ReduceL2", ["o", "axes"], ["n"], keepdims=1),
        helper.make_node("Div", ["o", "n"], ["descriptors"]),
    ]
    return model(
        nodes,
        [helper.make_tensor_value_info("xyz", TensorProto.FLOAT, ["batch", 3])],
        [helper.make_tensor_value_info("descriptors", TensorProto.FLOAT, ["batch", D])],
        inits,
        meta={},
    )


def decode(xyz: np.ndarray) -> np.ndarray:
    """The decoder graph evaluated by onnxruntime (the values the runtime sees)."""
    sess = ort.InferenceSession(decoder_graph(), providers=["CPUExecutionProvider"])
    return sess.run(None, {"xyz": np.asarray(xyz, np.float32)})[0]


DESC = decode(XYZ)


def extractor_graph(
    *,
    pixel_type: str = "uint8",
    channel_order: str = "rgb",
    extra_nodes=(),
    extra_inits=(),
    kp_name: str = "kp_clean",
    **model_kw,
) -> bytes:
    """image [H, W, C] -> group A's keypoints and descriptors for a frame whose
    selected channel is 255 everywhere (0: group B). ``extra_nodes`` may read
    ``s`` (the selector) and must produce ``kp_name`` from ``kp_clean``."""
    channels = 1 if channel_order == "gray" else 3
    pick = {"rgb": 0, "bgr": 2, "gray": 0}[channel_order]
    full = 76.0 if channel_order == "gray" else 255.0  # cv2 gray of pure red
    if pixel_type == "float32":
        full /= 255.0
    dtype = TensorProto.FLOAT if pixel_type == "float32" else TensorProto.UINT8
    a, b = slice(0, 80), slice(80, 160)
    inits = [
        ("kp_a", _uv[a].astype(np.float32)),
        ("kp_b", _uv[b].astype(np.float32)),
        ("d_a", DESC[a]),
        ("d_b", DESC[b]),
        ("ones", np.ones(80, np.float32)),
        ("one", np.array(1.0, np.float32)),
        ("norm", np.array(1.0 / (H * W * full), np.float32)),
        ("starts", np.array([pick], np.int64)),
        ("ends", np.array([pick + 1], np.int64)),
        ("axis2", np.array([2], np.int64)),
        *extra_inits,
    ]
    nodes = [
        helper.make_node("Cast", ["image"], ["f"], to=TensorProto.FLOAT),
        helper.make_node("Slice", ["f", "starts", "ends", "axis2"], ["ch"]),
        helper.make_node("ReduceSum", ["ch"], ["sum"], keepdims=0),
        helper.make_node("Mul", ["sum", "norm"], ["s"]),
        helper.make_node("Sub", ["one", "s"], ["t"]),
        helper.make_node("Mul", ["kp_a", "s"], ["ka"]),
        helper.make_node("Mul", ["kp_b", "t"], ["kb"]),
        helper.make_node("Add", ["ka", "kb"], ["kp_clean"]),
        *extra_nodes,
        helper.make_node("Add", [kp_name, "kp_clean"], ["kp2"]),
        helper.make_node("Mul", ["kp2", "half"], ["keypoints"]),
        helper.make_node("Mul", ["ones", "one"], ["scores"]),
        helper.make_node("Mul", ["d_a", "s"], ["da"]),
        helper.make_node("Mul", ["d_b", "t"], ["db"]),
        helper.make_node("Add", ["da", "db"], ["descriptors"]),
    ]
    inits.append(("half", np.array(0.5, np.float32)))
    out = helper.make_tensor_value_info
    return model(
        nodes,
        [helper.make_tensor_value_info("image", dtype, [H, W, channels])],
        [
            out("keypoints", TensorProto.FLOAT, ["k", 2]),
            out("scores", TensorProto.FLOAT, ["k"]),
            out("descriptors", TensorProto.FLOAT, ["k", D]),
        ],
        inits,
        **model_kw,
    )


def contents(extractor: bytes | None = None, decoder: bytes | None = None, **ex_kw):
    """MapContents of the tiny scene (decoder-only descriptors)."""
    codebook = np.random.default_rng(2).standard_normal((2, D)).astype(np.float32)
    ext = ExtractorGraph(
        model=extractor if extractor is not None else extractor_graph(),
        model_name="aliked-n16",
        weights_sha256=SHA,
        input_width=W,
        input_height=H,
        max_keypoints=80,
        descriptor_dim=D,
        pixel_type="uint8",
        channel_order="rgb",
    )
    ext = replace(ext, **ex_kw)
    return MapContents(
        scene=Scene(XYZ.min(0) - 1, XYZ.max(0) + 1),
        landmark_xyz=XYZ,
        landmark_saliency=np.ones(N, np.float32),
        extractor=ext,
        keyframes=Keyframes(
            names=("a", "b"),
            camera_to_world=np.stack([np.eye(4), np.eye(4)]),
            intrinsics=np.tile([50.0, 50.0, 31.5, 23.5], (2, 1)),
            image_size=np.tile([W, H], (2, 1)),
            global_descriptors=np.stack(
                [vlad(DESC[:80], codebook), vlad(DESC[80:], codebook)]
            ),
            visible_offsets=np.array([0, 80, 160]),
            visible_indices=np.arange(N),
        ),
        retrieval=Retrieval(codebook),
        provenance=Provenance("0.1.0", "ws", "aliked-n16", SHA, "2026-12-16T00:00:00Z"),
        budgets=Budgets(max_keypoints=80, max_candidates=160, retrieval_top_k=1),
        decoder=DecoderGraph(decoder if decoder is not None else decoder_graph(), D),
    )


def map_bytes(**kw) -> bytes:
    return pack_map(contents(**kw))
