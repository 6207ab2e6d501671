"""Gaussian trainer: losses fall, key Gaussians stay put, scores are learned,
metrics have known answers, the PLY round-trips, alpha-blended features render
what they were fitted to, bad input is named."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from splatloc_rt.camera import Camera
from splatloc_rt.geometry import look_at, transform_points
from splatloc_train.gaussians.features import (
    AlphaFeatureConfig,
    fit_alpha_features,
    pca_decoder,
)
from splatloc_train.gaussians.figures import save_render_comparison
from splatloc_train.gaussians.metrics import psnr, ssim
from splatloc_train.gaussians.model import GaussianModel, learned_scores
from splatloc_train.gaussians.ply import read_gaussians_ply, write_gaussians_ply
from splatloc_train.gaussians.renders import evaluate_renders, render_views
from splatloc_train.gaussians.train import GaussianTrainConfig, train_gaussians

CAM = Camera(50.0, 50.0, 31.5, 23.5, 64, 48)
UP = np.array([0.0, -1.0, 0.0])


def wall_frames(score_left: float, score_right: float, n: int = 4):
    """Views of a textured wall (world z = 0) from z = -2; the score map is
    ``score_left`` where world x < 0 and ``score_right`` elsewhere."""
    frames = []
    u, v = np.meshgrid(np.arange(CAM.width), np.arange(CAM.height))
    pix = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    for x0 in np.linspace(-0.3, 0.3, n):
        eye = np.array([x0, 0.05 * x0, -2.0])
        T_wc = look_at(eye, eye + [0.1 * x0, 0.0, 2.0], UP)
        rays = CAM.backproject(pix, np.ones(len(pix))) @ T_wc[:3, :3].T
        t = -eye[2] / rays[:, 2]  # camera z of the hit, as rays have unit z
        p = eye + t[:, None] * rays
        rgb = np.stack(
            [
                0.5 + 0.4 * np.sin(9 * p[:, 0]),
                0.5 + 0.4 * np.sin(7 * p[:, 1]),
                0.5 + 0.3 * np.sign(np.sin(11 * (p[:, 0] + p[:, 1]))),
            ],
            1,
        )
        shape = (CAM.height, CAM.width)
        score = np.where(p[:, 0] < 0, score_left, score_right).reshape(shape)
        frames.append(
            (
                np.rint(rgb * 255).astype(np.uint8).reshape(*shape, 3),
                t.reshape(shape).astype(np.float32),
                T_wc,
                score.astype(np.float32),
            )
        )
    return frames


SMALL = GaussianTrainConfig(
    downscale=1, refine_iterations=60, log_every=10, densify_every=20
)


@pytest.fixture(scope="module")
def trained():
    frames = wall_frames(0.9, 0.3)
    return frames, train_gaussians(
        frames, CAM, SMALL, progress=False, log=lambda s: None
    )


@pytest.mark.slow  # the module's trained map (~25 s)
def test_losses_decrease_and_renders_match_the_wall(trained):
    frames, res = trained
    h = res.history
    assert res.iterations == 4 * 10 + 60 and h[-1]["iteration"] == res.iterations
    assert {h[0]["phase"], h[-1]["phase"]} == {"mapping", "refinement"}
    for term, factor in (("loss", 0.7), ("depth", 0.2), ("l1", 0.8)):
        assert h[-1][term] < factor * h[0][term], term
    # BCE cannot fall below the entropy of its targets; its excess must shrink.
    t = np.concatenate([f[3].ravel() for f in frames])
    floor = float(np.mean(-t * np.log(t) - (1 - t) * np.log(1 - t)))
    assert h[-1]["score"] - floor < 0.3 * (h[0]["score"] - floor)
    r = render_views(res.model, CAM, [frames[1][2]])[0]
    hit = r["depth"] > 0
    assert hit.mean() > 0.9
    np.testing.assert_allclose(r["depth"][hit], frames[1][1][hit], atol=0.03)
    ev = evaluate_renders(res.model, CAM, [(f[0], f[2]) for f in frames])
    assert ev["frames"] == 4 and ev["psnr"] > 18 and ev["ssim"] > 0.8
    assert ev["psnr"] == pytest.approx(np.mean(ev["psnr_per_frame"]))
    assert ev["observed_fraction"] > 0.9 and ev["psnr_observed"] >= ev["psnr"] - 0.1
    # nothing rendered where the camera looks away from the wall
    back = np.diag([-1.0, 1.0, -1.0, 1.0])
    back[2, 3] = -2.0  # at z = -2 like the training views, facing -z
    away = evaluate_renders(res.model, CAM, [(frames[0][0], back)])
    assert away["observed_fraction"] == 0 and np.isnan(away["psnr_observed"])


@pytest.mark.slow  # the module's trained map (~25 s)
def test_learned_score_follows_the_supervising_map(trained):
    _, res = trained
    m = res.model
    key = m.is_key.numpy()
    assert key.all()  # both halves pass the 0.2 threshold
    xyz = m.means.detach().numpy()
    learned = learned_scores(m, xyz)
    left = xyz[:, 0] < -0.05
    right = xyz[:, 0] > 0.05
    # Every score started at 0.5; the map says 0.9 on the left, 0.3 on the right.
    assert learned[left].mean() > learned[right].mean() + 0.25
    target = np.where(xyz[:, 0] < 0, 0.9, 0.3)
    assert np.corrcoef(learned, target)[0, 1] > 0.6
    # The nearest key Gaussian is the one at the point itself.
    torch.testing.assert_close(
        torch.from_numpy(learned), torch.sigmoid(m.score_logits.detach())
    )


def test_key_centres_never_move_and_are_never_pruned():
    frames = wall_frames(0.9, 0.05)
    # Prune everything transparent-ish and grow everything else: densification
    # touches every non-key Gaussian; none of that may reach a key one.
    cfg = dataclasses.replace(
        SMALL,
        refine_iterations=40,
        densify_every=10,
        densify_grad_threshold=0.0,
        min_opacity=0.45,
        lr_means=1e-2,
    )
    res = train_gaussians(frames, CAM, cfg, progress=False, log=lambda s: None)
    m = res.model
    expected = []
    for _, depth, T_wc, score in frames:
        v, u = np.nonzero((score > cfg.key_score_threshold) & (depth > 0))
        pts = CAM.backproject(np.stack([u, v], 1).astype(float), depth[v, u])
        expected.append(transform_points(T_wc, pts))
    expected = np.concatenate(expected)
    assert int(m.is_key.sum()) == len(expected)
    np.testing.assert_allclose(
        m.means.detach()[m.is_key].numpy(), expected, atol=1e-5, rtol=0
    )
    counts = [h["gaussians"] - h["key_gaussians"] for h in res.history]
    assert len(set(counts)) > 2  # densification did clone, split and prune
    assert m.means.detach()[~m.is_key].std(0)[2] > 1e-3  # non-key centres moved


def test_psnr_and_ssim_known_answers():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    assert psnr(img, img) == float("inf")
    assert ssim(img, img) == pytest.approx(1.0)
    a = np.full((40, 50, 3), 0.5)
    d = 0.05
    noisy = a + d * rng.choice([-1.0, 1.0], a.shape)
    assert psnr(a, noisy) == pytest.approx(-20 * np.log10(d), abs=1e-9)
    # uint8 and float agree (peak 255 vs 1).
    assert psnr(img, img // 2) == pytest.approx(psnr(img / 255.0, (img // 2) / 255.0))
    other = np.clip(img + rng.normal(0, 20, img.shape), 0, 255).astype(np.uint8)
    want = structural_similarity(
        img / 255.0,
        other / 255.0,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
        channel_axis=2,
    )
    assert ssim(img, other) == pytest.approx(want, abs=1e-5)
    assert ssim(img[..., 0], other[..., 0]) < 1.0


def small_model() -> GaussianModel:
    m = GaussianModel()
    rng = np.random.default_rng(3)
    n = 7
    m.add_points(rng.normal(size=(n, 3)), rng.random((n, 3)), rng.random(n) + 0.01,
                 rng.random(n), np.arange(n) % 2 == 0, 0.4)  # fmt: skip
    with torch.no_grad():
        m.quats.copy_(torch.randn(n, 4))
        m.score_logits.copy_(torch.randn(n))
        m.log_scales.copy_(torch.randn(n, 3))
    return m


def test_ply_round_trip_in_the_inria_layout(tmp_path):
    m = small_model()
    path = tmp_path / "g.ply"
    write_gaussians_ply(m, path)
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    inria = (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(45)]
        + ["opacity"]
        + [f"scale_{i}" for i in range(3)]
        + [f"rot_{i}" for i in range(4)]
    )
    names = inria + ["landmark_score", "spawn_score", "is_key"]
    assert raw[:end].decode().split("\n")[:-1] == [
        "ply",
        "format binary_little_endian 1.0",
        f"element vertex {len(m)}",
        *[f"property float {k}" for k in names],
        "end_header",
    ]
    v = np.frombuffer(raw[end:], dtype=[(k, "<f4") for k in names])
    d = {k: p.detach().numpy() for k, p in m.named_parameters()}
    np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], 1), d["means"])
    np.testing.assert_array_equal(v["opacity"], d["opacity_logits"])
    np.testing.assert_array_equal(
        np.stack([v[f"scale_{i}"] for i in range(3)], 1), d["log_scales"]
    )
    np.testing.assert_array_equal(np.stack([v[f"rot_{i}"] for i in range(4)], 1),
                                  d["quats"])  # fmt: skip
    np.testing.assert_array_equal(
        np.stack([v[f"f_dc_{i}"] for i in range(3)], 1), d["sh0"]
    )
    np.testing.assert_allclose(v["landmark_score"], torch.sigmoid(m.score_logits)
                               .detach().numpy(), rtol=1e-6)  # fmt: skip
    np.testing.assert_array_equal(v["is_key"], m.is_key.numpy().astype(np.float32))
    np.testing.assert_array_equal(v["spawn_score"], m.marker.numpy())
    assert all(not v[f"f_rest_{i}"].any() for i in range(45))
    back = read_gaussians_ply(path)
    for name, p in m.named_parameters():
        tol = 1e-4 if name == "score_logits" else 0
        torch.testing.assert_close(getattr(back, name), p, atol=tol, rtol=tol)
    assert torch.equal(back.is_key, m.is_key) and torch.equal(back.marker, m.marker)
    path.write_bytes(raw[: end + 10])
    with pytest.raises(ValueError, match="truncated"):
        read_gaussians_ply(path)


def test_learned_scores_pick_the_nearest_key_gaussian():
    m = small_model()
    key = m.is_key.numpy()
    xyz = m.means.detach().numpy()
    s = torch.sigmoid(m.score_logits).detach().numpy()
    got = learned_scores(m, xyz + 1e-4)
    np.testing.assert_allclose(got[key], s[key], rtol=1e-6)
    assert np.all(np.isin(got, s[key]))  # non-key points map to some key Gaussian


def test_render_comparison_png(tmp_path):
    m = small_model()
    poses = [np.eye(4), np.eye(4)]
    renders = render_views(m, CAM, poses)
    images = [np.zeros((CAM.height, CAM.width, 3), np.uint8)] * 2
    save_render_comparison(tmp_path / "cmp.png", renders, images)
    png = cv2.imread(str(tmp_path / "cmp.png"))
    # a header band naming the columns, two rows, and the score's colour bar
    assert png.shape[0] > 2 * CAM.height and png.shape[1] > 3 * CAM.width
    assert png.shape[2] == 3


def test_bad_input_is_named(tmp_path):
    frames = wall_frames(0.9, 0.05, n=1)
    rgb, depth, T_wc, score = frames[0]
    cases = [
        ([], "frames is empty"),
        ([(rgb, depth, T_wc)], r"frames\[0\] must be \(rgb, depth, T_wc, score\)"),
        ([(rgb.astype(np.float32), depth, T_wc, score)], r"frames\[0\] rgb must be"),
        ([(rgb, depth[:-1], T_wc, score)], r"frames\[0\] depth must have shape"),
        ([(rgb, depth, 2 * T_wc, score)], r"frames\[0\] T_wc must be a finite rigid"),
        ([(rgb, depth, T_wc, score[:-1])], r"frames\[0\] score must have shape"),
        ([(rgb, depth, T_wc, score + 1)], r"frames\[0\] score must be finite"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            train_gaussians(bad, CAM, SMALL, progress=False)
    with pytest.raises(ValueError, match="camera must be"):
        train_gaussians(frames, "cam", SMALL, progress=False)
    with pytest.raises(ValueError, match="downscale 4 leaves 16x12"):
        train_gaussians(frames, CAM, GaussianTrainConfig(downscale=4))
    for field, value in (("window", 0), ("ssim_lambda", 2.0), ("split_factor", 1.0)):
        with pytest.raises(ValueError, match=field):
            GaussianTrainConfig(**{field: value})
    with pytest.raises(ValueError, match="no key Gaussians"):
        learned_scores(GaussianModel(), np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"points must be a finite \[N, 3\]"):
        learned_scores(small_model(), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="a and b must be"):
        psnr(rgb, rgb[:-1])
    with pytest.raises(ValueError, match="at least 11 px"):
        ssim(rgb[:8, :8], rgb[:8, :8])
    with pytest.raises(ValueError, match="uint8 or float"):
        psnr(rgb.astype(np.int32), rgb)
    with pytest.raises(ValueError, match="rigid"):
        render_views(small_model(), CAM, [np.zeros((4, 4))])
    (tmp_path / "x.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with pytest.raises(ValueError, match="binary_little_endian"):
        read_gaussians_ply(tmp_path / "x.ply")


def wall_descriptors(points: np.ndarray) -> np.ndarray:
    """A smooth unit 8-d descriptor of a world point on the wall (x, y)."""
    x, y = points[..., 0], points[..., 1]
    d = np.stack(
        [np.cos(4 * x), np.sin(4 * x), np.cos(5 * y), np.sin(5 * y)]
        + [np.full_like(x, 0.3 * k) for k in range(1, 5)],
        -1,
    )
    return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def wall_descriptor_views(frames) -> list[tuple[np.ndarray, np.ndarray]]:
    """(descriptor map, T_wc) of each wall frame, from its depth and pose."""
    u, v = np.meshgrid(np.arange(CAM.width), np.arange(CAM.height))
    pix = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    views = []
    for _, depth, T_wc, _ in frames:
        p = transform_points(T_wc, CAM.backproject(pix, depth.ravel()))
        views.append((wall_descriptors(p).reshape(CAM.height, CAM.width, -1), T_wc))
    return views


def test_pca_decoder_recovers_a_low_rank_space():
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(12, 3)))[0].T  # [3, 12] orthonormal
    x = 0.2 + rng.normal(size=(500, 3)) @ basis
    mean, b, kept = pca_decoder(x, 3)
    assert kept == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(b @ b.T, np.eye(3), atol=1e-5)
    np.testing.assert_allclose(mean + ((x - mean) @ b.T) @ b, x, atol=1e-5)
    _, _, kept2 = pca_decoder(x, 2)
    assert 0.3 < kept2 < 1.0


@pytest.mark.slow  # the module's trained map (~25 s)
def test_alpha_features_render_the_maps_and_sit_on_the_gaussians(trained):
    frames, res = trained
    views = wall_descriptor_views(frames)
    cfg = AlphaFeatureConfig(dim=4, downscale=1, iterations=120, lr=0.02)
    f = fit_alpha_features(
        res.model, CAM, views, cfg, progress=False, log=lambda s: None
    )
    assert f.latent.shape == (len(res.model), 4) and f.basis.shape == (4, 8)
    assert f.explained_variance > 0.99  # the descriptors span 4 dimensions + mean
    assert f.history[-1] < 0.5 * f.history[0]
    assert f.render_cosine > 0.98
    # A single opaque wall: each Gaussian's own latent is close to the truth there.
    xyz = res.model.means.detach().numpy()
    cos = np.sum(f.at(res.model, xyz) * wall_descriptors(xyz), axis=1)
    assert np.median(cos) > 0.95
    # Read from the rendered latent maps instead: every point seen by view 1 gets
    # the blend at its pixel, which is what the fit optimised.
    poses = np.stack([fr[2] for fr in frames])
    view = np.ones(len(xyz), np.int64)
    got = f.rendered_at(res.model, xyz, view, poses, CAM)
    cos_r = np.sum(got * wall_descriptors(xyz), axis=1)
    assert np.median(cos_r) > 0.99 and np.median(cos_r) >= np.median(cos)
    behind = xyz[:3] + [0.0, 0.0, -5.0]  # behind every camera: falls back to at()
    np.testing.assert_allclose(
        f.rendered_at(res.model, behind, view[:3], poses, CAM), f.at(res.model, behind)
    )
    with pytest.raises(ValueError, match="indices into T_wc"):
        f.rendered_at(res.model, xyz[:2], np.array([0, 9]), poses, CAM)


@pytest.mark.slow  # the module's trained map (~25 s)
def test_alpha_features_name_bad_input(trained):
    frames, res = trained
    views = wall_descriptor_views(frames[:1])
    with pytest.raises(ValueError, match="views is empty"):
        fit_alpha_features(res.model, CAM, [], progress=False)
    with pytest.raises(ValueError, match=r"views\[0\] descriptor map must be"):
        fit_alpha_features(
            res.model, CAM, [(views[0][0][:-1], views[0][1])], progress=False
        )
    with pytest.raises(ValueError, match="no Gaussians"):
        fit_alpha_features(GaussianModel(), CAM, views, progress=False)
    with pytest.raises(ValueError, match="dim must be >= 1"):
        AlphaFeatureConfig(dim=0)
    with pytest.raises(ValueError, match=r"dim must be in \[1, 8\]"):
        pca_decoder(np.ones((4, 8)) + np.eye(4, 8), 9)
    f = fit_alpha_features(
        res.model,
        CAM,
        views,
        AlphaFeatureConfig(dim=2, downscale=1, iterations=2),
        progress=False,
        log=lambda s: None,
    )
    with pytest.raises(ValueError, match="fit them on this model"):
        f.at(small_model(), np.zeros((1, 3)))


def _reference_3dgs_load(path, max_sh_degree: int = 3) -> dict:
    """What graphdeco-inria/gaussian-splatting ``GaussianModel.load_ply`` does with
    a file (its numpy part, through plyfile as it does), asserts included."""
    plyfile = pytest.importorskip("plyfile")
    plydata = plyfile.PlyData.read(path)
    el = plydata.elements[0]
    xyz = np.stack(
        (np.asarray(el["x"]), np.asarray(el["y"]), np.asarray(el["z"])), axis=1
    )
    opacities = np.asarray(el["opacity"])[..., np.newaxis]
    features_dc = np.zeros((xyz.shape[0], 3, 1))
    for i in range(3):
        features_dc[:, i, 0] = np.asarray(el[f"f_dc_{i}"])
    extra = [p.name for p in el.properties if p.name.startswith("f_rest_")]
    extra = sorted(extra, key=lambda x: int(x.split("_")[-1]))
    assert len(extra) == 3 * (max_sh_degree + 1) ** 2 - 3
    features_extra = np.zeros((xyz.shape[0], len(extra)))
    for idx, name in enumerate(extra):
        features_extra[:, idx] = np.asarray(el[name])
    features_extra = features_extra.reshape(
        (features_extra.shape[0], 3, (max_sh_degree + 1) ** 2 - 1)
    )
    scale_names = sorted(
        (p.name for p in el.properties if p.name.startswith("scale_")),
        key=lambda x: int(x.split("_")[-1]),
    )
    scales = np.stack([np.asarray(el[n]) for n in scale_names], axis=1)
    rot_names = sorted(
        (p.name for p in el.properties if p.name.startswith("rot")),
        key=lambda x: int(x.split("_")[-1]),
    )
    rots = np.stack([np.asarray(el[n]) for n in rot_names], axis=1)
    return {
        "xyz": xyz,
        "dc": features_dc,
        "rest": features_extra,
        "opacity": opacities,
        "scales": scales,
        "rots": rots,
    }


def test_reference_3dgs_loader_opens_our_ply(tmp_path):
    m = small_model()
    path = tmp_path / "g.ply"
    write_gaussians_ply(m, path)
    g = _reference_3dgs_load(path)
    d = {k: p.detach().numpy() for k, p in m.named_parameters()}
    np.testing.assert_array_equal(g["xyz"], d["means"])
    np.testing.assert_array_equal(g["dc"][:, :, 0], d["sh0"])
    assert g["rest"].shape == (len(m), 3, 15) and not g["rest"].any()
    np.testing.assert_array_equal(g["opacity"][:, 0], d["opacity_logits"])
    np.testing.assert_array_equal(g["scales"], d["log_scales"])
    np.testing.assert_array_equal(g["rots"], d["quats"])


def test_we_read_a_plain_3dgs_ply_by_column_name(tmp_path):
    """A file in the INRIA layout written by plyfile, SH degree 1, other column
    order and none of our extra columns."""
    plyfile = pytest.importorskip("plyfile")
    n = 5
    rng = np.random.default_rng(0)
    names = (
        ["x", "y", "z", "opacity"]
        + [f"rot_{i}" for i in range(4)]
        + [f"f_dc_{i}" for i in range(3)]
        + [f"f_rest_{i}" for i in range(9)]
        + [f"scale_{i}" for i in range(3)]
    )
    v = np.zeros(n, dtype=[(k, "f4") for k in names])
    for k in names:
        v[k] = rng.standard_normal(n)
    path = tmp_path / "plain.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")]).write(str(path))
    back = read_gaussians_ply(path)
    np.testing.assert_array_equal(
        back.means.detach().numpy(), np.stack([v["x"], v["y"], v["z"]], 1)
    )
    np.testing.assert_array_equal(
        back.quats.detach().numpy(), np.stack([v[f"rot_{i}"] for i in range(4)], 1)
    )
    np.testing.assert_array_equal(back.opacity_logits.detach().numpy(), v["opacity"])
    assert not back.is_key.any()
    (tmp_path / "mesh.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
        b"property float x\nproperty float y\nproperty float z\nend_header\n"
        + bytes(12)
    )
    with pytest.raises(ValueError, match="not a 3DGS PLY, it lacks"):
        read_gaussians_ply(tmp_path / "mesh.ply")
