"""The shared CLI pieces: progress in log files, -v/-q levels, extras from metadata."""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import textwrap

from splatloc_rt import cli_support


def test_progress_is_one_log_line_when_stderr_is_not_a_terminal(tmp_path):
    """Redirected to a file, a bar leaves one line per bar and no carriage returns
    (tqdm's frames would pile up there)."""
    code = textwrap.dedent(
        """
        import logging
        from splatloc_rt.cli_support import progress
        logging.basicConfig(level=logging.INFO, format="%(message)s")
        total = sum(progress(range(50), desc="frames", unit="frame"))
        with progress(total=7, desc="steps") as bar:
            for _ in range(7):
                bar.update()
            bar.set_postfix(loss=0.5)
        for _ in progress(range(3), desc="hidden", disable=True):
            pass
        print(total)
        """
    )
    log = tmp_path / "run.log"
    with open(log, "w") as err:
        out = subprocess.run(
            [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=err, text=True
        )
    assert out.returncode == 0 and out.stdout.strip() == "1225"
    text = log.read_text()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("frames: 50 frame in ")
    assert lines[1].startswith("steps: 7 it in ") and lines[1].endswith("(loss=0.5)")


def test_verbosity_flags_set_the_logging_level():
    p = argparse.ArgumentParser()
    cli_support.add_common_arguments(p)
    root = logging.getLogger()
    saved = root.level, list(root.handlers)
    try:
        assert cli_support.setup_logging(p.parse_args([])) == logging.INFO
        assert cli_support.setup_logging(p.parse_args(["-q"])) == logging.WARNING
        assert cli_support.setup_logging(p.parse_args(["-vv"])) == logging.DEBUG
        assert root.level == logging.DEBUG
    finally:
        root.setLevel(saved[0])
        root.handlers[:] = saved[1]


def test_extras_come_from_the_installed_metadata():
    """[export] expands its splatloc[train] self-reference; nothing is missing in
    the development environment."""
    export = cli_support.extra_requirements("export")
    assert {"onnx", "onnxscript", "torch", "numba"} <= set(export)
    assert "torch" not in cli_support.extra_requirements("eval")
    assert cli_support.missing_distributions("all") == []
    assert cli_support.install_hint("train") == "pip install 'splatloc[train]'"
