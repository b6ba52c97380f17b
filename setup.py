"""snce_nav: an ament_python package that is also an ordinary pip-installable Python project."""
import shutil
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
PACKAGE = "snce_nav"


class BuildWithInterfaces(build_py):
    """Ship the msg_defs/{msg,srv} text inside the package (snce_nav/data/msg, .../srv) so the bag
    layer can register the interfaces with rosbags when installed from a wheel."""

    def run(self):
        super().run()
        for kind in ("msg", "srv"):
            src = HERE / "msg_defs" / kind
            dst = Path(self.build_lib) / PACKAGE / "data" / kind
            if src.is_dir():
                dst.mkdir(parents=True, exist_ok=True)
                for f in src.glob(f"*.{kind}"):
                    shutil.copy2(f, dst / f.name)


setup(
    name=PACKAGE,
    version="0.1.0",
    description="Crowd navigation with Social-NCE on a CrowdSim-exact batched simulator, with ROS 2 nodes",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=["snce_nav", "snce_nav.*", "sim_node", "sim_node.*",
                                    "policy_node", "policy_node.*", "recorder_node", "recorder_node.*",
                                    "zenoh_bridge", "zenoh_bridge.*"]),
    package_data={"snce_nav": ["checkpoints/*.pt", "checkpoints/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/launch", [str(f.relative_to(HERE)) for f in sorted((HERE / "launch").glob("*.launch.py"))]),
        ("share/" + PACKAGE + "/config", [str(f.relative_to(HERE)) for f in sorted((HERE / "config").glob("*.yaml"))]),
    ],
    install_requires=["numpy", "numba", "torch", "rosbags", "gymnasium", "tqdm", "matplotlib", "pyyaml"],
    zip_safe=False,
    cmdclass={"build_py": BuildWithInterfaces},
    entry_points={
        "console_scripts": [
            "snce-nav = snce_nav.cli.main:main",
            # the ROS 2 nodes (`ros2 run snce_nav <name>` after colcon build) and the graph launcher for pip users
            "sim_node = sim_node.node:main",
            "policy_node = policy_node.node:main",
            "recorder_node = recorder_node.node:main",
            "zenoh_bridge = zenoh_bridge.node:main",
            "snce-nav-graph = snce_nav.cli.graph:main",
        ],
    },
)
