"""The demo's rows share workspaces and maps only when their configs are equal."""

from benchmarks.demo import (
    VARIANTS_FULL,
    VARIANTS_GAUSSIANS,
    VARIANTS_QUICK,
    _fork_source,
    train_config,
)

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
        key = f"{v.ws_key}_{v.descriptors}_{v.precision}_{v.baked_from}"
        assert keys.setdefault(key, v.name) == v.name, (key, v.name)
    assert len({v.name for v in ALL}) == len(ALL)
    assert set(VARIANTS_QUICK) <= set(VARIANTS_FULL)


def test_fork_source_falls_back_to_the_base(tmp_path):
    for v in ALL:
        src, stages = _fork_source(tmp_path, tmp_path / "ws", "room", v, ALL)
        assert src == tmp_path / "ws" and stages == ("observe", "field")
