"""The demo's rows share workspaces and maps only when their configs are equal."""

from dataclasses import replace

from splatloc_eval.demo import _fork_source
from splatloc_eval.variants import (
    VARIANTS_FULL,
    VARIANTS_GAUSSIANS,
    VARIANTS_QUICK,
    train_config,
)
from splatloc_export.export import CHOICES

ALL = VARIANTS_FULL + VARIANTS_GAUSSIANS


def test_a_workspace_key_names_one_training_config():
    for preset in ("room", "tiny"):
        seen = {}
        for v in ALL:
            cfg = train_config(preset, v)
            assert seen.setdefault(v.ws_key, cfg) == cfg, v.name
        # different folders hold different configs, except on tiny, whose default
        # of 1000 landmarks makes "saliency 1000" the same as ours
        repeats = len(seen) - len(set(map(repr, seen.values())))
        assert repeats == (1 if preset == "tiny" else 0)


def test_map_files_differ_when_exports_differ():
    keys = {}
    for v in ALL:
        assert keys.setdefault(v.map_key, v.name) == v.name, (v.map_key, v.name)
        extra = (("landmarks", (7,)), ("extractor_width", (320,)))
        for name, values in (*CHOICES.items(), *extra):
            for value in set(values) - {getattr(v, name)}:
                other = replace(v, **{name: value})
                assert other.map_key != v.map_key, (v.name, name, value)
    assert len({v.name for v in ALL}) == len(ALL)
    assert set(VARIANTS_QUICK) <= set(VARIANTS_FULL)


def test_fork_source_shares_exactly_the_stages_whose_configs_agree(tmp_path):
    from splatloc_train.train import stage_configs
    from splatloc_train.workspace import Workspace

    base = Workspace.create(tmp_path / "ws", {"dataset": "x", "format": "replica"})
    for stage, cfg in stage_configs(train_config("room")).items():
        base.mark_done(stage, cfg, [])
    by_name = {v.name: v for v in ALL}
    shared = {
        name: _fork_source(tmp_path, tmp_path / "ws", "room", by_name[name], ALL)[1]
        for name in ("ours, no novel views", "saliency 1000", "ours, t16")
    }
    upstream = ("observe", "field", "gaussians", "gaussian_features")
    assert shared["ours, no novel views"] == (*upstream, "landmarks", "keyframes")
    assert shared["saliency 1000"] == upstream
    assert shared["ours, t16"] == ()  # another extractor: nothing in common


def test_video_rows_name_rows_of_every_run():
    from splatloc_eval.variants import VIDEO_ROWS

    for source, _ in VIDEO_ROWS.values():
        assert source in {v.name for v in VARIANTS_QUICK}, source


def test_the_edge_rows_extractor_width_is_a_cap():
    from splatloc_eval.demo import _capped

    assert _capped((640, 480), 512) == (512, 384)
    assert _capped((320, 240), 512) is None  # narrower keyframes: as they are
    assert _capped((640, 480), None) is None
