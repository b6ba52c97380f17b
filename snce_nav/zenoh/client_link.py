"""The remote evaluator's side of the link, apart from its loop (``snce_nav.zenoh.remote``): opening the
session and waiting for a serve, the serve's figures, and the client as rmw_zenoh sees it.

``ClientIdentity``: the evaluator is a ROS 2 node on Zenoh as rmw_zenoh declares one: a liveliness token for
the node (``wire.EVALUATOR_NODE``) and for each endpoint (per lane: subscriptions to crowd/state and
episode/status, a client of crowd/reset, a publisher of cmd_vel in placement b), with the QoS every serve
advertises (``wire.LANE_QOS``); each endpoint's gid is rmw_zenoh's (``dialect.entity_gid`` of its token) and
every reset query carries the attachment a stock rmw_zenoh service server requires.

``SampleCheck``: what the client accepts on a lane's crowd/state and episode/status: a sample with rmw_zenoh's
attachment, from a gid that is one of the serve's publisher tokens of that topic (``ownership.Graph``), in
sequence. Anything else is dropped and counted; a sample that claims the serve's gid out of sequence (a replay
or a forgery that got in first) marks the run as contaminated.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, Sequence

import zenoh

from snce_nav.ros import names
from snce_nav.sim.config import seed_runs
from snce_nav.zenoh import dialect as dl
from snce_nav.zenoh.endpoints import Dropped
from snce_nav.zenoh.errors import MalformedPayloadError, SessionError
from snce_nav.zenoh.ownership import Graph
from snce_nav.zenoh.session import configured_endpoints, open_session, session_config
from snce_nav.zenoh.wire import (EVALUATOR_NODE, LANE_QOS, RESET_TYPE, STATE_TYPE, STATUS_TYPE, TWIST_TYPE,
                                 ready_key)


def seed_ranges(seeds: Sequence[int], most: int = 8) -> str:
    """Seeds as runs ("1012-1480, 1482-1499"), at most ``most`` runs and then how many more: one short line
    however many seeds an error names."""
    runs = seed_runs(seeds)
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:most])
    return text + (f" and {len(runs) - most} more runs" if len(runs) > most else "")


def far_side_figures(session: zenoh.Session, domain_id: int, timeout: float) -> dict:
    """The serve's own figures, from its stats queryable (empty when it does not answer)."""
    for reply in session.get(ready_key(domain_id), timeout=timeout):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return {}
    return {}


