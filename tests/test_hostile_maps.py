"""Maps from someone else (issue 16): each test packs a hostile variant of the tiny
scene of ``hostile_synth`` with the project's own writer (valid checksums) and
checks that the runtime refuses it with a MapFormatError naming the rule, or runs it
safely. The workspace-pickle finding is covered where the field checkpoint lives."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
from dataclasses import replace

import numpy as np
import onnx
import pytest
from hostile_synth import (
    BLACK,
    CAMERA,
    DESC,
    WHITE,
    contents,
    decoder_graph,
    extractor_graph,
    map_bytes,
)
from mapfile_synth import synthetic_contents
from onnx import TensorProto, external_data_helper, helper, numpy_helper

from splatloc_export.pack import pack_map, write_map
from splatloc_rt.decode import DescriptorSource
from splatloc_rt.graph_check import check_extractor
from splatloc_rt.inspect_cli import main as inspect_main
from splatloc_rt.localizer import Localizer, LocalizerOptions
from splatloc_rt.mapfile import MapFile, MapFormatError, Scene
from splatloc_rt.schema import sections

# The hostile graphs key their output on all-white / all-black frames: the exposure
# gate (max_clipped_fraction) would reject those before the graph runs.
OPTIONS = LocalizerOptions(
    descriptors="decoder", decoder_cache_size=100, max_clipped_fraction=1.0
)


def _edited(graph: bytes, edit) -> bytes:
    m = onnx.load_from_string(graph)
    edit(m)
    return m.SerializeToString()


def _refused(data: bytes, match: str) -> MapFormatError:
    with pytest.raises(MapFormatError, match=match) as info:
        Localizer.from_bytes(data, OPTIONS)
    return info.value


def test_the_tiny_map_localizes():
    with Localizer.from_bytes(map_bytes(), OPTIONS) as loc:
        for image, keyframe in ((WHITE, 0), (BLACK, 1)):
            res = loc.localize(image, CAMERA)
            assert (
                res.success and res.num_inliers == 80 and res.retrieved == (keyframe,)
            )
            assert np.allclose(res.cam_from_world, np.eye(4), atol=1e-3)


def test_gravity_is_ignored_with_a_warning_where_the_map_leaves_down_unknown(caplog):
    # two keyframes cannot say where down is: the rule cannot apply, and the
    # user hears it once rather than every frame
    with (
        Localizer.from_bytes(map_bytes(), OPTIONS) as loc,
        caplog.at_level("WARNING", logger="splatloc_rt"),
    ):
        for _ in range(2):
            res = loc.localize(WHITE, CAMERA, gravity=(1.0, 0.0, 0.0))
            assert res.success and "gravity_deg" not in res.evidence
    said = [r.message for r in caplog.records if "gravity is ignored" in r.message]
    assert len(said) == 1 and "too few to tell where down is" in said[0]


# ------------------------------------------------- 1: file read via external data


def _externalize(name: str, location: str):
    def edit(m: onnx.ModelProto) -> None:
        t = next(t for t in m.graph.initializer if t.name == name)
        external_data_helper.set_external_data(t, location=location)
        t.data_location = TensorProto.EXTERNAL
        t.ClearField("raw_data")

    return edit


@pytest.mark.parametrize(
    ("section", "tensor"), [("extractor", "kp_a"), ("decoder", "w2")]
)
def test_external_data_is_refused_before_any_file_is_opened(
    section, tensor, tmp_path, monkeypatch
):
    # The "secret" holds exactly the bytes the tensor needs: onnxruntime would load
    # it and the map would work.
    monkeypatch.chdir(tmp_path)
    (tmp_path / ".ssh").mkdir()
    original = {"extractor": extractor_graph, "decoder": decoder_graph}[section]()
    init = next(
        t for t in onnx.load_from_string(original).graph.initializer if t.name == tensor
    )
    (tmp_path / ".ssh" / "id").write_bytes(numpy_helper.to_array(init).tobytes())
    graph = _edited(original, _externalize(tensor, ".ssh/id"))
    err = _refused(map_bytes(**{section: graph}), "external data")
    assert f"section {section!r}" in str(err) and tensor in str(err)


def _constant_of_shape_external(m: onnx.ModelProto) -> None:
    value = numpy_helper.from_array(np.zeros(1, np.float32), "v")
    external_data_helper.set_external_data(value, location="secret")
    value.data_location = TensorProto.EXTERNAL
    value.ClearField("raw_data")
    m.graph.node.insert(
        0, helper.make_node("ConstantOfShape", ["starts"], ["c"], value=value)
    )


def _if_node(m: onnx.ModelProto) -> None:
    branch = helper.make_graph(
        [], "b", [], [helper.make_tensor_value_info("one", TensorProto.FLOAT, [])]
    )
    m.graph.node.insert(
        0,
        helper.make_node(
            "If", ["cond"], ["x"], then_branch=branch, else_branch=branch, name="if0"
        ),
    )


def _sparse(m: onnx.ModelProto) -> None:
    values = numpy_helper.from_array(np.ones(1, np.float32), "sp")
    indices = numpy_helper.from_array(np.zeros(1, np.int64), "spi")
    m.graph.sparse_initializer.append(helper.make_sparse_tensor(values, indices, [4]))


def _function(m: onnx.ModelProto) -> None:
    m.functions.append(
        helper.make_function(
            "local", "f", ["a"], ["b"], [], [helper.make_opsetid("", 18)]
        )
    )


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (_constant_of_shape_external, "attribute 'value' stores its data outside"),
        (_if_node, r"node 'if0' \(If\) attribute '\w+_branch' holds a subgraph"),
        (_sparse, "sparse initializers"),
        (_function, "model-local functions"),
    ],
)
def test_data_and_code_outside_the_graph_are_refused(edit, match):
    _refused(map_bytes(extractor=_edited(extractor_graph(), edit)), match)


# ------------------------------------------------------- 3: resource exhaustion


def _node_first(node, *inits):
    def edit(m: onnx.ModelProto) -> None:
        m.graph.node.insert(0, node)
        m.graph.initializer.extend(numpy_helper.from_array(v, k) for k, v in inits)

    return edit


_GIB3 = np.array([3 * 2**28], np.int64)  # float32 elements of 3 GiB


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            _node_first(
                helper.make_node("ConstantOfShape", ["n"], ["c"]), ("n", _GIB3)
            ),
            r"\(ConstantOfShape\): op 'ConstantOfShape' is not on the allow-list",
        ),
        (
            _node_first(
                helper.make_node("Expand", ["one", "n"], ["c"], name="grow"),
                ("n", _GIB3),
            ),
            r"node 'grow' \(Expand\): a constant size of 805,306,368 elements exceeds",
        ),
        (
            _node_first(
                helper.make_node("Pad", ["f", "p"], ["c"]), ("p", np.full(6, 10**6))
            ),
            r"\(Pad\): pads .* exceed",
        ),
        (
            _node_first(
                helper.make_node("Resize", ["f", "", "sc"], ["c"]),
                ("sc", np.full(3, 1000.0, np.float32)),
            ),
            r"\(Resize\): scales are not allowed",
        ),
        (
            _node_first(
                helper.make_node("Add", ["one", "big"], ["c"]),
                ("big", np.zeros(2**20, np.float32)),
            ),
            r"initializer 'big' has 1,048,576 elements, more than the bound 786,432",
        ),
        (
            _node_first(
                helper.make_node(
                    "Loop",
                    ["trips", ""],
                    [],
                    body=helper.make_graph(
                        [],
                        "body",
                        [
                            helper.make_tensor_value_info("i", TensorProto.INT64, []),
                            helper.make_tensor_value_info("c", TensorProto.BOOL, []),
                        ],
                        [helper.make_tensor_value_info("c", TensorProto.BOOL, [])],
                    ),
                ),
                ("trips", np.array(2**62, np.int64)),
            ),
            r"\(Loop\) attribute 'body' holds a subgraph",
        ),
    ],
    ids=["constant-of-shape", "expand", "pad", "resize", "initializer", "loop"],
)
def test_unbounded_or_looping_graphs_are_refused(edit, match):
    _refused(map_bytes(extractor=_edited(extractor_graph(), edit)), match)


def test_frame_size_comes_from_the_section_not_the_graph_metadata():
    meta = {
        "model": "aliked-n16",
        "weights_sha256": contents().extractor.weights_sha256,
    }
    graph = extractor_graph(meta={**meta, "width": "30000", "height": "30000"})
    big = np.full((480, 640, 3), 255, np.uint8)
    with Localizer.from_bytes(map_bytes(extractor=graph), OPTIONS) as loc:
        assert loc.input_size == (64, 48)
        assert loc.localize(big, CAMERA.scaled(640, 480)).success


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("descriptor_dim", 100_000, "dim is 100000, more than the 1024"),
        ("max_keypoints", 10**6, "max_keypoints is 1000000, more than the 16384"),
        ("input_width", 30_000, "input_height is 900000000, more than the 16777216"),
    ],
)
def test_huge_declared_sizes_are_refused_by_the_reader(
    field, value, match, monkeypatch
):
    d = value if field == "descriptor_dim" else 8
    change = {field: value}
    if field == "input_width":
        change["input_height"] = value
    with monkeypatch.context() as patch:  # a writer without the bounds
        for name in ("MAX_DESCRIPTOR_DIM", "MAX_KEYPOINTS", "MAX_INPUT_PIXELS"):
            patch.setattr(sections, name, 2**40)
        c = synthetic_contents(
            0, n=20, d=d, k=2, clusters=1, model_bytes=64, baked=False
        )
        data = pack_map(replace(c, extractor=replace(c.extractor, **change)))
    with pytest.raises(MapFormatError, match=match):
        MapFile.from_bytes(data)


def test_a_graph_failing_at_run_time_is_a_map_format_error():
    # Expand to a shape computed from the frame: not bounded statically, so the
    # runtime must turn onnxruntime's failure into the documented error.
    extra = [
        helper.make_node("Mul", ["big", "s"], ["bs"]),
        helper.make_node("Add", ["bs", "big"], ["bb"]),
        helper.make_node("Cast", ["bb"], ["shape"], to=TensorProto.INT64),
        helper.make_node("Expand", ["s", "shape"], ["huge"]),
        helper.make_node("ReduceSum", ["huge"], ["hs"], keepdims=0),
        helper.make_node("Mul", ["hs", "zero"], ["z"]),
        helper.make_node("Add", ["kp_clean", "z"], ["kp_bad"]),
    ]
    inits = [
        ("big", np.full(3, 2.0**31, np.float32)),
        ("zero", np.array(0.0, np.float32)),
    ]
    graph = extractor_graph(extra_nodes=extra, extra_inits=inits, kp_name="kp_bad")
    loc = Localizer.from_bytes(map_bytes(extractor=graph), OPTIONS)
    with loc, pytest.raises(MapFormatError, match="graph failed on this frame"):
        loc.localize(WHITE, CAMERA)


# ------------------------------------------------------------- 4: thread safety


def test_decoder_cache_returns_the_right_rows_under_two_threads():
    with MapFile.from_bytes(map_bytes()) as m:
        xyz = m.landmarks.positions().astype(np.float32)
        src = DescriptorSource(m, xyz, threads=1, cache_size=100, mode="decoder")
    wrong = []

    def hammer(seed: int) -> None:
        r = np.random.default_rng(seed)
        for _ in range(150):
            ids = np.sort(r.choice(160, 60, replace=False))
            if not np.allclose(src(ids), DESC[ids], atol=1e-5):
                wrong.append(ids)

    threads = [threading.Thread(target=hammer, args=(seed,)) for seed in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not wrong, f"{len(wrong)} of 300 calls got other landmarks' rows"


def test_two_threads_on_one_localizer_get_the_sequential_results():
    with Localizer.from_bytes(map_bytes(), OPTIONS) as loc:
        want = {id(im): loc.localize(im, CAMERA) for im in (WHITE, BLACK)}
        bad = []

        def run(image: np.ndarray) -> None:
            for _ in range(15):
                r = loc.localize(image, CAMERA)
                w = want[id(image)]
                if (r.success, r.num_inliers, r.retrieved) != (
                    w.success,
                    w.num_inliers,
                    w.retrieved,
                ):
                    bad.append(r)

        threads = [threading.Thread(target=run, args=(im,)) for im in (WHITE, BLACK)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert not bad


def test_close_during_localize_gives_a_result_or_runtime_error():
    for _ in range(5):
        loc = Localizer.from_bytes(map_bytes(), OPTIONS)
        errors: list[BaseException] = []

        def run(loc=loc, errors=errors) -> None:
            for _ in range(20):
                try:
                    loc.localize(WHITE, CAMERA)
                except RuntimeError:
                    return
                except BaseException as e:
                    errors.append(e)
                    return

        t = threading.Thread(target=run)
        t.start()
        loc.close()
        t.join()
        assert not errors, errors
        with pytest.raises(RuntimeError, match="closed"):
            loc.localize(WHITE, CAMERA)


# -------------------------------------------------- 5: the map is not mapped


def test_truncating_or_rewriting_the_file_under_an_open_localizer_is_harmless(tmp_path):
    path = tmp_path / "m.slmap"
    path.write_bytes(map_bytes())
    code = textwrap.dedent(
        f"""
        import os, sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from hostile_synth import CAMERA, WHITE
        from splatloc_rt.localizer import Localizer, LocalizerOptions
        opts = LocalizerOptions(descriptors="decoder", max_clipped_fraction=1.0)
        loc = Localizer.from_file({str(path)!r}, opts)
        os.truncate({str(path)!r}, 0)
        assert loc.localize(WHITE, CAMERA).success
        with open({str(path)!r}, "wb") as f:
            f.write(b"\\xff" * 30000)
        assert loc.localize(WHITE, CAMERA).num_inliers == 80
        loc.memory_report()
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert out.returncode == 0, (out.returncode, out.stderr.decode()[-2000:])


