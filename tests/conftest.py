"""Session fixtures shared by the end-to-end tests: the ``tiny`` generated scene, a
workspace trained on it with a test-sized config, and the map exported from it."""

from __future__ import annotations

import pytest
from e2e import e2e_train_config


def pytest_collection_modifyitems(items):
    """Every test that needs the trained end-to-end workspace (about 100 s to make,
    once per session) is ``slow``: ``pytest -m "not slow"`` runs without it."""
    for item in items:
        if "e2e_workspace" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def e2e_scene(tmp_path_factory):
    """The ``tiny`` preset, seed 0, as a Dataset."""
    from splatloc_train.data import open_dataset
    from splatloc_train.synth.generate import generate

    out = tmp_path_factory.mktemp("e2e") / "tiny"
    generate(out, "tiny", seed=0)
    return open_dataset(out)


@pytest.fixture(scope="session")
def e2e_workspace(e2e_scene, tmp_path_factory):
    """(workspace path, training summary, captured log lines)."""
    from splatloc_train.train import train

    ws = tmp_path_factory.mktemp("e2e") / "ws"
    lines: list[str] = []
    summary = train(e2e_scene, ws, e2e_train_config(), progress=False, log=lines.append)
    return ws, summary, lines


@pytest.fixture(scope="session")
def e2e_map(e2e_workspace, tmp_path_factory):
    """Path of the map exported (baked int8, the default, + decoder) from the
    workspace."""
    from splatloc_export.export import ExportConfig, export_map

    out = tmp_path_factory.mktemp("e2e") / "tiny.slmap"
    export_map(e2e_workspace[0], out, ExportConfig(descriptors="both"))
    return out


@pytest.fixture(scope="module")
def loc(e2e_map):
    """A default Localizer on the e2e map, shared by a test module's tests."""
    from splatloc_rt.localizer import Localizer

    with Localizer.from_file(e2e_map) as loc:
        yield loc
