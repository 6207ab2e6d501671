"""Hash-grid descriptor field: tcnn layout, hand-computed indices, fitting, ONNX."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from splatloc_train.field import (
    DescriptorField,
    DistillConfig,
    FieldConfig,
    GridLevels,
    HashGrid,
    constant_descriptor,
    distill,
    self_identification,
)


@pytest.mark.parametrize(
    ("finest", "params", "hashed"),
    # SplatLoc's scenes (R = int(longest side / 0.06)): room_0, manolis, apt1_kitchen;
    # parameter counts from tiny-cuda-nn's offset-table formula (a level holds
    # min(T, (ceil(scale) + 1)^3 rounded up to a multiple of 8) entries).
    [(133, 6_751_392, 4), (96, 5_016_688, 2), (80, 3_757_712, 0)],
)
def test_level_layout_matches_tcnn(finest, params, hashed):
    lv = GridLevels.derive(FieldConfig(), finest)
    assert int(lv.size.sum()) * 2 == params
    assert int(lv.hashed.sum()) == hashed
    assert lv.resolution[0] == 16 and lv.resolution[-1] == finest
    assert np.all(lv.size % 8 == 0) and np.all(lv.size <= 2**19)


def hand_index(u, level, cfg, finest):
    """tcnn's index of the 8 corners of ``u`` at ``level``, in plain Python ints."""
    T = 2**cfg.log2_table_size
    s = 2.0 ** (math.log2(finest / cfg.base_resolution) / (cfg.n_levels - 1))
    scale = float(np.float32(2.0 ** (level * math.log2(s)) * cfg.base_resolution - 1))
    res = math.ceil(scale) + 1
    sizes, offset = [], 0
    for lv in range(cfg.n_levels):
        sc = float(np.float32(2.0 ** (lv * math.log2(s)) * cfg.base_resolution - 1))
        r = math.ceil(sc) + 1
        sizes.append(min((r**3 + 7) // 8 * 8, T))
    offset = sum(sizes[:level])
    pos = [
        float(np.float32(np.float32(x) * np.float32(scale)) + np.float32(0.5))
        for x in u
    ]
    base = [math.floor(p) for p in pos]
    out = []
    for c in range(8):
        x, y, z = (base[d] + ((c >> (2 - d)) & 1) for d in range(3))
        if res**3 <= T:
            i = x + y * res + z * res * res
        else:
            i = ((x * 1) ^ (y * 2654435761) ^ (z * 805459861)) % 2**32
        out.append(i % sizes[level] + offset)
    return out


def test_hash_indices_match_a_hand_computation():
    cfg = FieldConfig(log2_table_size=14)
    finest = 200
    grid = HashGrid(cfg, finest)
    u = torch.tensor(
        [[0.1, 0.5, 0.9], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.3, 0.7, 0.2]]
    )
    idx, w = grid.indices(u)
    assert grid.levels.hashed[0] == 0 and grid.levels.hashed[-1] == 1
    for level in (0, 2, 3, 9, 15):
        for n in range(len(u)):
            want = hand_index(u[n].tolist(), level, cfg, finest)
            assert idx[n, level].tolist() == want
    # A worked corner: level 15 (res 200, hashed into 2^14), point (0.1, 0.5, 0.9):
    # pos = u * 199 + 0.5 = (20.4, 100.0, 179.6) -> corner (20, 100, 179) and
    # (20 ^ 265443576100 ^ 144177315119) mod 2^32 mod 2^14 = 13343, plus the offset.
    assert grid.levels.scale[15] == np.float32(199.0)
    assert idx[0, 15, 0].item() == 13343 + int(grid.levels.offset[15])
    # Trilinear weights sum to one.
    torch.testing.assert_close(w.sum(-1), torch.ones(4, 16))


def smooth_function(p, dim=32, seed=1):
    rng = np.random.default_rng(seed)
    W, phase = rng.normal(size=(3, dim)) * 2.0, rng.uniform(0, 2 * np.pi, dim)
    d = np.sin(p @ W + phase)
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def test_field_fits_a_smooth_descriptor_function():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 2, size=(20000, 3))
    field = DescriptorField(
        np.zeros(3), np.full(3, 2.0), 32, FieldConfig(log2_table_size=14, n_levels=8)
    )
    cfg = DistillConfig(max_steps=300, check_every=50, batch_size=1024)
    res = distill(field, p, smooth_function(p), cfg, False)
    assert res.n_holdout == 1000 and res.n_train == 19000 and res.steps <= 300
    assert res.holdout_cosine > 0.95 > res.holdout_cosine_floor
    assert res.window_loss[-1] < res.window_loss[0]
    # Fresh points, not in the training set, are fitted as well.
    q = rng.uniform(0, 2, size=(2000, 3))
    assert np.mean(np.sum(field.predict(q) * smooth_function(q), 1)) > 0.95


def test_known_answer_fit_identifies_every_point():
    """Points 30 cm apart with independent random descriptors: a converged field
    memorises each, so every one is closest to its own descriptor."""
    rng = np.random.default_rng(0)
    g = np.arange(7) * 0.3 + 0.1
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    p += rng.uniform(-0.05, 0.05, p.shape)
    d = rng.normal(size=(len(p), 32)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    field = DescriptorField(
        np.zeros(3), np.full(3, 2.0), 32, FieldConfig(log2_table_size=14, n_levels=8)
    )
    cfg = DistillConfig(max_steps=3000, check_every=100, batch_size=256, lr=1e-2)
    res = distill(field, p, d, cfg, False, keypoints=(p, d))
    assert res.converged and res.n_keypoints == len(p) == 343
    pred = field.predict(p)
    assert self_identification(pred, d, p, 0.0, radius=10.0) == 1.0
    assert self_identification(constant_descriptor(d), d, p, 0.0, radius=10.0) < 0.01


def test_self_identification_ignores_ties_closer_than_the_separation():
    p = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.3, 0, 0]])
    d = np.array([[1.0, 0], [1.0, 0], [0.0, 1]], np.float32)
    assert self_identification(d, d, p, 0.0) == pytest.approx(1 / 3)
    assert self_identification(d, d, p, 0.01) == 1.0


