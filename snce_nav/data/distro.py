"""The ROS 2 distribution a bag names in metadata.yaml's ``ros_distro`` (rosbags writes "rosbags" there)."""
from __future__ import annotations

import json
import os
import re
from importlib.metadata import PackageNotFoundError, version

from snce_nav.data.messages import BASE_STORE

# rclpy's major version -> its ROS 2 distribution (a newer major than listed: rolling)
RCLPY_DISTROS = {3: "humble", 4: "iron", 7: "jazzy", 9: "kilted"}


def ros_distro() -> str:
    """The ROS 2 distribution written as metadata.yaml's ``ros_distro``.

    ROS_DISTRO when set (every ROS 2 setup script sets it); else the distribution of the installed rclpy
    (the ``ros-rclpy`` wheel or a ROS install's ``rclpy``, by its major version: ``RCLPY_DISTROS``); else
    that of the message definitions the bag embeds (``messages.BASE_STORE``: kilted).
    """
    name = os.environ.get("ROS_DISTRO", "").strip()
    if name:
        return name
    for dist in ("ros-rclpy", "rclpy"):
        try:
            major = int(version(dist).split(".")[0])
        except (PackageNotFoundError, ValueError):
            continue
        return RCLPY_DISTROS.get(major, "rolling" if major > max(RCLPY_DISTROS) else f"rclpy-{major}")
    return BASE_STORE.name.lower().removeprefix("ros2_")


def set_ros_distro(yaml_text: str) -> str:
    """`yaml_text` (rosbags' metadata YAML, which says ``ros_distro: rosbags``) naming ``ros_distro()`` instead."""
    name = ros_distro()
    value = name if re.fullmatch(r"[A-Za-z][A-Za-z0-9_.-]*", name) else json.dumps(name)
    return re.sub(r"^(\s*ros_distro:).*$", lambda match: f"{match.group(1)} {value}", yaml_text, flags=re.M)
