"""Train -> workspace -> export -> map, end to end on the tiny generated scene."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from e2e import E2E_CONFIG_OVERRIDES, e2e_train_config

from splatloc_rt.mapfile import MapFile
from splatloc_train.stages import STAGES
from splatloc_train.stages.fused import one_per_voxel
from splatloc_train.train import train
from splatloc_train.workspace import Workspace, WorkspaceError


def test_training_writes_every_stage(e2e_scene, e2e_workspace):
    ws_path, summary, _ = e2e_workspace
    ws = Workspace.open(ws_path)
    st = summary["stages"]
    n_kf = len(range(0, len(e2e_scene.train), 5))
    assert set(st) == {
        "observe",
        "field",
        "gaussians",
        "gaussian_features",
        "landmarks",
        "keyframes",
        "novel_views",
    }
    # the test config trains no Gaussians
    assert st["gaussians"]["skipped"] and st["gaussian_features"]["skipped"]
    assert st["observe"]["keyframes"] == n_kf and st["observe"]["key_points"] > 500
    assert st["field"]["holdout_cosine"] > 0.85
    assert st["landmarks"]["landmarks"] == E2E_CONFIG_OVERRIDES["landmarks"]
    lm = ws.load_arrays("landmarks")
    kp = ws.load_arrays("keypoints")
    # landmarks are key points, at most one per 2 cm voxel
    assert np.all(kp["is_key"][lm["point_index"]])
    vox = np.floor(lm["xyz"] / 0.02).astype(np.int64)
    assert len(np.unique(vox, axis=0)) == len(vox)
    kf = ws.load_arrays("keyframes")
    assert kf["global_descriptors"].shape == (n_kf, 16 * 128)
    assert kf["visible_offsets"][-1] == len(kf["visible_indices"]) > 0
    nv = ws.load_arrays("landmark_views")
    assert nv["descriptors"].shape == lm["descriptors"].shape
    assert nv["counts"].shape == (2, len(lm["xyz"]))
    assert st["novel_views"]["landmarks_covered"] > 0.8


def test_field_stage_records_metrics_that_can_fail(e2e_workspace):
    """The field's identification metrics sit far above the constant descriptor's,
    and the convergence record is consistent with the schedule."""
    _, summary, lines = e2e_workspace
    f = summary["stages"]["field"]
    assert 0 < f["steps"] <= E2E_CONFIG_OVERRIDES["max_steps"]
    assert len(f["window_loss"]) == f["steps"] // 100
    assert f["window_loss"][-1] < 0.5 * f["window_loss"][0]
    assert f["holdout_cosine"] > f["holdout_cosine_floor"]
    assert f["self_identification"] > f["self_identification_floor"] + 0.3
    assert f["heldout_identification"] > f["heldout_identification_floor"] + 0.1
    assert f["heldout_identification_fused"] > f["heldout_identification_floor"]
    assert any("self-identification" in ln and "constant" in ln for ln in lines)


def test_a_pickled_field_checkpoint_is_refused(e2e_workspace, tmp_path):
    import shutil

    import torch

    from splatloc_train.artifacts import load_field

    ws_path = tmp_path / "ws"
    shutil.copytree(e2e_workspace[0], ws_path)
    marker = tmp_path / "ran"
    torch.save({"state_dict": _Payload(marker)}, ws_path / "field.pt")
    with pytest.raises(ValueError, match="not a plain-tensor field checkpoint") as e:
        load_field(Workspace.open(ws_path))
    assert "\n" not in str(e.value)
    assert not marker.exists()
    assert load_field(Workspace.open(e2e_workspace[0])).descriptor_dim == 128


class _Payload:
    """Unpickling this would create ``marker``: what a hostile checkpoint does."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (type(self.marker).touch, (self.marker,))


def test_rerun_skips_finished_stages(e2e_scene, e2e_workspace):
    ws_path, _, _ = e2e_workspace
    lines: list[str] = []
    train(e2e_scene, ws_path, e2e_train_config(), progress=False, log=lines.append)
    assert sum("up to date, skipped" in ln for ln in lines) == len(STAGES)


