"""On-device feature extraction: one ONNX graph, image -> keypoints and descriptors.

The graph (written by ``splatloc_export.onnx_extractor``) holds the whole extractor,
detection, NMS and top-K included, so the device never sees a dense map. A map's graph
is opened with :meth:`Extractor.from_section`: validated first
(:mod:`splatloc_rt.graph_check`), then run under the section's contract (size,
dtype, colour, names), and its outputs are checked on every frame, so a graph that
misbehaves raises MapFormatError, never an error from deeper in the pipeline. A graph
of your own (:meth:`Extractor.from_bytes`) takes its contract from its metadata.
Never imports torch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .mapfile import MapFormatError
from .schema.sections import ExtractorGraph

INPUT_NAME = "image"
"""Name of the graph input: uint8 [H, W, 3] RGB."""
OUTPUT_NAMES = ("keypoints", "scores", "descriptors")
"""Graph outputs: float32 [N, 2] (x, y pixels, centres at integers), [N], [N, D]."""
OPTIMIZATION_LEVELS = {
    "disabled": "ORT_DISABLE_ALL",
    "basic": "ORT_ENABLE_BASIC",
    "extended": "ORT_ENABLE_EXTENDED",
    "all": "ORT_ENABLE_ALL",
}
"""onnxruntime graph optimisation levels by name (``Extractor.from_bytes``)."""
REQUIRED_METADATA = ("model", "weights_sha256", "height", "width", "descriptor_dim")
"""metadata_props every extractor graph carries (the exporter writes more)."""


@dataclass(frozen=True)
class Features:
    """Keypoints of one image, ordered by decreasing score of their integer peak
    (``scores`` are read at the refined point, so they are only nearly sorted)."""

    keypoints: np.ndarray
    """float32 [N, 2], (x, y) pixels, pixel centres at integer coordinates."""
    scores: np.ndarray
    """float32 [N], detection score in (0, 1) at the keypoint."""
    descriptors: np.ndarray
    """float32 [N, D], unit L2 norm."""

    def __len__(self) -> int:
        return len(self.keypoints)


def check_rgb(
    image: np.ndarray, name: str = "image", size: tuple[int, int] | None = None
) -> np.ndarray:
    """Validate a uint8 HxWx3 RGB image, of ``size`` (width, height) if given."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(
            f"{name} must be uint8 RGB, got dtype {image.dtype}; convert with "
            "(img * 255).clip(0, 255).astype(np.uint8) for float images in [0, 1]"
        )
    if image.ndim == 2:
        raise ValueError(
            f"{name} is grayscale {image.shape}; the extractor needs HxWx3 RGB: "
            "use cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)"
        )
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"{name} must be HxWx3 RGB, got shape {image.shape}"
            + ("; drop the alpha channel with img[..., :3]" if image.ndim == 3 else "")
        )
    if size is not None and (image.shape[1], image.shape[0]) != tuple(size):
        raise ValueError(
            f"{name} is {image.shape[1]}x{image.shape[0]} but the extractor graph "
            f"takes {size[0]}x{size[1]}; resize the image (and scale the camera) or "
            "export a graph for this size"
        )
    return image


@dataclass(frozen=True)
class Contract:
    """What the graph takes and returns."""

    width: int
    height: int
    dim: int
    """Descriptor dimension D."""
    max_keypoints: int | None = None
    """Most keypoints a frame may return (None: not checked)."""
    pixel_type: str = "uint8"
    """"uint8" (0..255) or "float32" (pixel / 255)."""
    channel_order: str = "rgb"
    """"rgb", "bgr" or "gray" (HxWx1)."""
    input_name: str = INPUT_NAME
    output_names: tuple[str, str, str] = OUTPUT_NAMES
    """Keypoints, scores, descriptors."""