# ----------------------------------------------------- 6: the section's contract


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"input_name": "img"}, r"graph inputs are \['image'\]; the section declares"),
        ({"pixel_type": "float32"}, "input 'image' has element type 2, .* needs 1"),
        ({"channel_order": "gray"}, r"input 'image' has shape \(48, 64, 3\)"),
        (
            {"input_width": 32, "input_height": 24},
            r"shape \(48, 64, 3\).* \(24, 32, 3\)",
        ),
        ({"keypoints_output": "kp"}, "graph outputs are"),
        ({"opset": 17}, "the section declares opset 17; we export 18"),
        ({"model_name": "other"}, "graph metadata 'model' is 'aliked-n16'"),
        ({"input_width": 0, "input_height": 0}, "declares any input size"),
    ],
)
def test_the_section_contract_is_enforced(change, match):
    c = contents()
    prov = replace(c.provenance, extractor_name=change.get("model_name", "aliked-n16"))
    data = pack_map(
        replace(c, extractor=replace(c.extractor, **change), provenance=prov)
    )
    _refused(data, f"section 'extractor': .*{match}")


def test_graph_opset_and_weights_hash_are_pinned():
    _refused(map_bytes(extractor=extractor_graph(opset=17)), "imports opsets")
    other = {"model": "aliked-n16", "weights_sha256": "0" * 64}
    _refused(map_bytes(extractor=extractor_graph(meta=other)), "'weights_sha256'")