def wait_until_serving(session: zenoh.Session, domain_id: int, timeout: float, endpoint: str,
                       alive: Callable[[], str | None] = lambda: None) -> None:
    """Until the far side's stats queryable answers (declared last, once every lane is served)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.get(ready_key(domain_id), timeout=1.0)):
            return
        problem = alive()
        if problem:
            raise SessionError(problem)
        time.sleep(0.05)
    raise SessionError(f"{endpoint}: no snce-nav serve (lanes or bridge) answered within {timeout:g}s")


def file_endpoints(config_file: Path | None) -> list[str]:
    """The connect endpoints of a Zenoh client config file (none without a file)."""
    if config_file is None:
        return []
    return configured_endpoints(session_config(mode="client", config_file=config_file), "connect/endpoints")


def open_client(endpoint: str | None, timeout: float, config_file: Path | None = None,
                alive: Callable[[], str | None] = lambda: None) -> zenoh.Session:
    """A client session to ``endpoint`` (None: the config file's connect endpoints), retried until ``timeout``
    (a serve may still be starting)."""
    deadline = time.monotonic() + timeout
    connect = [endpoint] if endpoint is not None else []
    while True:
        try:
            return open_session(session_config(mode="client", connect=connect, config_file=config_file),
                                timeout_s=min(2.0, timeout))
        except SessionError:
            problem = alive()
            if problem:
                raise SessionError(problem) from None
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


class ClientIdentity:
    """The evaluator's node and endpoint tokens on ``session`` (see the module docstring)."""

    def __init__(self, session: zenoh.Session, domain_id: int, namespaces: list[str], publishes: bool) -> None:
        self.zid = str(session.zid())
        node = {"domain_id": int(domain_id), "zid": self.zid, "node_id": 0, "node_name": EVALUATOR_NODE,
                "namespace": "/"}
        keys = [dl.node_token(**node)]
        self.reset_gid: list[bytes] = []
        self.cmd_gid: list[bytes] = []
        entity = 0
        for ns in namespaces:
            def token(make, name: str, ros_type: str) -> str:
                nonlocal entity
                entity += 1
                keys.append(make(**node, entity_id=entity, name=dl.fully_qualified_name(name, ns),
                                 ros_type=ros_type, qos=LANE_QOS[name]))
                return keys[-1]
            token(dl.subscription_token, names.CROWD_STATE, STATE_TYPE)
            token(dl.subscription_token, names.EPISODE_STATUS, STATUS_TYPE)
            self.reset_gid.append(dl.entity_gid(token(dl.client_token, names.RESET_SERVICE, RESET_TYPE)))
            if publishes:
                self.cmd_gid.append(dl.entity_gid(token(dl.publisher_token, names.CMD_VEL, TWIST_TYPE)))
        self.keys = keys
        self.tokens = [session.liveliness().declare_token(key) for key in keys]
        self.sequence = 0

    def query_attachment(self, lane: int) -> bytes:
        """The attachment of a reset query on ``lane``: the next sequence number, now, the client's gid."""
        self.sequence += 1
        return dl.Attachment(self.sequence, time.time_ns(), self.reset_gid[lane]).encode()

    def undeclare(self) -> None:
        for token in self.tokens:
            token.undeclare()
        self.tokens = []


class SampleCheck:
    """Which crowd/state and episode/status samples come from the serve (see the module docstring)."""

    def __init__(self, session: zenoh.Session, domain_id: int, verify: bool) -> None:
        self.session, self.domain_id, self.verify = session, int(domain_id), verify
        self.graph = Graph()
        self.foreign = Dropped()  # well-formed samples from nobody the serve's tokens name
        self.out_of_sequence = Dropped()  # samples with a serve publisher's gid that break its sequence
        self._sequence: dict[bytes, int] = {}
        self._refreshed = -float("inf")
        if verify:
            self.refresh()

    def refresh(self) -> None:
        """Read every token now (a serve that just started may publish before its tokens reach the
        subscriber's callback)."""
        self._refreshed = time.monotonic()
        for reply in self.session.liveliness().get(f"{dl.ADMIN_SPACE}/{self.domain_id}/**", timeout=2.0):
            if reply.ok is not None:
                self.graph.put(str(reply.ok.key_expr))

    def accept(self, key: str, fq_name: str, attachment: bytes | None) -> bool:
        """Whether a sample on ``key`` (topic ``fq_name``) with ``attachment`` may be used; raises
        ``MalformedPayloadError`` for a missing or malformed attachment."""
        if not self.verify:
            return True
        gid = dl.required_attachment(attachment)
        if gid.source_gid not in self.graph.publishers(fq_name):
            if time.monotonic() - self._refreshed > 0.5:
                self.refresh()
            if gid.source_gid not in self.graph.publishers(fq_name):
                self.foreign.add(key, MalformedPayloadError(f"gid {gid.source_gid.hex()} is no publisher of "
                                                            f"{fq_name} in the graph"))
                return False
        last = self._sequence.get(gid.source_gid)
        if last is not None and gid.sequence_number != last + 1:
            self.out_of_sequence.add(key, MalformedPayloadError(
                f"sequence number {gid.sequence_number} after {last} from the serve's gid {gid.source_gid.hex()}"))
            self._sequence[gid.source_gid] = max(last, gid.sequence_number)
            return False
        self._sequence[gid.source_gid] = gid.sequence_number
        return True
