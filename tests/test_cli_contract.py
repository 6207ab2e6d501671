"""Every console script: help and default for each option (once), ``--version``,
``-v/-q``, and a one-line error with exit code 2 for each bad path the issue lists,
run through the installed entry points (``.venv/bin/splatloc-*``)."""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from splatloc_rt.cli_support import HelpFormatter

MAINS = {
    "splatloc-synth": "splatloc_train.synth.cli:main",
    "splatloc-train": "splatloc_train.cli:main",
    "splatloc-export": "splatloc_export.cli:main",
    "splatloc-inspect": "splatloc_rt.inspect_cli:main",
    "splatloc-eval": "splatloc_eval.evaluate:main",
    "splatloc-bench": "splatloc_eval.bench_localize:main",
    "splatloc-demo": "splatloc_eval.demo:main",
}


class _Parser(Exception):
    def __init__(self, parser):
        self.parser = parser


def _parser_of(target: str, monkeypatch) -> argparse.ArgumentParser:
    """The parser a CLI's main builds, caught at its parse_args call."""

    def grab(self, *a, **k):
        raise _Parser(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", grab)
    module, _, func = target.partition(":")
    with pytest.raises(_Parser) as caught:
        getattr(importlib.import_module(module), func)([])
    return caught.value.parser


@pytest.mark.parametrize("script", sorted(MAINS))
def test_every_option_has_help_and_its_default_once(script, monkeypatch):
    p = _parser_of(MAINS[script], monkeypatch)
    assert isinstance(p.formatter_class, type) and issubclass(
        p.formatter_class, HelpFormatter
    ), script
    fmt = p._get_formatter()
    flags = set()
    for action in p._actions:
        flags.update(action.option_strings)
        if action.help == argparse.SUPPRESS:
            continue
        text = fmt._expand_help(action) if action.help else ""
        name = "/".join(action.option_strings) or action.dest
        assert text.strip(), f"{script} {name} has no help"
        assert text.lower().count("default") <= 1, f"{script} {name}: {text}"
        has_value = action.option_strings and not isinstance(
            action, (argparse._StoreTrueAction, argparse._VersionAction)
        )
        if has_value and action.nargs != 0 and action.default not in (None, []):
            assert "default" in text.lower(), f"{script} {name} hides its default"
    assert {"--version", "-v", "-q"} <= flags, script


def _run(script: str, *args: str, cwd: Path | None = None):
    exe = shutil.which(script) or str(Path(sys.executable).parent / script)
    env = dict(os.environ)
    return subprocess.run(
        [exe, *args], capture_output=True, text=True, timeout=300, cwd=cwd, env=env
    )


def _one_line_error(out, script: str, *phrases: str) -> str:
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    assert "Traceback" not in out.stderr, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"{script}: error: "), lines[0]
    for phrase in phrases:
        assert phrase in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("script", sorted(MAINS))
def test_version(script):
    out = _run(script, "--version")
    assert out.returncode == 0 and out.stdout.split()[0] == script, out


@pytest.fixture
def not_a_map(tmp_path) -> Path:
    p = tmp_path / "notes.slmap"
    p.write_text("hello, this is a text file and not a map at all\n" * 4)
    return p


def test_bench_missing_map(tmp_path, e2e_scene):
    out = _run("splatloc-bench", str(tmp_path / "nope.slmap"), str(e2e_scene.root))
    _one_line_error(out, "splatloc-bench", "does not exist")


def test_bench_non_map_file(not_a_map, e2e_scene):
    out = _run("splatloc-bench", str(not_a_map), str(e2e_scene.root))
    _one_line_error(out, "splatloc-bench", str(not_a_map))


def test_bench_empty_data_folder(e2e_map, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = _run("splatloc-bench", str(e2e_map), str(empty))
    _one_line_error(out, "splatloc-bench", str(empty))


def test_bench_against_is_not_a_checkout(e2e_map, e2e_scene, tmp_path):
    out = _run(
        "splatloc-bench", str(e2e_map), str(e2e_scene.root), "--against", str(tmp_path)
    )
    _one_line_error(out, "splatloc-bench", "not a checkout")


def test_eval_map_is_a_folder(tmp_path, e2e_scene):
    out = _run("splatloc-eval", str(tmp_path), str(e2e_scene.root))
    _one_line_error(out, "splatloc-eval", "is a folder")


def test_eval_non_map_file(not_a_map, e2e_scene):
    out = _run("splatloc-eval", str(not_a_map), str(e2e_scene.root))
    _one_line_error(out, "splatloc-eval", str(not_a_map))


def test_train_workspace_is_a_file(tmp_path, e2e_scene):
    ws = tmp_path / "ws"
    ws.write_text("x")
    out = _run("splatloc-train", str(e2e_scene.root), str(ws))
    _one_line_error(out, "splatloc-train", "is a file")


def test_train_workspace_not_empty(tmp_path, e2e_scene):
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "holiday.jpg").write_bytes(b"\xff\xd8")
    out = _run("splatloc-train", str(e2e_scene.root), str(ws))
    _one_line_error(out, "splatloc-train", "not a workspace")
    assert (ws / "holiday.jpg").exists() and len(list(ws.iterdir())) == 1


def test_demo_out_is_a_file(tmp_path):
    f = tmp_path / "report.txt"
    f.write_text("x")
    out = _run("splatloc-demo", "--out", str(f))
    _one_line_error(out, "splatloc-demo", "is a file")


def test_inspect_folder(tmp_path):
    out = _run("splatloc-inspect", str(tmp_path))
    _one_line_error(out, "splatloc-inspect", "is a folder")
