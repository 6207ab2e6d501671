"""Quantization round trips: positions within the stored step, descriptors within the
fp16 / int8 error bounds, with the maximum error stored and correct."""

from __future__ import annotations

import numpy as np
import pytest

from splatloc_export.quantize import (
    MIN_STEP,
    quantize_descriptors,
    quantize_positions,
    to_fp16,
)
from splatloc_rt.mapfile import QUANT_LEVELS, dequantize_positions


@pytest.mark.parametrize("extent", [0.05, 3.0, 12.0, 250.0])
def test_positions_round_trip_within_step(extent):
    rng = np.random.default_rng(int(extent * 100))
    xyz = rng.uniform(-extent / 2, extent / 2, (20000, 3)) + [100.0, -40.0, 7.0]
    qp = quantize_positions(xyz)
    assert qp.q.dtype == np.uint16
    back = dequantize_positions(qp.q, qp.origin, qp.step)
    np.testing.assert_allclose(back, xyz, rtol=0, atol=qp.step.max())
    assert np.all(np.abs(back - xyz) <= qp.step / 2 * (1 + 1e-6))  # per-axis bound
    err = np.linalg.norm(back - xyz, axis=1)
    assert qp.max_error == err.max() <= np.linalg.norm(qp.step) / 2
    # the box corners land exactly on the ends of the grid
    assert qp.q.min(0).tolist() == [0, 0, 0]
    assert qp.q.max(0).tolist() == [QUANT_LEVELS] * 3
    np.testing.assert_array_equal(qp.origin, xyz.min(0))


def test_positions_in_a_given_box_and_flat_axis():
    xyz = np.array([[0.0, 1.0, 2.0], [1.0, 1.0, 2.0], [0.5, 1.0, 2.0]])
    qp = quantize_positions(xyz, box_min=[-1, 0, 0], box_max=[2, 3, 4])
    np.testing.assert_allclose(qp.step, np.array([3, 3, 4]) / QUANT_LEVELS)
    flat = quantize_positions(xyz)  # y and z have zero extent: exact, no NaN
    assert flat.step[1] == flat.step[2] == MIN_STEP
    np.testing.assert_array_equal(flat.q[:, 1:], 0)
    back = dequantize_positions(flat.q, flat.origin, flat.step)
    np.testing.assert_array_equal(back[:, 1:], xyz[:, 1:])


@pytest.mark.parametrize(
    ("xyz", "kw", "message"),
    [
        (np.array([[0.0, np.nan, 0.0]]), {}, "xyz contains NaN"),
        (np.zeros((4, 2)), {}, r"shape \(N>=1, 3\)"),
        (np.zeros((0, 3)), {}, r"shape \(N>=1, 3\)"),
        (np.ones((2, 3)), {"box_min": [0, 0, 0], "box_max": [0.5] * 3}, "outside"),
        (np.ones((2, 3)), {"box_min": [2, 2, 2], "box_max": [0] * 3}, "min <= max"),
    ],
)
def test_positions_reject_bad_input(xyz, kw, message):
    with pytest.raises(ValueError, match=message):
        quantize_positions(xyz, **kw)


def _unit(rng, n, d):
    x = rng.standard_normal((n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_descriptors_fp32_exact_fp16_within_half_ulp():
    rng = np.random.default_rng(3)
    d = _unit(rng, 4000, 128)
    np.testing.assert_array_equal(quantize_descriptors(d, "fp32").decode(), d)
    h = quantize_descriptors(d, "fp16")
    assert h.values.dtype == np.float16 and h.precision == "fp16"
    # round to nearest: relative error <= 2^-11 (unit roundoff of binary16)
    np.testing.assert_allclose(h.decode(), d, rtol=2.0**-11, atol=2.0**-25)


def test_descriptors_int8_within_half_scale():
    rng = np.random.default_rng(4)
    d = _unit(rng, 4000, 128) * rng.uniform(0.1, 3.0, (4000, 1)).astype(np.float32)
    d[7] = 0.0  # a zero vector: scale 0, decodes to zeros
    b = quantize_descriptors(d, "int8")
    assert b.values.dtype == np.int8 and b.scales.dtype == np.float32
    np.testing.assert_allclose(b.scales, np.abs(d).max(1) / 127, rtol=1e-6)
    err = np.abs(b.decode() - d)
    assert np.all(err <= b.scales[:, None] / 2 * (1 + 1e-5) + 1e-12)
    np.testing.assert_array_equal(b.decode()[7], 0.0)
    assert np.abs(b.values).max() == 127
    ids = np.array([5, 2, 3999])
    np.testing.assert_array_equal(b.decode(ids), b.decode()[ids])


def test_descriptor_errors():
    with pytest.raises(ValueError, match="precision must be one of"):
        quantize_descriptors(np.zeros((2, 4)), "int4")
    with pytest.raises(ValueError, match="NaN or Inf"):
        quantize_descriptors(np.full((2, 4), np.inf), "fp16")
    with pytest.raises(ValueError, match="overflows float16"):
        to_fp16(np.array([1e6]), "x")