@pytest.mark.parametrize(
    ("pixel_type", "channel_order"),
    [("uint8", "rgb"), ("uint8", "bgr"), ("uint8", "gray"), ("float32", "rgb")],
)
def test_the_runtime_feeds_the_declared_dtype_and_colour(pixel_type, channel_order):
    graph = extractor_graph(pixel_type=pixel_type, channel_order=channel_order)
    data = map_bytes(
        extractor=graph, pixel_type=pixel_type, channel_order=channel_order
    )
    red = np.zeros((48, 64, 3), np.uint8)
    red[..., 0] = 255  # the graph sees group A only if it gets red where it expects
    with Localizer.from_bytes(data, OPTIONS) as loc:
        res = loc.localize(red, CAMERA)
    assert res.success and res.retrieved == (0,)


@pytest.mark.parametrize(
    ("value", "match"), [(1e4, "outside the 64x48 image"), (np.inf, "NaN or Inf")]
)
def test_outputs_breaking_the_contract_are_map_format_errors(value, match):
    extra = [helper.make_node("Mul", ["kp_clean", "factor"], ["kp_bad"])]
    inits = [("factor", np.array(value, np.float32))]
    graph = extractor_graph(extra_nodes=extra, extra_inits=inits, kp_name="kp_bad")
    loc = Localizer.from_bytes(map_bytes(extractor=graph), OPTIONS)
    with loc, pytest.raises(MapFormatError, match=f"broke its contract: .*{match}"):
        loc.localize(WHITE, CAMERA)


