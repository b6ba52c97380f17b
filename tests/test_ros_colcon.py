"""`colcon build` with the pip-installed colcon and ROS 2 wheels builds snce_nav_msgs (ament_cmake/rosidl) and
snce_nav (ament_python), and `ros2 run snce_nav policy_node` would find a working executable."""
from __future__ import annotations

import os
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from snce_nav.ros.processes import graph_environment, random_domain_id

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
STAMP = REPO / ".venv" / ".snce_nav-installed"


@pytest.mark.skipif(not (BIN / "colcon").exists() or shutil.which("make") is None, reason="needs colcon and make")
def test_colcon_build_puts_the_node_executables_where_ros2_run_looks(tmp_path):
    ws = tmp_path / "ws"
    # -o: never rebuild the virtual environment from inside a test
    build = subprocess.run(["make", "-C", str(REPO), "-o", str(STAMP), "colcon-check", f"COLCON_WS={ws}"],
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    for exe in ("sim_node", "policy_node", "recorder_node", "zenoh_bridge"):
        assert os.access(ws / "install/snce_nav/lib/snce_nav" / exe, os.X_OK)
    # what `ros2 run snce_nav policy_node` does: find the package prefix in the ament index, run lib/<pkg>/<exe>
    script = ("source install/setup.bash && "
              "prefix=$(python -c \"from ament_index_python.packages import get_package_prefix as p; print(p('snce_nav'))\") && "
              "echo PREFIX=$prefix && exec $prefix/lib/snce_nav/policy_node --ros-args -p stale_after:=-1.0")
    env = {**graph_environment(random_domain_id()), "PATH": f"{BIN}:{os.environ['PATH']}"}
    proc = subprocess.Popen(["bash", "-c", script], cwd=ws, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if not select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))[0]:
                break  # no output before the deadline
            line = proc.stdout.readline()
            lines.append(line)
            if "policy 'bc-snce'" in line or not line:
                break
        # the default policy is the shipped Social-NCE one: its checkpoint came with the colcon install
        assert any("policy 'bc-snce'" in line for line in lines), "".join(lines)
        assert any(f"PREFIX={ws}/install/snce_nav" in line for line in lines), "".join(lines)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, "".join(lines)[-2000:] + proc.stdout.read()[-4000:]
