"""Every decoder of the Zenoh link takes exactly one message of its type, and every sample needs rmw_zenoh's
33-byte attachment: a CrowdState put on cmd_vel, a Twist with bytes appended or cut, a string without its
NUL, a Twist with no attachment or a 5-byte one, a Twist from a session that does not own the lanes are all
dropped and counted, and an evaluation under that fire gives the in-process results. The oracle for the
sizes is rclpy's serializer."""
from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from snce_nav.ros.cdr import CrowdStateData, encode_crowd_state, encode_twist
from snce_nav.ros.episodes import StatusData
from snce_nav.ros.errors import MalformedMessageError
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.episode import Outcome
from snce_nav.zenoh import dialect as zd
from snce_nav.zenoh import wire
from snce_nav.zenoh.remote import evaluate_zenoh
from snce_nav.zenoh.serve_process import ServeProcess
from snce_nav.zenoh.session import open_session, session_config
from test_zenoh_remote_eval import assert_equal_to_inprocess

CONFIG = SimConfig()


def crowd_state(humans: int = 5) -> bytes:
    return encode_crowd_state(CrowdStateData(
        stamp_ns=1, frame_id="map", episode_id=0, step=0, seed=1000, robot_id=0, robot=np.zeros(12),
        human_ids=np.arange(humans, dtype=np.int32), humans=np.zeros((humans, 12))))


def status() -> bytes:
    return wire.encode_episode_status(StatusData(episode_id=1, seed=1000, phase="test", outcome=Outcome.SUCCESS,
                                                 time=1.0, discounted_return=0.5, min_separation=0.1, steps=4), 10)


def test_sizes_equal_rclpys_serializer():
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import Twist
    from rclpy.serialization import serialize_message

    assert len(serialize_message(Twist())) == wire.TWIST_SIZE == len(encode_twist(0, 0, 0)) == 52
    wire.decode_twist(serialize_message(Twist()))


@pytest.mark.parametrize("what, data", [
    ("Twist", crowd_state()), ("Twist", encode_twist(1, 0, 0) + b"\0" * 8), ("Twist", encode_twist(1, 0, 0)[:-8]),
    ("Twist", status()),
    ("CrowdState", crowd_state() + b"\0" * 8), ("CrowdState", crowd_state()[:-8]), ("CrowdState", encode_twist(0, 0, 0)),
    ("EpisodeStatus", status() + b"\0" * 4), ("EpisodeStatus", status()[:-4]), ("EpisodeStatus", crowd_state()),
    ("ResetEpisode request", wire.encode_reset_request("test", 3) + b"\0" * 8),
    ("ResetEpisode response", wire.encode_reset_response(wire.ResetResponse(True, "", 1, 3)) + b"\0" * 8),
])
def test_a_payload_of_another_size_or_type_does_not_decode(what, data):
    decoder = {"Twist": wire.decode_twist, "CrowdState": wire.decode_crowd_state,
               "EpisodeStatus": wire.decode_episode_status, "ResetEpisode request": wire.decode_reset_request,
               "ResetEpisode response": wire.decode_reset_response}[what]
    with pytest.raises(MalformedMessageError):
        decoder(data)


def test_strings_and_booleans_are_checked():
    request = bytearray(wire.encode_reset_request("test", 3))
    request[8 + 4] = ord("x")  # the phase's NUL
    with pytest.raises(MalformedMessageError, match="NUL"):
        wire.decode_reset_request(bytes(request))
    response = bytearray(wire.encode_reset_response(wire.ResetResponse(True, "", 1, 3)))
    response[4] = 7
    with pytest.raises(MalformedMessageError, match="boolean"):
        wire.decode_reset_response(bytes(response))
    assert wire.decode_crowd_state(crowd_state()).humans.shape == (5, 12)
    assert wire.decode_episode_status(status()).steps == 4


def test_hostile_commands_on_the_batched_serve_change_nothing_and_are_counted():
    """While the client evaluates (placement b), another session puts on both lanes' cmd_vel: a
    CrowdState-sized payload with a valid attachment, valid Twists with no attachment or a 5-byte one, and
    valid Twists with a valid attachment from its own gid. None steps a lane."""
    seeds = phase_seeds("test", 12)
    serve = ServeProcess.start(CONFIG, lanes=2, sim="batched")
    stop = threading.Event()

    def hostile() -> None:
        session = open_session(session_config(mode="client", connect=[serve.endpoint]), 10.0)
        try:
            keys = [wire.LaneKeys.make("rmw_zenoh", wire.lane_namespace(k, 2)).cmd_vel for k in range(2)]
            gid, seq = os.urandom(16), 0
            while not stop.is_set():
                for key in keys:
                    seq += 1
                    good = zd.Attachment(seq, time.time_ns(), gid).encode()
                    session.put(key, crowd_state(), attachment=good)
                    session.put(key, encode_twist(0.01, 0.0, 0.0))
                    session.put(key, encode_twist(0.01, 0.0, 0.0), attachment=b"short")
                    session.put(key, encode_twist(0.01, 0.0, 0.0), attachment=good)
                time.sleep(0.005)
        finally:
            session.close()

    thread = threading.Thread(target=hostile, daemon=True)
    thread.start()
    try:
        records, stats = evaluate_zenoh("orca", CONFIG, seeds, connect=serve.endpoint, lanes=2, remote_policy=True)
    finally:
        stop.set()
        thread.join(10)
        serve.stop()
    assert_equal_to_inprocess(records, "orca", seeds)
    far = stats.to_dict()["far_side"]
    dropped = far["dropped"]
    assert dropped["total"] > 0 and any("cmd_vel" in k for k in dropped["per_key"])
    assert sum(lane["foreign_commands"] for lane in far["ownership"]["per_lane"]) > 0
    assert stats.contaminated == []
