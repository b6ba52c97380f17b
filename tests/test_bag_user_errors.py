"""A user's mistake with bags is one line that says what is wrong and what to do: a ROS 1 bag given to read_bag
(with or without allow_partial), an existing bag directory given to snce-nav-graph or recorder_node; and the
shipped launch file makes sim_node wait for the recorder as snce-nav-graph does."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from snce_nav.data import BagReadError, read_bag

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def ros1_bag(path: Path) -> Path:
    store = get_typestore(Stores.ROS1_NOETIC)
    String = store.types["std_msgs/msg/String"]
    with Ros1Writer(path) as writer:
        conn = writer.add_connection("/chatter", String.__msgtype__, typestore=store)
        for i in range(3):
            writer.write(conn, i * 1000, store.serialize_ros1(String(data=f"m{i}"), String.__msgtype__))
    return path


@pytest.mark.parametrize("allow_partial", [False, True])
def test_a_ros1_bag_is_named_as_such_never_damaged_nor_silently_empty(tmp_path, allow_partial):
    bag = ros1_bag(tmp_path / "old.bag")
    with pytest.raises(BagReadError) as err:
        read_bag(bag, allow_partial=allow_partial)
    text = str(err.value)
    assert "ROS 1 bag" in text and "rosbags-convert" in text and str(bag) in text and "\n" not in text
    assert "damaged" not in text and "allow_partial" not in text


def test_a_folder_of_ros1_bags_is_named_as_such(tmp_path):
    ros1_bag(tmp_path / "old.bag")
    with pytest.raises(BagReadError, match="holds ROS 1 bags.*rosbags-convert"):
        read_bag(tmp_path)


def test_garbage_with_allow_partial_raises_instead_of_returning_nothing(tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"\x00" * 4096)
    with pytest.raises(BagReadError, match="nothing before the damage is readable"):
        read_bag(tmp_path / "junk", allow_partial=True)


def test_snce_nav_graph_with_an_existing_bag_says_so_in_one_line(tmp_path):
    (tmp_path / "bags" / "demo").mkdir(parents=True)
    done = subprocess.run([BIN / "snce-nav-graph", "--episodes", "1", "--bag", "bags/demo"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "bags/demo exists already" in lines[0] and "--bag" in lines[0], done.stderr
    assert "exited with code" not in done.stderr


def test_a_node_that_exits_is_quoted_by_snce_nav_graph():
    from snce_nav.cli.graph import last_error

    log = ("[INFO] [1.0] [recorder_node]: starting\n"
           "[FATAL] [recorder_node]: parameter 'bag': bags/demo exists already and a bag is never overwritten\n")
    assert last_error(log) == "parameter 'bag': bags/demo exists already and a bag is never overwritten"
    assert last_error("[ERROR] [12.5] [sim_node]: boom\n[INFO] [13.0] [sim_node]: bye") == "boom"
    assert last_error("") == ""


def test_recorder_node_with_an_existing_bag_exits_2_naming_the_parameter(tmp_path):
    pytest.importorskip("snce_nav_msgs")
    from snce_nav.ros.processes import graph_environment, random_domain_id

    (tmp_path / "taken").mkdir()
    done = subprocess.run([BIN / "recorder_node", "--ros-args", "-p", f"bag:={tmp_path / 'taken'}"],
                          capture_output=True, text=True, timeout=60,
                          env={**graph_environment(random_domain_id()), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert done.returncode == 2
    fatal = [x for x in (done.stdout + done.stderr).splitlines() if "[FATAL]" in x]
    assert len(fatal) == 1 and "parameter 'bag'" in fatal[0] and "exists already" in fatal[0], done.stderr
    assert "Traceback" not in done.stderr


def launch_min_subscribers(record: str) -> int:
    """sim_node's min_subscribers as the launch file computes it for ``record:=<record>`` (its PythonExpression,
    with the launch argument substituted)."""
    tree = ast.parse((REPO / "launch" / "snce_nav.launch.py").read_text())
    sim = next(c for c in ast.walk(tree) if isinstance(c, ast.Call)
               and any(k.arg == "executable" and getattr(k.value, "value", None) == "sim_node" for k in c.keywords))
    params = next(k.value for k in sim.keywords if k.arg == "parameters")
    value = next(v for item in params.elts if isinstance(item, ast.Dict)
                 for key, v in zip(item.keys, item.values) if key.value == "min_subscribers")
    assert isinstance(value, ast.Name)
    assign = next(n for n in ast.walk(tree) if isinstance(n, ast.Assign)
                  and any(isinstance(t, ast.Name) and t.id == value.id for t in n.targets))
    expression = next(c for c in ast.walk(assign.value) if isinstance(c, ast.Call)
                      and getattr(c.func, "id", None) == "PythonExpression")
    parts = []
    for element in expression.args[0].elts:
        if isinstance(element, ast.Constant):
            parts.append(element.value)
        else:
            assert ast.unparse(element) == "LaunchConfiguration('record')"
            parts.append(record)
    return int(eval("".join(parts)))  # what launch's PythonExpression does with it


def test_the_launch_file_makes_sim_node_wait_for_the_recorder_as_snce_nav_graph_does():
    from snce_nav.cli.graph import _overrides, build_parser

    assert launch_min_subscribers("true") == launch_min_subscribers("True") == launch_min_subscribers("1") == 2
    assert launch_min_subscribers("false") == launch_min_subscribers("0") == 1
    recording = _overrides(build_parser().parse_args([]))["sim_node"]["min_subscribers"]
    not_recording = _overrides(build_parser().parse_args(["--no-record"]))["sim_node"]["min_subscribers"]
    assert (recording, not_recording) == (launch_min_subscribers("true"), launch_min_subscribers("false"))
