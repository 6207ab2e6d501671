"""Workspace: versioned, atomic, resumable."""

import json

import numpy as np
import pytest

from splatloc_train.workspace import Workspace, WorkspaceError, atomic_path


def test_round_trip_and_stage_records(tmp_path):
    ws = Workspace.create(tmp_path / "ws", {"dataset": "x"})
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    f = ws.save_arrays("keypoints", xyz=a, score=a[:, 0])
    cfg = {"threshold": 0.2, "subsample": 64}
    assert not ws.stage_done("keypoints", cfg)
    ws.mark_done("keypoints", cfg, [f], count=3)
    again = Workspace.open(tmp_path / "ws")
    assert again.stage_done("keypoints", {"subsample": 64, "threshold": 0.2})
    assert not again.stage_done("keypoints", {"subsample": 32, "threshold": 0.2})
    assert again.stage_record("keypoints")["count"] == 3
    assert np.array_equal(again.load_arrays("keypoints")["xyz"], a)
    # a deleted output file makes the stage not done
    (tmp_path / "ws" / f).unlink()
    assert not again.stage_done("keypoints", cfg)
    # re-creating keeps finished stages
    assert "keypoints" in Workspace.create(tmp_path / "ws")._meta["stages"]


def test_refuses_other_versions_and_non_workspaces(tmp_path):
    ws = Workspace.create(tmp_path / "ws")
    meta = json.loads((ws.root / "workspace.json").read_text())
    meta["version"] = 99
    (ws.root / "workspace.json").write_text(json.dumps(meta))
    with pytest.raises(WorkspaceError, match="version 99.*re-run"):
        Workspace.open(ws.root)
    with pytest.raises(WorkspaceError, match="not a workspace"):
        Workspace.open(tmp_path / "nothing")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "precious.txt").write_text("keep me")
    with pytest.raises(WorkspaceError, match="not empty"):
        Workspace.create(tmp_path / "full")
    assert (tmp_path / "full" / "precious.txt").read_text() == "keep me"


def test_partial_workspace_names_the_missing_stage(tmp_path):
    ws = Workspace.create(tmp_path / "ws")
    with pytest.raises(WorkspaceError, match="no finished stage 'field'"):
        ws.stage_record("field")
    with pytest.raises(WorkspaceError, match="lacks landmarks.npz"):
        ws.load_arrays("landmarks")
    with pytest.raises(WorkspaceError, match="files not written"):
        ws.mark_done("field", {}, ["field.pt"])


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_fork_shares_finished_stages(tmp_path):
    ws = Workspace.create(tmp_path / "ws")
    f = ws.save_arrays("keypoints", xyz=np.zeros((2, 3)))
    ws.mark_done("observe", {"a": 1}, [f])
    g = ws.save_arrays("landmarks", xyz=np.ones((1, 3)))
    ws.mark_done("landmarks", {"b": 2}, [g])
    fork = ws.fork(tmp_path / "fork", ("observe",))
    assert fork.stage_done("observe", {"a": 1})
    assert not fork.stage_done("landmarks", {"b": 2})
    assert not (tmp_path / "fork" / "landmarks.npz").exists()
    assert Workspace.open(tmp_path / "fork").stage_done("observe", {"a": 1})
    with pytest.raises(WorkspaceError, match="exists"):
        ws.fork(tmp_path / "fork", ("observe",))


def test_the_query_extractor_is_the_one_the_workspace_recorded(tmp_path):
    # a workspace trained with other pyramid levels or keypoint counts must not
    # get the exporter's own defaults (query and keyframe descriptors would differ)
    from splatloc_export.export import query_extractor

    ws = Workspace.create(tmp_path / "ws", {"dataset": "x"})
    observe = {
        "extractor": "aliked-t16",
        "extractor_scales": [1.0, 0.75, 0.5],
        "retrieval_keypoints": 300,
    }
    ws.mark_done("observe", observe, [])
    assert query_extractor(ws) == ("aliked-t16", (1.0, 0.75, 0.5), 300)
    del observe["extractor_scales"]
    ws.mark_done("observe", observe, [])
    with pytest.raises(WorkspaceError, match=r"does not record \['extractor_scales'\]"):
        query_extractor(ws)


def test_artifacts_check_what_they_write_and_read(tmp_path):
    from splatloc_train.artifacts import Keyframes, Samples

    ws = Workspace.create(tmp_path / "ws", {"dataset": "x"})
    pts = np.zeros((5, 3), np.float32)
    assert Samples(points=pts, descriptors=np.ones((5, 8), np.float16)).save(ws)
    back = Samples.load(ws)
    assert back.descriptors.dtype == np.float16 and back.points.shape == (5, 3)
    with pytest.raises(WorkspaceError, match="descriptors has 4 along S"):
        Samples(points=pts, descriptors=np.ones((4, 8), np.float16))
    with pytest.raises(WorkspaceError, match="points holds NaN"):
        Samples(points=pts + np.nan, descriptors=np.ones((5, 8), np.float16))
    ws.save_arrays("samples", points=pts)  # a damaged file: one array missing
    with pytest.raises(WorkspaceError, match=r"samples.npz holds \['points'\]"):
        Samples.load(ws)
    ws.save_arrays("samples", points=pts, descriptors=np.ones((5, 8), np.int8))
    with pytest.raises(WorkspaceError, match="re-run `splatloc-train`"):
        Samples.load(ws)
    with pytest.raises(WorkspaceError, match="visible_offsets must be 2 row starts"):
        Keyframes(
            names=np.array(["a"]),
            T_wc=np.eye(4)[None],
            intrinsics=np.ones(4),
            size=np.array([4, 4]),
            global_descriptors=np.zeros((1, 8), np.float16),
            codebook=np.zeros((2, 4), np.float32),
            visible_offsets=np.array([0, 5], np.uint32),
            visible_indices=np.zeros(3, np.uint32),
        )