def test_malformed_protobuf_is_refused():
    graph = extractor_graph()
    _refused(map_bytes(extractor=graph[:-7]), "not a valid ONNX model")
    assert graph[2:3] == b"\x3a"  # after ir_version: field 7 (graph), length-delimited
    twice = graph + graph[2:]  # the graph field (and what follows) once more
    _refused(map_bytes(extractor=twice), "not a valid ONNX model")


def test_mutated_graphs_fail_cleanly_or_pass():
    """Seeded truncations, bit flips and overwrites of a real graph: the reader
    raises MapFormatError or accepts, never anything else."""
    section = contents().extractor
    graph = bytes(section.model)
    rng = np.random.default_rng(16)
    outcomes = {"refused": 0, "accepted": 0}
    for _ in range(1500):
        buf = bytearray(graph)
        kind = rng.integers(3)
        if kind == 0:
            buf = buf[: int(rng.integers(1, len(buf)))]
        elif kind == 1:
            for i in rng.integers(len(buf), size=int(rng.integers(1, 5))):
                buf[i] ^= 1 << int(rng.integers(8))
        else:
            at = int(rng.integers(len(buf) - 8))
            buf[at : at + 8] = rng.bytes(8)
        try:
            check_extractor(replace(section, model=bytes(buf)))
            outcomes["accepted"] += 1
        except MapFormatError:
            outcomes["refused"] += 1
    assert outcomes["refused"] > 500


