"""``splatloc-inspect map.slmap``: validate a map and print what it holds.

Prints the versions, a size breakdown per section (bytes and % of the file, with the
big arrays inside each), the counts, the quantization, the provenance and whether the
embedded ONNX graphs pass :mod:`splatloc_rt.graph_check` (a Localizer refuses the map
otherwise). Strings from the map are printed with control and format characters
escaped, so a map cannot send escape sequences to the terminal. Exit code 0 for a
structurally valid map, 2 (with the reason on stderr) for a bad or unreadable one.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from .cli_support import (
    HelpFormatter,
    add_common_arguments,
    check_map_path,
    fail,
    setup_logging,
)
from .graph_check import check_decoder, check_extractor
from .mapfile import MapFile, MapFormatError
from .schema import SECTIONS


def _safe(text: str) -> str:
    """``text`` with every non-printable character (ESC, newlines, bidi overrides)
    written as a Python escape."""
    return "".join(
        c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
        for c in text
    )


def _graphs(m: MapFile) -> str:
    """Whether the Localizer would accept the map's graphs."""
    try:
        check_extractor(m.extractor)
        if m.decoder is not None:
            check_decoder(m.decoder)
    except MapFormatError as e:
        return f"REFUSED ({_safe(str(e))})"
    return "accepted"


def _summary(m: MapFile, name: str) -> str:
    """One line about a section's contents."""
    lm, kf, ex = m.landmarks, m.keyframes, m.extractor
    if name == "scene":
        lo, hi = m.scene.box_min, m.scene.box_max
        return f"box {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()} m"
    if name == "landmarks":
        step = "/".join(f"{s * 1e3:.3f}" for s in lm.step)
        score = ", with score" if lm.score is not None else ""
        return (
            f"{lm.count} landmarks, step {step} mm, "
            f"max error {lm.max_error * 1e3:.3f} mm{score}"
        )
    if name == "descriptors":
        d = m.descriptors
        return f"{d.values.shape[0]} x {d.dim} {d.precision}"
    if name == "view_descriptors":
        v = m.view_descriptors
        owners = len(np.unique(v.landmark_ids))
        return f"{v.values.shape[0]} x {v.dim} {v.precision} for {owners} landmarks"
    if name == "decoder":
        g = m.decoder
        batch = g.max_batch or "dynamic"
        return f"ONNX, D={g.dim}, opset {g.opset}, batch {batch}"
    if name == "extractor":
        size = f"{ex.input_width}x{ex.input_height}" if ex.input_width else "any size"
        return (
            f"{_safe(ex.model_name)} ONNX, {size} {ex.pixel_type} {ex.channel_order}, "
            f"<= {ex.max_keypoints} keypoints, D={ex.descriptor_dim}"
        )
    if name == "keyframes":
        g = kf.global_descriptors
        return (
            f"{kf.count} keyframes, {len(kf.visible_indices)} visibility entries, "
            f"global G={g.shape[1]} {'fp16' if g.dtype == np.float16 else 'fp32'}"
        )
    if name == "retrieval":
        c, d = m.retrieval.codebook.shape
        return f"{m.retrieval.method.upper()} codebook {c} x {d}"
    if name == "budgets":
        b = m.budgets
        return (
            f"{b.max_keypoints} keypoints, {b.max_candidates} candidates, "
            f"top-{b.retrieval_top_k}, {b.latency_ms:g} ms, {b.memory_mb:g} MiB"
        )
    return ""


def _arrays(section) -> list[tuple[str, int]]:
    """(field, bytes) of the arrays and blobs of a section dataclass."""
    out = []
    for f in dataclasses.fields(section):
        v = getattr(section, f.name)
        if isinstance(v, np.ndarray) and v.size > 3:
            out.append((f.name, v.nbytes))
        elif isinstance(v, memoryview | bytes):
            out.append((f.name, len(v)))
        elif isinstance(v, tuple):  # keyframe names: UTF-8 blob + uint32 offsets
            out.append((f.name, sum(len(s.encode()) for s in v) + 4 * (len(v) + 1)))
    return out


def report(m: MapFile, path: str) -> str:
    """The text ``splatloc-inspect`` prints."""
    total = m.size

    def row(label: str, n: int, text: str = "") -> str:
        return f"  {label:<22}{n:>12,}{100 * n / total:>7.1f}%  {text}".rstrip()

    lines = [
        f"{_safe(path)}: {total:,} bytes, schema {m.schema_version} "
        f"(needs reader >= {m.min_reader_version})",
        "",
        f"  {'section':<22}{'bytes':>12}{'%':>8}  contents",
    ]
    for name in SECTIONS:
        if name not in m.section_sizes:
            lines.append(f"  {name:<22}{'-':>12}{'':>8}  absent")
            continue
        lines.append(row(name, m.section_sizes[name], _summary(m, name)))
        for field, n in _arrays(getattr(m, name)):
            lines.append(row("  " + field, n))
    overhead = total - sum(m.section_sizes.values())
    lines.append(row("root, padding, trailer", overhead))
    lines.append(row("total", total))

    lm = m.landmarks
    raw = lm.count * m.extractor.descriptor_dim * 4
    parts = []
    if m.descriptors is not None:
        n = m.section_sizes["descriptors"]
        parts.append(f"baked {m.descriptors.precision} {n:,} B ({n / raw:.3f}x)")
    if m.decoder is not None:
        n = m.section_sizes["decoder"]
        parts.append(f"decoder graph {n:,} B ({n / raw:.3f}x)")
    if m.view_descriptors is not None:
        n = m.section_sizes["view_descriptors"]
        parts.append(f"close-up views {n:,} B ({n / raw:.3f}x)")
    lines += [
        "",
        f"descriptors: raw float32 {lm.count} x {m.extractor.descriptor_dim} = "
        f"{raw:,} B; stored as " + ", ".join(parts) + f"; whole map {total / raw:.3f}x",
    ]
    p = m.provenance
    lines += [
        "",
        f"ONNX graphs: {_graphs(m)}",
        "",
        "provenance:",
        f"  toolkit version      {_safe(p.toolkit_version)}",
        f"  source workspace     {_safe(p.source_workspace_hash)}",
        f"  extractor            {_safe(p.extractor_name)}",
        f"  weights sha256       {p.weights_sha256}",
        f"  created (UTC)        {_safe(p.created_utc)}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="splatloc-inspect",
        description="Validate a .slmap map and print its size breakdown and contents.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("map", help="path to a .slmap file")
    add_common_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args)
    bad = check_map_path(args.map)
    if bad:
        return fail("splatloc-inspect", _safe(bad))
    try:
        with MapFile.open(args.map) as m:
            print(report(m, args.map))
    except (MapFormatError, OSError) as e:
        return fail("splatloc-inspect", _safe(f"{args.map}: {e}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
