"""The base install is the device runtime, exactly.

Builds the wheel from the tracked files, installs it without extras into a fresh
virtual environment (pip resolves the runtime dependencies from the configured
registry, its cache makes a re-run quick) and checks there: no torch or numba, the
install size, that every direct dependency is imported while the runtime opens the
test map and localizes a frame, that the licence files are in the wheel, and that
every console script answers ``--version`` and names the extra it lacks in one line
with exit code 2. Skipped, with pip's message, only when the registry cannot be
reached.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

# The install without extras: 316 MB measured here (numpy 2.4, onnxruntime 1.32,
# OpenCV 5.1), 539-562 MB before numba and llvmlite left the base dependencies. The
# bound leaves room for dependency updates.
MAX_INSTALL_MB = 400

SCRIPTS = {
    "splatloc-synth": "train",
    "splatloc-train": "train",
    "splatloc-export": "export",
    "splatloc-eval": "eval",
    "splatloc-bench": "eval",
    "splatloc-demo": "all",
}
"""Console scripts that need an extra, and the extra each names."""

UNREACHABLE = (
    "No matching distribution",
    "Could not find a version",
    "NewConnectionError",
    "Network is unreachable",
    "Temporary failure in name resolution",
    "Max retries exceeded",
)


def _tracked_copy(dest: Path) -> Path:
    """The files git tracks or would track (what a commit holds), copied so the
    build writes no build/ or egg-info into the working tree."""
    try:
        names = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout.split(b"\0")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: cannot list the tracked files")
    for raw in names:
        if not raw:
            continue
        src = ROOT / raw.decode()
        if src.is_file():
            (dest / raw.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / raw.decode())
    return dest


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = _tracked_copy(tmp_path_factory.mktemp("src"))
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(out),
            str(src),
        ],
        check=True,
        capture_output=True,
    )
    (whl,) = out.glob("splatloc-*.whl")
    return whl


@pytest.fixture(scope="module")
def base_venv(wheel, tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("venv") / "base"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    proc = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-compile",
            str(wheel),
        ],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        if any(s in proc.stderr for s in UNREACHABLE):
            last = proc.stderr.strip().splitlines()[-1]
            pytest.skip(f"package registry unreachable: {last}")
        raise AssertionError(proc.stderr)
    return venv


def test_wheel_carries_the_licences_and_only_our_packages(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        meta_name = next(n for n in names if n.endswith(".dist-info/METADATA"))
        meta = z.read(meta_name).decode()
    licences = [n for n in names if "/licenses/" in n]
    assert any(n.endswith("/licenses/LICENSE") for n in licences), licences
    assert any(n.endswith("ALIKED-BSD-3.txt") for n in licences), licences
    assert "splatloc_eval/templates/report.md" in names  # the demo report's prose
    assert "License-Expression: Apache-2.0" in meta
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"splatloc_rt", "splatloc_train", "splatloc_export", "splatloc_eval"}
    requires = [
        line.split(":", 1)[1].strip()
        for line in meta.splitlines()
        if line.startswith("Requires-Dist:")
    ]
    base = [r for r in requires if "extra ==" not in r]
    assert not any(r.startswith(("torch", "numba")) for r in base), base
    light = [r for r in requires if 'extra == "eval"' in r]
    assert light and not any(r.startswith(("torch", "numba")) for r in light), light
    pinned = [r for r in requires if "==" in r.split(";")[0]]
    assert not pinned, f"exact pins in the metadata: {pinned}"


def test_base_install_is_the_runtime(base_venv, e2e_map, e2e_scene, tmp_path):
    py = base_venv / "bin" / "python"
    frame = e2e_scene.train[10]
    img = tmp_path / "query.npy"
    np.save(img, frame.rgb)
    cam = frame.camera
    code = textwrap.dedent(
        f"""
        import importlib.metadata as md, importlib.util, json, re, sys, sysconfig
        from pathlib import Path
        import numpy as np
        from splatloc_rt import Camera, Localizer, LocalizerOptions

        cam = Camera.pinhole({cam.fx}, {cam.fy}, {cam.cx}, {cam.cy}, {cam.width},
                             {cam.height})
        with Localizer.from_file({str(e2e_map)!r}, LocalizerOptions()) as loc:
            res = loc.localize(np.load({str(img)!r}), cam)
        site = Path(sysconfig.get_paths()["purelib"])
        imported = set()
        for mod, dists in md.packages_distributions().items():
            if mod in sys.modules:
                imported.update(md.metadata(d)["Name"].lower() for d in dists)
        direct = [re.match(r"[A-Za-z0-9_.-]+", r).group(0).lower()
                  for r in md.requires("splatloc") if "extra ==" not in r]
        installed = sorted(d.metadata["Name"].lower() for d in md.distributions())
        size = sum(f.stat().st_size for f in site.rglob("*") if f.is_file()
                   and not f.relative_to(site).parts[0].startswith(("pip", "setuptools",
                   "_distutils_hack", "pkg_resources", "distutils-precedence")))
        print(json.dumps(dict(
            success=res.success, reason=res.reason,
            torch=importlib.util.find_spec("torch") is not None,
            numba=importlib.util.find_spec("numba") is not None,
            heavy=[m for m in ("torch", "numba", "onnx", "splatloc_train",
                               "splatloc_export", "splatloc_eval") if m in sys.modules],
            imported=sorted(imported), direct=direct, installed=installed,
            size_mb=size / 1e6)))
        """
    )
    env = {
        k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")
    }
    out = subprocess.run(
        [str(py), "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    print(
        f"base install: {r['size_mb']:.0f} MB; installed {r['installed']}; "
        f"imported while localizing {r['imported']}"
    )
    assert r["success"], r["reason"]
    assert not r["torch"] and not r["numba"], "torch/numba in the base install"
    assert not r["heavy"], r["heavy"]
    # every dependency we declare is used by the runtime itself
    assert set(r["direct"]) <= set(r["imported"]), (r["direct"], r["imported"])
    # what else is installed comes with a direct dependency (onnxruntime declares
    # packaging and protobuf); nothing the extras bring
    others = set(r["installed"]) - set(r["imported"]) - {"pip", "setuptools"}
    assert others <= {"packaging", "protobuf"}, others
    assert r["size_mb"] < MAX_INSTALL_MB, r["size_mb"]


@pytest.mark.parametrize(("script", "extra"), sorted(SCRIPTS.items()))
def test_script_without_its_extra_names_the_install(base_venv, script, extra):
    exe = base_venv / "bin" / script
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    version = subprocess.run(
        [str(exe), "--version"], capture_output=True, text=True, env=env
    )
    assert version.returncode == 0 and version.stdout.startswith(script), version
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, env=env)
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert f"pip install 'splatloc[{extra}]'" in lines[0], lines[0]
    assert lines[0].startswith(f"{script}: needs "), lines[0]


def test_inspect_runs_on_the_base_install(base_venv, e2e_map):
    exe = base_venv / "bin" / "splatloc-inspect"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [str(exe), str(e2e_map)], capture_output=True, text=True, env=env
    )
    assert out.returncode == 0, out.stderr
    assert "accepted" in out.stdout