# ----------------------------------------------------------------- 7: smaller


def test_inspect_escapes_map_strings(tmp_path, capsys):
    evil = "aliked\x1b]0;owned\x07\x1b[2J"
    c = contents(model_name=evil)
    path = tmp_path / "m.slmap"
    write_map(replace(c, provenance=replace(c.provenance, extractor_name=evil)), path)
    assert inspect_main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out and r"aliked\x1b]0;owned" in out
    assert "ONNX graphs: REFUSED" in out  # the graph's metadata names another model


def test_inspect_and_from_file_name_a_fifo_without_hanging(tmp_path):
    fifo = tmp_path / "pipe.slmap"
    os.mkfifo(fifo)
    out = subprocess.run(
        [sys.executable, "-m", "splatloc_rt.inspect_cli", str(fifo)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        out.returncode == 2 and "a FIFO (named pipe), not a regular file" in out.stderr
    )
    with pytest.raises(MapFormatError, match="FIFO"):
        Localizer.from_file(fifo)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Localizer.from_file(tmp_path / "missing.slmap")


def test_written_maps_respect_the_umask(tmp_path):
    old = os.umask(0o077)
    try:
        write_map(contents(), tmp_path / "m.slmap")
    finally:
        os.umask(old)
    assert (tmp_path / "m.slmap").stat().st_mode & 0o777 == 0o600


@pytest.mark.parametrize("ts", [float("nan"), float("inf"), -float("inf")])
def test_video_timestamps_must_be_finite(ts):
    with Localizer.from_bytes(map_bytes(), OPTIONS) as loc:
        loc.localize_for_video(WHITE, CAMERA, 0.0)
        with pytest.raises(ValueError, match="finite"):
            loc.localize_for_video(WHITE, CAMERA, ts)


def test_geometry_beyond_float32_is_refused(monkeypatch):
    c = contents()
    with monkeypatch.context() as patch:  # a writer without the bound
        patch.setattr(sections, "MAX_COORDINATE", float("inf"))
        far = Scene(c.scene.box_min + 1e39, c.scene.box_max + 1e39)
        data = pack_map(replace(c, landmark_xyz=c.landmark_xyz + 1e39, scene=far))
    with pytest.raises(MapFormatError, match="re-centre the world frame"):
        MapFile.from_bytes(data)


def test_input_size_after_close_raises_runtime_error():
    loc = Localizer.from_bytes(map_bytes(), OPTIONS)
    assert loc.input_size == (64, 48)
    loc.close()
    with pytest.raises(RuntimeError, match="closed"):
        _ = loc.input_size
