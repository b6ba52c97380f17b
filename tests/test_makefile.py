"""The Makefile's targets: `make colcon-check` builds the venv only when it is missing, never reinstalls it."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
STAMP = ".venv/.snce_nav-installed"


def dry_run(tmp_path: Path, target: str, *, stamp: bool) -> str:
    """`make -n <target>` on a copy of the Makefile with requirements.txt newer than the venv (-W)."""
    shutil.copy(REPO / "Makefile", tmp_path / "Makefile")
    for name in ("requirements.txt", "setup.py", "setup.cfg", "msg_defs/CMakeLists.txt", "msg_defs/pyproject.toml",
                 "msg_defs/package.xml"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("")
    if stamp:
        (tmp_path / STAMP).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / STAMP).write_text("")
    done = subprocess.run(["make", "-n", "-W", "requirements.txt", target], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_colcon_check_never_reinstalls_an_existing_venv(tmp_path):
    out = dry_run(tmp_path, "colcon-check", stamp=True)
    assert "colcon" in out and "pip install" not in out and "-m venv" not in out, out
    assert "pip install" in dry_run(tmp_path, "venv", stamp=True)  # `make venv` does reinstall it
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    assert "pip install" in dry_run(fresh, "colcon-check", stamp=False)  # a missing venv is built first