def test_output_is_unit_and_points_outside_the_box_are_clamped():
    field = DescriptorField(np.zeros(3), np.array([4.0, 2.0, 1.0]), 8)
    assert field.finest_resolution == int(4.0 / 0.06)
    x = torch.tensor([[0.5, 0.5, 0.5], [-3.0, 9.0, 0.5], [0.0, 2.0, 0.5]])
    y = field(x)
    torch.testing.assert_close(y.norm(dim=-1), torch.ones(3))
    torch.testing.assert_close(y[1], y[2])  # clamped to the same box corner


def test_onnx_export_matches_torch():
    ort = pytest.importorskip("onnxruntime")
    onnx_export = pytest.importorskip("splatloc_export.onnx_export")
    field = DescriptorField(
        np.array([-1.0, 0.0, 0.5]),
        np.array([2.0, 2.0, 1.5]),
        16,
        FieldConfig(log2_table_size=12, n_levels=8, hidden=32),
    ).eval()
    with torch.no_grad():  # a trained-looking table, so every level matters
        field.grid.table.uniform_(-1.0, 1.0)
    x = torch.rand(64, 3) * torch.tensor([3.0, 2.0, 1.0]) + field.box_min
    # the exporter's own path (the map's field decoder goes through it)
    model = onnx_export.export_module(
        field,
        (x,),
        input_names=["x"],
        output_names=["descriptor"],
        dynamic_shapes={"x": {0: torch.export.Dim("n", min=1)}},
    )
    ops = {node.op_type for node in model.graph.node}
    assert "BitwiseXor" in ops and "GridSample" not in ops
    sess = ort.InferenceSession(
        model.SerializeToString(), providers=["CPUExecutionProvider"]
    )
    q = torch.rand(500, 3) * torch.tensor([3.5, 2.5, 1.5]) + field.box_min - 0.2
    got = sess.run(None, {"x": q.numpy()})[0]
    with torch.no_grad():
        np.testing.assert_allclose(got, field(q).numpy(), atol=1e-5)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="box_max must exceed"):
        DescriptorField(np.zeros(3), np.array([1.0, 0.0, 1.0]), 8)
    with pytest.raises(ValueError, match="box_min and box_max"):
        DescriptorField(np.zeros(2), np.ones(2), 8)
    with pytest.raises(ValueError, match="descriptor_dim"):
        DescriptorField(np.zeros(3), np.ones(3), 0)
    with pytest.raises(ValueError, match="log2_table_size"):
        FieldConfig(log2_table_size=30)
    with pytest.raises(ValueError, match="holdout_fraction"):
        DistillConfig(holdout_fraction=1.0)
    field = DescriptorField(np.zeros(3), np.ones(3), 8, FieldConfig(log2_table_size=10))
    p = np.random.default_rng(0).uniform(size=(100, 3))
    with pytest.raises(ValueError, match="descriptors must be finite with shape"):
        distill(field, p, np.ones((100, 4)), progress=False)
    with pytest.raises(ValueError, match="points must be"):
        distill(field, p[:, :2], np.ones((100, 8)), progress=False)
    with pytest.raises(ValueError, match="at least 20"):
        distill(field, p[:5], np.ones((5, 8)), progress=False)
    with pytest.raises(ValueError, match="points must be"):
        field.predict(np.full((3, 3), np.nan))


def test_decoder_parity_after_pruning_and_fp16():
    """The shipped decoder (untouched rows zeroed, fp16 table) gives the torch
    field's descriptors on the surface, in torch and in onnxruntime alike."""
    pytest.importorskip("onnxscript")
    from splatloc_export.onnx_decoder import decoder_field, export_decoder, run_decoder

    field = DescriptorField(
        np.zeros(3),
        np.array([3.0, 2.0, 1.0]),
        16,
        FieldConfig(log2_table_size=12, n_levels=8, hidden=32),
    ).eval()
    with torch.no_grad():
        field.grid.table.uniform_(-1.0, 1.0)
    rng = np.random.default_rng(0)
    surface = np.c_[
        rng.uniform(0, 3, 4000), rng.uniform(0, 2, 4000), np.full(4000, 0.5)
    ]
    shipped = decoder_field(field, surface)
    assert shipped.grid.table.dtype == torch.float16
    zero = (shipped.grid.table == 0).all(1).float().mean().item()
    assert zero > 0.3  # a plane leaves a third of even this small table untouched
    q = surface[:500].astype(np.float32)
    want = field.predict(q)
    np.testing.assert_allclose(shipped.predict(q), want, atol=2e-3)
    onnx = pytest.importorskip("onnx")
    model = export_decoder(field, surface)
    inits = {i.data_type for i in onnx.load_from_string(model).graph.initializer}
    assert onnx.TensorProto.FLOAT16 in inits
    np.testing.assert_allclose(run_decoder(model, q), shipped.predict(q), atol=1e-5)