def test_one_per_voxel_keeps_the_best():
    pts = np.array([[0.001, 0, 0], [0.005, 0.001, 0], [0.03, 0, 0], [0.031, 0, 0]])
    keep = one_per_voxel(pts, np.array([1.0, 2.0, 0.5, 0.1]), 0.02)
    assert keep.tolist() == [1, 2]


def test_exported_map_holds_the_workspace(e2e_scene, e2e_workspace, e2e_map):
    ws = Workspace.open(e2e_workspace[0])
    lm = ws.load_arrays("landmarks")
    with MapFile.open(e2e_map) as m:
        assert m.landmarks.count == len(lm["xyz"])
        err = np.abs(m.landmarks.positions() - lm["xyz"]).max()
        assert err <= np.abs(m.landmarks.step).max()  # within one quantization step
        assert m.descriptors.dim == 128 and m.decoder is not None
        assert m.keyframes.count == len(range(0, len(e2e_scene.train), 5))
        assert m.extractor.model_name == "aliked-n16"
        assert m.size < 8_000_000
        # baked descriptors are the fused ones merged with the novel views', int8
        # (the default): each value within half its row's quantization step
        merged = ws.load_arrays("landmark_views")["descriptors"].astype(np.float32)
        assert m.descriptors.precision == "int8"
        step = m.descriptors.scales[:, None]
        assert np.all(np.abs(m.descriptors.decode() - merged) <= 0.5 * step + 1e-7)


def test_decoder_graph_matches_the_field(e2e_workspace, e2e_map):
    from splatloc_export.onnx_decoder import run_decoder
    from splatloc_train.artifacts import load_field

    field = load_field(Workspace.open(e2e_workspace[0]))
    with MapFile.open(e2e_map) as m:
        xyz = m.landmarks.positions().astype(np.float32)
        onnx_desc = run_decoder(bytes(m.decoder.model), xyz)
    torch_desc = field.predict(xyz)
    cos = (onnx_desc * torch_desc).sum(1)
    assert cos.min() > 1 - 1e-4


