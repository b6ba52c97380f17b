"""recorder_node: live crowd episodes -> one rosbag2 bag (MCAP), through the fast collector's BagWriter.

It subscribes crowd/state and episode/status (reliable, deep KEEP_LAST queues), rebuilds every finished
episode (``snce_nav.ros.episodes``: the executed command of each step is read off the next state) and
appends it with ``snce_nav.data.BagWriter``, so a recorded bag has exactly the layout of
``snce-nav collect``'s and trains the same way. Each episode is its own MCAP chunk, flushed when written.

Shutdown: SIGINT and SIGTERM close the bag (MCAP summary + metadata.yaml). After SIGKILL the directory
holds the MCAP file without its summary and no metadata.yaml; every episode written before the kill is a
complete chunk, and ``snce_nav.data.read_bag(path, allow_partial=True)`` reads them (docs/ros.md).
Episodes still incomplete at shutdown are not written (they are counted in the log).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from rclpy.node import Node
from snce_nav_msgs.msg import CrowdState, EpisodeStatus

from snce_nav.data.writer import BagWriter
from snce_nav.ros import cdr, names, qos
from snce_nav.ros.episodes import EpisodeAssembler
from snce_nav.ros.errors import EpisodeAssemblyError, MalformedMessageError
from snce_nav.ros.params import RECORDER_NODE_DEFAULTS, check_unknown, declare_parameters, declare_sim_config
from snce_nav.ros.spin import node_main


class RecorderNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("recorder_node", **kwargs)
        self.config = declare_sim_config(self)
        p = declare_parameters(self, RECORDER_NODE_DEFAULTS)
        self.p = p
        check_unknown(self)  # a typo is one line and exit 2, before the bag is created
        bag = p["bag"] or time.strftime("bags/crowd_%Y%m%d_%H%M%S")
        self.bag = Path(bag)
        self.bag.parent.mkdir(parents=True, exist_ok=True)
        metadata = {"generator": "recorder_node", "policy": p["policy"] or None,
                    "topics": {"state": p["state_topic"], "status": p["status_topic"]},
                    "sim_config": self.config.to_dict()}
        self.writer = BagWriter(self.bag, metadata, kinematics=self.config.kinematics.value)
        self.writer.open()
        self.assembler = EpisodeAssembler(self.config)
        self.received = {"state": 0, "status": 0}
        self.rejected = 0
        depth = qos.reliable(p["qos_depth"])
        state_sub = self.create_subscription(CrowdState, p["state_topic"], self.on_state, depth, raw=True)
        self.create_subscription(EpisodeStatus, p["status_topic"], self.on_status, depth)
        self.hot_subscriptions = [state_sub] + [s for s in self.subscriptions if s.topic_name == names.CLOCK]
        self.get_logger().info(f"recording {p['state_topic']} and {p['status_topic']} to {self.bag}")

    def _write(self, records) -> None:
        for record in records:
            self.writer.write_record(record)

    def on_state(self, data: bytes) -> None:
        self.received["state"] += 1
        try:
            self._write(self.assembler.add_state(cdr.decode_crowd_state(data)))
        except (MalformedMessageError, EpisodeAssemblyError) as err:
            self.rejected += 1
            self.get_logger().warning(f"{self.p['state_topic']}: {err}", throttle_duration_sec=1.0)

    def on_status(self, msg: EpisodeStatus) -> None:
        self.received["status"] += 1
        try:
            self._write(self.assembler.add_status(msg))
        except EpisodeAssemblyError as err:
            self.rejected += 1
            self.get_logger().warning(f"{self.p['status_topic']}: {err}", throttle_duration_sec=1.0)

    def figures(self) -> dict:
        return {"bag": str(self.bag), "episodes_written": len(self.writer.episode_seeds),
                "received": dict(self.received), "incomplete": self.assembler.dropped + len(self.assembler.pending),
                "rejected": self.rejected, "duplicates": self.assembler.duplicates}

    def close(self) -> None:
        self.assembler.flush()
        self.writer.close()
        self.get_logger().info("closed " + json.dumps(self.figures()))
        for problem in self.assembler.problems[-5:]:
            self.get_logger().info(f"not written: {problem}")


main = node_main(RecorderNode)


if __name__ == "__main__":
    main()
