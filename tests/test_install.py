"""A built wheel (what `pip install .` and colcon install too) holds every module its console scripts name, the
shipped checkpoints and the interface text, and its `snce-nav` runs from the installed copy alone."""
from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# what setup.py reads: the sources of the Python packages (snce_nav and the node folders) and the files it
# installs beside them
SOURCES = ("setup.py", "setup.cfg", "package.xml", "resource", "launch", "config", "msg_defs/msg", "msg_defs/srv",
           "snce_nav", "sim_node", "policy_node", "recorder_node", "zenoh_bridge")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the sources (so no build/ or egg-info lands in the working tree)."""
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        else:
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, src / name)
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                           "--disable-pip-version-check", "-q", "-w", str(out), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (whl,) = out.glob("snce_nav-*.whl")
    return whl


def _console_scripts(names: list[str], zf: zipfile.ZipFile) -> dict[str, str]:
    (ep,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    parser = configparser.ConfigParser()
    parser.read_string(zf.read(ep).decode())
    return {name: target.split(":")[0].strip() for name, target in parser["console_scripts"].items()}


def test_the_wheel_holds_every_console_scripts_module_and_the_package_data(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        scripts = _console_scripts(names, zf)
    assert {"snce-nav", "sim_node", "policy_node", "recorder_node", "zenoh_bridge", "snce-nav-graph"} <= set(scripts)
    for script, module in scripts.items():
        parts = module.split(".")
        assert "/".join(parts) + ".py" in names, f"console script {script}: {module} is not in {wheel.name}"
        for i in range(1, len(parts)):  # and every package above it is a package there
            assert "/".join(parts[:i]) + "/__init__.py" in names, f"{script}: {'.'.join(parts[:i])} has no __init__"
    for pattern_dir, ext in (("snce_nav/checkpoints", ".pt"), ("snce_nav/checkpoints", ".json")):
        shipped = sorted(p.name for p in (REPO / pattern_dir).glob(f"*{ext}"))
        assert shipped and all(f"{pattern_dir}/{n}" in names for n in shipped), (pattern_dir, ext)
    for kind in ("msg", "srv"):
        shipped = sorted(p.name for p in (REPO / "msg_defs" / kind).glob(f"*.{kind}"))
        assert shipped and all(f"snce_nav/data/{kind}/{n}" in names for n in shipped), kind
    # the jobs that drive policies are packaged too (imported lazily by the command line)
    assert {"snce_nav/jobs/__init__.py", "snce_nav/jobs/evaluate.py", "snce_nav/jobs/collect.py",
            "snce_nav/jobs/bench.py"} <= set(names)


def test_snce_nav_runs_from_the_installed_wheel_alone(wheel, tmp_path):
    target = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q",
                           "--disable-pip-version-check", "--target", str(target), str(wheel)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # PYTHONPATH comes before the editable install's finder: the installed copy is the one imported
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = ("import sys, snce_nav; from snce_nav.cli.main import main; print(snce_nav.__file__); "
            "sys.exit(main(['policies']))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = run.stdout.split()
    assert Path(lines[0]).is_relative_to(target), lines[0]
    assert {"orca", "sarl", "bc-snce", "bc-vanilla", "bc-random"} <= set(lines[1:])