class Extractor:
    """onnxruntime session around one extractor graph.

    Build it with :meth:`from_section` (a map's graph), :meth:`from_bytes` or
    :meth:`from_path`; call it with an image.
    """

    def __init__(
        self, session, metadata: dict[str, str], contract: Contract | None = None
    ) -> None:
        if contract is None:
            missing = [k for k in REQUIRED_METADATA if k not in metadata]
            names = tuple(o.name for o in session.get_outputs())
            if missing or names != OUTPUT_NAMES:
                raise ValueError(
                    f"not a SplatLoc extractor graph (missing metadata {missing}, "
                    f"outputs {names}); export one with splatloc_export.onnx_extractor"
                )
            contract = Contract(
                int(metadata["width"]),
                int(metadata["height"]),
                int(metadata["descriptor_dim"]),
            )
        self.session = session
        self.metadata = dict(metadata)
        self.contract = contract
        self.model = metadata.get("model", "")
        """Network name, e.g. ``aliked-n16``."""
        self.width = contract.width
        self.height = contract.height
        self.dim = contract.dim

    @classmethod
    def from_section(
        cls, section: ExtractorGraph, threads: int = 2, memory_arena: bool = True
    ) -> Extractor:
        """Validate a map's extractor graph, then open it under the section's
        contract (the frame size is the section's, never the graph metadata's)."""
        from .graph_check import check_extractor

        check_extractor(section)
        contract = Contract(
            section.input_width,
            section.input_height,
            section.descriptor_dim,
            section.max_keypoints,
            section.pixel_type,
            section.channel_order,
            section.input_name,
            (
                section.keypoints_output,
                section.scores_output,
                section.descriptors_output,
            ),
        )
        try:
            return cls.from_bytes(
                bytes(section.model),
                threads=threads,
                memory_arena=memory_arena,
                contract=contract,
            )
        except ValueError as e:  # onnxruntime refused a graph that passed the check
            raise MapFormatError(f"section 'extractor': {e}") from e

    @classmethod
    def from_bytes(
        cls,
        onnx_bytes: bytes,
        threads: int = 2,
        providers: tuple[str, ...] = ("CPUExecutionProvider",),
        memory_arena: bool = True,
        contract: Contract | None = None,
        optimization: str = "all",
        inter_op_threads: int = 1,
    ) -> Extractor:
        """Session on a serialised graph, with ``threads`` intra-op threads, no
        spinning (idle threads would steal the shared cores) and explicit providers.
        ``memory_arena=False`` frees activations after each run instead of keeping
        onnxruntime's arena: resident memory after a 640x480 n16 frame drops from
        ~320 MB to ~85 MB at some latency cost (``splatloc-bench``).
        ``optimization`` is onnxruntime's graph optimisation level (one of
        :data:`OPTIMIZATION_LEVELS`); ``inter_op_threads`` > 1 runs independent
        branches (the pyramid levels) in parallel on that many threads
        (``benchmarks/bench_extract.py --matrix`` measures both).
        """
        import onnxruntime as ort

        if not isinstance(onnx_bytes, (bytes, bytearray, memoryview)):
            raise ValueError(
                f"onnx_bytes must be bytes, got {type(onnx_bytes).__name__}; "
                "use Extractor.from_path for a file"
            )
        for arg, v in (("threads", threads), ("inter_op_threads", inter_op_threads)):
            if int(v) != v or v < 1:
                raise ValueError(f"{arg} must be a positive integer, got {v!r}")
        if optimization not in OPTIMIZATION_LEVELS:
            raise ValueError(
                f"optimization must be one of {sorted(OPTIMIZATION_LEVELS)}, "
                f"got {optimization!r}"
            )
        providers = tuple(providers)
        unknown = [p for p in providers if p not in ort.get_available_providers()]
        if not providers or unknown:
            raise ValueError(
                f"providers must be a non-empty subset of "
                f"{ort.get_available_providers()}, got {list(providers)}"
            )
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = int(inter_op_threads)
        opts.execution_mode = (
            ort.ExecutionMode.ORT_PARALLEL
            if inter_op_threads > 1
            else ort.ExecutionMode.ORT_SEQUENTIAL
        )
        opts.graph_optimization_level = getattr(
            ort.GraphOptimizationLevel, OPTIMIZATION_LEVELS[optimization]
        )
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
        opts.log_severity_level = 3
        opts.enable_cpu_mem_arena = bool(memory_arena)
        opts.enable_mem_pattern = bool(memory_arena)
        try:
            session = ort.InferenceSession(
                bytes(onnx_bytes), sess_options=opts, providers=list(providers)
            )
        except Exception as e:  # ORT raises several private exception types
            raise ValueError(f"onnx_bytes is not a loadable ONNX model: {e}") from e
        meta = session.get_modelmeta().custom_metadata_map
        return cls(session, meta, contract)

    @classmethod
    def from_path(cls, path: str | os.PathLike, **kwargs) -> Extractor:
        """:meth:`from_bytes` on a file."""
        return cls.from_bytes(Path(path).read_bytes(), **kwargs)

    def __call__(self, image: np.ndarray) -> Features:
        """Features of a uint8 HxWx3 RGB image of the graph's size (MapFormatError
        when the graph fails or breaks its contract)."""
        check_rgb(image, size=(self.width, self.height))
        c = self.contract
        try:
            outputs = self.session.run(
                list(c.output_names), {c.input_name: _feed(image, c)}
            )
        except Exception as e:  # ORT raises several private exception types
            raise MapFormatError(
                f"the extractor graph failed on this frame: {e}"
            ) from e
        return Features(*self._checked(outputs))

    def _checked(self, outputs: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.contract
        kpts, scores, desc = outputs
        n = len(kpts) if isinstance(kpts, np.ndarray) and kpts.ndim == 2 else -1
        problem = ""
        if any(not isinstance(a, np.ndarray) or a.dtype != np.float32 for a in outputs):
            problem = "outputs must be float32 arrays"
        elif n < 0 or kpts.shape != (n, 2) or scores.shape != (n,):
            problem = f"keypoints {kpts.shape} and scores {scores.shape} disagree"
        elif desc.shape != (n, c.dim):
            problem = f"descriptors are {desc.shape}, expected ({n}, {c.dim})"
        elif c.max_keypoints is not None and n > c.max_keypoints:
            problem = f"{n} keypoints, more than max_keypoints {c.max_keypoints}"
        elif not all(np.isfinite(a).all() for a in outputs):
            problem = "outputs hold NaN or Inf"
        elif n and (
            kpts.min() < -0.5
            or kpts[:, 0].max() > c.width - 0.5
            or kpts[:, 1].max() > c.height - 0.5
        ):
            problem = f"keypoints fall outside the {c.width}x{c.height} image"
        if problem:
            raise MapFormatError(f"the extractor graph broke its contract: {problem}")
        return kpts, scores, desc


def _feed(image: np.ndarray, c: Contract) -> np.ndarray:
    """The RGB uint8 frame in the graph's input dtype and colour order."""
    if c.channel_order == "bgr":
        image = image[..., ::-1]
    elif c.channel_order == "gray":
        import cv2

        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)[..., None]
    if c.pixel_type == "float32":
        return image.astype(np.float32) / np.float32(255)
    return np.ascontiguousarray(image)
