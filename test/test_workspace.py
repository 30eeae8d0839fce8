"""The workspace's own setup: colcon.meta is what colcon builds with, and the setup script stops
with one clear sentence when the toolchain or the package index is missing."""

import os
import shutil
import subprocess
from pathlib import Path

from conftest import ROOT

SETUP = ROOT / "scripts" / "setup.sh"


def test_colcon_meta_settings_reach_the_build():
    cache = (ROOT / "build" / "balloon_msgs" / "CMakeCache.txt").read_text()
    # these come from colcon.meta only (colcon's own default would be an empty build type and
    # BUILD_TESTING=ON)
    assert "CMAKE_BUILD_TYPE:STRING=Release" in cache
    assert "BUILD_TESTING:BOOL=OFF" in cache


def _setup(env, cwd=ROOT, script=SETUP):
    return subprocess.run(
        ["bash", str(script), "--no-build"],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


def test_wrong_python_is_refused_in_one_sentence(tmp_path):
    fake = tmp_path / "python3.9"  # answers like a Python 3.9 interpreter
    fake.write_text("#!/bin/sh\necho 3.9\n")
    fake.chmod(0o755)
    out = _setup(dict(os.environ, BALLOON_PYTHON=str(fake)))
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Python 3.9" in lines[0] and "need Python 3.11" in lines[0]


def test_missing_cmake_is_refused_in_one_sentence(tmp_path):
    # a PATH with python3.11 and the basic tools but no cmake
    bindir = tmp_path / "bin"
    bindir.mkdir()
    for tool in (
        "python3.11",
        "bash",
        "sha256sum",
        "cut",
        "cat",
        "dirname",
        "sed",
        "grep",
        "cc",
        "gcc",
        "c++",
        "g++",
    ):
        path = shutil.which(tool)
        if path:
            (bindir / tool).symlink_to(path)
    out = _setup({"PATH": str(bindir), "HOME": os.environ.get("HOME", "/root")})
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "cmake" in lines[0] and "install" in lines[0], out.stderr


def test_unreachable_package_index_is_refused_in_one_sentence(tmp_path):
    # a fresh copy of the setup files: no .venv, so the script must reach the index
    (tmp_path / "scripts").mkdir()
    shutil.copy(SETUP, tmp_path / "scripts" / "setup.sh")
    shutil.copy(ROOT / "requirements.lock", tmp_path / "requirements.lock")
    env = dict(os.environ, PIP_INDEX_URL="http://127.0.0.1:9/simple")
    env.pop("VIRTUAL_ENV", None)
    out = _setup(env, cwd=tmp_path, script=tmp_path / "scripts" / "setup.sh")
    assert out.returncode == 1
    assert "cannot be reached" in out.stderr and "PIP_INDEX_URL" in out.stderr, out.stderr
    assert not Path(tmp_path / ".venv" / ".setup-stamp").exists()


def test_safety_campaign_tables_of_the_docs_match_their_json():
    """docs/faults.md's safety-campaign and sigma-calibration tables are what
    scripts/safety_tables.py makes of docs/results/safety-campaign.json (no hand-edited
    figure), and every configuration of that JSON is a real campaign: runs counted, the
    commands that reproduce it recorded."""
    import json
    import sys

    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "safety_tables.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads((ROOT / "docs" / "results" / "safety-campaign.json").read_text())
    assert doc["runs"] == sum(c["runs"] for c in doc["configs"])
    assert doc["bad_release"] == sum(c["bad_release"] for c in doc["configs"])
    for c in doc["configs"]:
        assert c["commands"] and all("balloon campaign" in cmd for cmd in c["commands"])
        n = c["success"] + c["bad_release"] + c["late"] + c["no_release"] + c["error"]
        assert n == c["runs"]