def test_inspect_and_export_cli(e2e_workspace, e2e_map, tmp_path):
    from splatloc_export.cli import main as export_main
    from splatloc_train.gaussians.ply import read_gaussians_ply

    out = subprocess.run(
        [sys.executable, "-m", "splatloc_rt.inspect_cli", str(e2e_map)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    for section in ("landmarks", "descriptors", "extractor", "keyframes"):
        assert section in out
    ply = tmp_path / "lm.ply"
    assert (
        export_main(
            [str(e2e_workspace[0]), str(tmp_path / "m.slmap"), "--emit-ply", str(ply)]
        )
        == 0
    )
    model = read_gaussians_ply(ply)
    lm = Workspace.open(e2e_workspace[0]).load_arrays("landmarks")
    assert len(model) == E2E_CONFIG_OVERRIDES["landmarks"]
    assert np.allclose(model.means.detach().numpy(), lm["xyz"], atol=1e-6)
    raw = ply.read_bytes()
    header = raw[: raw.index(b"end_header")].decode("ascii")
    for prop in ("f_dc_0", "opacity", "scale_0", "rot_0", "landmark_score"):
        assert f"property float {prop}\n" in header


def test_alpha_export_needs_gaussians(e2e_workspace, tmp_path, capsys):
    from splatloc_export.cli import main as export_main

    out = tmp_path / "m.slmap"
    args = [str(e2e_workspace[0]), str(out), "--baked-from", "alpha"]
    assert export_main(args) == 2
    assert "train it with a gaussians preset" in capsys.readouterr().err
    assert not out.exists()


def test_export_refuses_partial_workspace(tmp_path, capsys):
    from splatloc_export.cli import main as export_main

    Workspace.create(tmp_path / "ws")
    assert export_main([str(tmp_path / "ws"), str(tmp_path / "m.slmap")]) == 2
    assert "no finished stage 'observe'" in capsys.readouterr().err
    with pytest.raises(WorkspaceError, match="not a workspace"):
        Workspace.open(tmp_path / "nope")


def test_retrieval_ranks_the_true_nearest_keyframe_first(e2e_scene, e2e_map):
    """A keyframe's own image retrieves itself; a test frame's top-3 holds the
    keyframe that sees most of what it sees (ground-truth poses and depth)."""
    from splatloc_rt.extract import Extractor
    from splatloc_rt.retrieval import rank, vlad
    from splatloc_train.keyframes import select_keyframes, visible_landmarks

    with MapFile.open(e2e_map) as m:
        ex = Extractor.from_bytes(bytes(m.extractor.model))
        cb, db = (
            np.asarray(m.retrieval.codebook),
            np.asarray(m.keyframes.global_descriptors),
        )
        kf = m.keyframes
        xyz = m.landmarks.positions()
        train = e2e_scene.train
        for k, i in enumerate(select_keyframes(train, 5)):
            top, _ = rank(vlad(ex(train[int(i)].rgb).descriptors, cb), db, 1)
            assert top[0] == k
        hits = []
        for f in list(e2e_scene.test)[::4]:
            seen = visible_landmarks(xyz, f.T_wc, f.camera, f.depth, 0.05)
            overlap = [np.isin(kf.visible(k), seen).sum() for k in range(kf.count)]
            top, _ = rank(vlad(ex(f.rgb).descriptors, cb), db, 3)
            hits.append(int(np.argmax(overlap)) in top.tolist())
        assert np.mean(hits) >= 0.8, hits


def test_train_config_names_bad_combinations(tmp_path, capsys):
    from splatloc_train.cli import main as train_main
    from splatloc_train.train import TrainConfig

    with pytest.raises(ValueError, match="needs Gaussians"):
        TrainConfig(landmark_score="learned")
    with pytest.raises(ValueError, match="gaussians must be one of"):
        TrainConfig(gaussians="slow")
    with pytest.raises(ValueError, match="landmark_selection must be"):
        TrainConfig(landmark_selection="random")
    TrainConfig(gaussians="fast-noreg", landmark_score="learned")  # the ablation
    code = train_main(
        [str(tmp_path), str(tmp_path / "ws"), "--landmark-score", "learned"]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "--gaussians fast" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "ws").exists()


def test_gaussian_stages_feed_learned_scores_and_alpha_maps(
    e2e_scene, e2e_workspace, tmp_path
):
    """Fork the e2e workspace, run the Gaussian stages at smoke size, select by
    learned score, and export both alpha-blended descriptor kinds."""
    from splatloc_export.export import ExportConfig, export_map
    from splatloc_train.gaussians.features import AlphaFeatureConfig

    ws_path = tmp_path / "ws_g"
    Workspace.open(e2e_workspace[0]).fork(ws_path, ("observe", "field"))
    cfg = dataclasses.replace(
        e2e_train_config(),
        gaussians="smoke",
        landmark_score="learned",
        alpha_features=AlphaFeatureConfig(iterations=20),
    )
    st = train(e2e_scene, ws_path, cfg, progress=False, log=lambda m: None)["stages"]
    assert st["gaussians"]["gaussians"] > 0 and "test_psnr_observed" in st["gaussians"]
    assert 0 < st["gaussian_features"]["explained_variance"] <= 1
    ws = Workspace.open(ws_path)
    base = Workspace.open(e2e_workspace[0]).load_arrays("landmarks")
    lm = ws.load_arrays("landmarks")
    assert not np.array_equal(lm["point_index"], base["point_index"])  # other Sig
    for kind in ("alpha", "alpha-rendered"):
        out = tmp_path / f"{kind}.slmap"
        export_map(ws_path, out, ExportConfig(baked_from=kind, precision="fp32"))
        with MapFile.open(out) as m:
            d = m.descriptors.decode()
        assert d.shape == lm["descriptors"].shape
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=2e-3)
