"""zenoh_bridge: the graph's topics and reset service between DDS and Zenoh, raw CDR bytes both ways.

DDS -> Zenoh: crowd/state, episode/status, odom and crowd/markers (and cmd_vel with ``cmd_vel_source: dds``).
Zenoh -> DDS: cmd_vel (default ``cmd_vel_source: zenoh``, so a remote policy drives the simulator). The reset
service crowd/reset is a Zenoh queryable whose queries become calls of the DDS service. For each namespace in
``namespaces`` (comma-separated; empty: the node's own) the same set is bridged under that namespace.

Keys and discovery follow ``dialect`` (``snce_nav.zenoh.dialect``): ``rmw_zenoh`` (default) puts samples on
``<domain_id>/<name>/<DDS type>/<RIHS01 hash>`` with rmw_zenoh's attachment and declares a liveliness token for
this node and for every bridged endpoint, so a ROS 2 machine with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp``
connected to the bridge lists, echoes and publishes the topics; ``ros2dds`` uses zenoh-bridge-ros2dds's keys.
``domain_id`` is the domain of the Zenoh keys, independent of the DDS domain the node runs on.

The session (``snce_nav.zenoh.session``): ``zenoh_mode`` router by default, so the robot side needs no Zenoh
daemon; ``listen`` defaults to tcp/127.0.0.1:7447 and a listen endpoint beyond loopback is refused unless
``allow_remote``; ``connect``; ``zenoh_config`` (a JSON5 base: what is set explicitly overrides it, and without
``zenoh_mode``/``listen`` parameters the file's mode and endpoints apply); ``user``/``password``
(what this session presents), ``credentials_file`` (the user:password lines it accepts) and ``tls_root_ca``,
``tls_cert``, ``tls_key`` (mutual TLS).

Tokens: the bridge's own node, and for each namespace a node ``sim_node`` whose endpoints are the bridged
ones (the cmd_vel publisher of ``cmd_vel_source: dds`` belongs to ``policy_node``), with the node names and
QoS that ``serve --sim batched`` advertises too (``snce_nav.zenoh.wire.LANE_NODE``, ``LANE_QOS``); every gid
is rmw_zenoh's, the hash of its token.

Ownership (``snce_nav.zenoh.ownership``), as the batched serve: the first client that resets a namespace's
simulator owns it; another client's reset gets an error reply naming the owner, and only the owner's cmd_vel
reaches DDS (the others are counted as foreign). A namespace nobody reset takes any well-formed command. An
owner whose session's tokens are gone, or silent for ``owner_timeout`` seconds, frees it. As rmw_zenoh, a
cmd_vel sample or reset query without its 33-byte attachment is dropped (the query gets an error reply) in the
rmw_zenoh dialect.

Hot path: the DDS subscriptions are raw and served by ``FastSpinner``; each message's bytes go out with one
Zenoh put. Zenoh samples arrive on Zenoh's threads and are published there with the rclpy publisher, as bytes.
Payloads from Zenoh that do not decode as the topic's type (or carry a malformed attachment) are dropped and
counted; the counts are logged (at most every ``stats_period`` s) and served as JSON on the queryable
``dialect.bridge_stats_key(domain_id)``, declared last: once it answers, every bridged endpoint is set up.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import zenoh
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from snce_nav_msgs.msg import CrowdState, EpisodeStatus
from snce_nav_msgs.srv import ResetEpisode
from visualization_msgs.msg import MarkerArray

from snce_nav.ros import cdr, names, qos
from snce_nav.ros.errors import MalformedMessageError, ParameterError
from snce_nav.ros.params import check_unknown, declare_parameters, node_overrides
from snce_nav.ros.spin import node_main
from snce_nav.zenoh import dialect as zd
from snce_nav.zenoh.errors import MalformedPayloadError
from snce_nav.zenoh.forwarding import Counters, ZenohOut
from snce_nav.zenoh.ownership import Graph, Ownership
from snce_nav.zenoh.wire import COMMAND_NODE, LANE_NODE, LANE_QOS, decode_twist, decode_twist_stamped
from snce_nav.zenoh.session import (TlsFiles, configured_endpoints, exposure_warning, open_session, session_config,
                                   unprotected_endpoints)

NODE_NAME = "zenoh_bridge"
ZENOH_BRIDGE_DEFAULTS: dict[str, object] = {
    "dialect": zd.Dialect.RMW_ZENOH.value,  # rmw_zenoh | ros2dds
    "zenoh_mode": "router",  # router | peer | client
    "listen": "tcp/127.0.0.1:7447",  # comma-separated Zenoh endpoints ("" with zenoh_mode client)
    "connect": "",  # comma-separated Zenoh endpoints
    "allow_remote": False,  # allow listen endpoints beyond loopback
    "namespaces": "",  # comma-separated namespaces to bridge ("" = this node's namespace)
    "domain_id": 0,  # domain of the rmw_zenoh keys and tokens (not the DDS domain)
    "zenoh_config": "",  # JSON5 Zenoh config file: the base (zenoh_mode and listen from it unless set)
    "user": "",  # usrpwd credentials this session presents
    "password": "",
    "credentials_file": "",  # user:password lines this session accepts
    "tls_root_ca": "",  # mutual TLS: CA, this side's certificate and key (PEM)
    "tls_cert": "",
    "tls_key": "",
    "cmd_vel_source": "zenoh",  # zenoh: remote commands drive the DDS side | dds: DDS commands go out on Zenoh
    "enable_stamped_cmd_vel": False,  # cmd_vel is geometry_msgs/TwistStamped
    "express": False,  # true: each Zenoh put is written from the spinning thread at once; false: Zenoh's
    # transmit thread writes it (batching); measured lower CPU and no worse latency on loopback
    "open_timeout": 10.0,  # s to open the Zenoh session (and reach a connect endpoint)
    "service_timeout": 5.0,  # s a reset query waits for the DDS service
    "stats_period": 5.0,  # s between log lines about dropped payloads (only when the count grew)
    "owner_timeout": 30.0,  # s without a reset or command from a namespace's owner before it is free again
}
MAX_DOMAIN_ID = 232  # rmw's largest ROS domain id
CHOICES = {"dialect": tuple(d.value for d in zd.Dialect), "zenoh_mode": ("router", "peer", "client"),
           "cmd_vel_source": ("zenoh", "dds")}
DDS_TO_ZENOH = {names.CROWD_STATE: CrowdState, names.EPISODE_STATUS: EpisodeStatus, names.ODOM: Odometry,
                names.MARKERS: MarkerArray}


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


class ZenohBridge(Node):
    node_name = NODE_NAME

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        p = declare_parameters(self, ZENOH_BRIDGE_DEFAULTS)
        check_unknown(self)
        for name, choices in CHOICES.items():
            if p[name] not in choices:
                raise ParameterError(f"parameter '{name}': {p[name]!r} must be one of {', '.join(choices)}")
        for name in ("open_timeout", "service_timeout", "stats_period", "owner_timeout"):
            if p[name] <= 0:
                raise ParameterError(f"parameter '{name}': {p[name]!r} must be > 0")
        if not 0 <= p["domain_id"] <= MAX_DOMAIN_ID:
            raise ParameterError(f"parameter 'domain_id': {p['domain_id']!r} must be in 0..{MAX_DOMAIN_ID}")
        self.p = p
        self.dialect = zd.Dialect(p["dialect"])
        self.domain_id = int(p["domain_id"])
        self.counters = Counters()
        stamped = p["enable_stamped_cmd_vel"]
        self.cmd_type = TwistStamped if stamped else Twist
        self.check_cmd = decode_twist_stamped if stamped else decode_twist  # exactly what a cmd_vel payload must be
        self.cmd_ros_type = "geometry_msgs/msg/TwistStamped" if stamped else zd.TOPIC_TYPES[names.CMD_VEL]
        namespaces = _split(p["namespaces"]) or [self.get_namespace()]
        self.graph = Graph()
        self.owners = Ownership(len(namespaces), self.graph, float(p["owner_timeout"]))
        self.nodes: dict[tuple[str, str], int] = {}  # (node name, namespace) -> node id of its token
        for ns in namespaces:  # every name checked before anything is opened
            for name in (*zd.TOPIC_TYPES, *zd.SERVICE_TYPES):
                zd.fully_qualified_name(name, ns)
        config = self._config(p)
        mode = json.loads(config.get_json("mode"))
        listen, connect = (", ".join(configured_endpoints(config, f"{key}/endpoints")) or "none"
                           for key in ("listen", "connect"))
        self.tokens: list = []
        self.entity_id = 0
        self.hot_subscriptions: list = []  # served by FastSpinner: every DDS -> Zenoh subscription
        self.hot_services: list = []  # none: the parameter services are served in FastSpinner's slow turns
        self.zenoh_subscribers: list = []
        self.queryables: list[tuple] = []
        self.closing = threading.Event()
        open_to_all = unprotected_endpoints(config, mode)
        if open_to_all:
            drive = ", publish cmd_vel to the simulator" if p["cmd_vel_source"] == "zenoh" else ""
            self.get_logger().warning(exposure_warning(open_to_all, (
                f"read {', '.join(DDS_TO_ZENOH)} of {', '.join(namespaces)}{drive}, call crowd/reset, "
                "and put, get or subscribe any other key through this Zenoh session")))
        self.session = open_session(config, p["open_timeout"])
        try:
            self.zid = str(self.session.zid())
            self._token(zd.node_token(domain_id=self.domain_id, zid=self.zid, node_id=0, node_name=NODE_NAME,
                                      namespace=self.get_namespace()))
            for lane, ns in enumerate(namespaces):
                self._bridge_namespace(lane, ns)
            self.liveliness = self.session.liveliness().declare_subscriber(
                f"{zd.ADMIN_SPACE}/{self.domain_id}/**", self._on_token, history=True)
        except BaseException:  # closing ends the reset workers' channel loops, which would break the exit
            self.closing.set()
            self.session.close()
            raise
        self.reported_drops = 0
        self.create_timer(p["stats_period"], self._log_drops, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0, self._expire_owners, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"{self.dialect.value} bridge, zenoh {mode} {self.zid} (listen {listen}, connect {connect}), "
            f"{len(self.hot_subscriptions)} topics to Zenoh, "
            f"{len(self.zenoh_subscribers)} from Zenoh, {len(self.queryables)} services")
        # last: a client that gets an answer here knows the bridge is set up
        self.stats_queryable = self.session.declare_queryable(zd.bridge_stats_key(self.domain_id), self._on_stats,
                                                            complete=True)

    # ------------------------------------------------------------------------ set-up
    def _config(self, p: dict) -> zenoh.Config:
        tls_files = (p["tls_root_ca"], p["tls_cert"], p["tls_key"])
        if any(tls_files) and not all(tls_files):
            raise ParameterError("parameters 'tls_root_ca', 'tls_cert', 'tls_key': set all three or none")
        # with a JSON5 file, the mode and listen endpoints are the file's unless the parameters were set
        given = set(node_overrides(self).values) if p["zenoh_config"] else set(ZENOH_BRIDGE_DEFAULTS)
        mode = p["zenoh_mode"] if "zenoh_mode" in given else None
        listen = _split(p["listen"]) if "listen" in given and p["zenoh_mode"] != "client" else None
        return session_config(
            mode=mode, listen=listen,
            connect=_split(p["connect"]), config_file=Path(p["zenoh_config"]) if p["zenoh_config"] else None,
            user=p["user"] or None, password=p["password"] or None,
            credentials_file=Path(p["credentials_file"]) if p["credentials_file"] else None,
            tls=TlsFiles(*map(Path, tls_files)) if all(tls_files) else None, allow_remote=p["allow_remote"])

    def _token(self, key: str) -> str:
        if self.dialect is zd.Dialect.RMW_ZENOH:
            self.tokens.append(self.session.liveliness().declare_token(key))
        return key

    def _endpoint(self, kind: str, fq_name: str, ros_type: str, name: str, ns: str, node: str = LANE_NODE) -> bytes:
        """Declare the liveliness token of one bridged endpoint (relative ``name`` in namespace ``ns``, of node
        ``node`` there, with ``LANE_QOS``); its gid for the attachments."""
        if (node, ns) not in self.nodes:
            self.nodes[(node, ns)] = node_id = len(self.nodes) + 1
            self._token(zd.node_token(domain_id=self.domain_id, zid=self.zid, node_id=node_id, node_name=node,
                                      namespace=ns or "/"))
        self.entity_id += 1
        builder = {"MP": zd.publisher_token, "MS": zd.subscription_token, "SS": zd.service_token}[kind]
        key = builder(domain_id=self.domain_id, zid=self.zid, node_id=self.nodes[(node, ns)],
                      entity_id=self.entity_id, node_name=node, name=fq_name, ros_type=ros_type,
                      namespace=ns or "/", qos=LANE_QOS[name])
        return zd.entity_gid(self._token(key))

    def _key(self, fq_name: str, ros_type: str) -> str:
        return zd.topic_key(self.dialect, fq_name, ros_type, domain_id=self.domain_id)

    def _bridge_namespace(self, lane: int, ns: str) -> None:
        out_topics = dict(DDS_TO_ZENOH)
        if self.p["cmd_vel_source"] == "dds":
            out_topics[names.CMD_VEL] = self.cmd_type
        for name, msg_type in out_topics.items():
            fq = zd.fully_qualified_name(name, ns)
            ros_type = self.cmd_ros_type if name == names.CMD_VEL else zd.TOPIC_TYPES[name]
            depth = qos.STATUS_DEPTH if name == names.EPISODE_STATUS else qos.COMMAND_DEPTH
            gid = self._endpoint("MP", fq, ros_type, name, ns, COMMAND_NODE if name == names.CMD_VEL else LANE_NODE)
            out = ZenohOut(self.session, self._key(fq, ros_type), gid, fq, self.counters, self.p["express"])
            self.hot_subscriptions.append(self.create_subscription(msg_type, fq, out, qos.reliable(depth), raw=True))
        if self.p["cmd_vel_source"] == "zenoh":
            fq = zd.fully_qualified_name(names.CMD_VEL, ns)
            self._endpoint("MS", fq, self.cmd_ros_type, names.CMD_VEL, ns)
            publisher = self.create_publisher(self.cmd_type, fq, qos.reliable(qos.COMMAND_DEPTH))
            self.counters.forwarded[fq] = 0
            self.zenoh_subscribers.append(self.session.declare_subscriber(
                self._key(fq, self.cmd_ros_type),
                lambda sample, fq=fq, pub=publisher: self._to_dds(sample, fq, pub, lane)))
        for name, srv_type in zd.SERVICE_TYPES.items():
            fq = zd.fully_qualified_name(name, ns)
            self._endpoint("SS", fq, srv_type, name, ns)
            client = self.create_client(ResetEpisode, fq)
            key = zd.service_key(self.dialect, fq, srv_type, domain_id=self.domain_id)
            queryable = self.session.declare_queryable(key, zenoh.handlers.FifoChannel(64), complete=True)
            worker = threading.Thread(target=self._serve_queries, args=(queryable, key, client, fq, lane),
                                      name=f"reset {fq}", daemon=True)
            self.queryables.append((queryable, worker))
            worker.start()

    # ------------------------------------------------------------------------ Zenoh -> DDS
    def _check_attachment(self, attachment: zenoh.ZBytes | None) -> zd.Attachment:
        """Required in the rmw_zenoh dialect (as rmw_zenoh); a ros2dds peer sends none (an anonymous gid)."""
        if attachment is None and self.dialect is zd.Dialect.ROS2DDS:
            return zd.Attachment(0, 0, bytes(zd.GID_SIZE))
        return zd.required_attachment(attachment.to_bytes() if attachment is not None else None)

    def _on_token(self, sample: zenoh.Sample) -> None:
        gone = self.graph.on_sample(sample)
        if gone is not None:
            if self.owners.release(gone):
                self.get_logger().info(f"the namespaces' owner {gone} left; they are free")

    def _expire_owners(self) -> None:
        if self.owners.expire():
            self.get_logger().info(f"the namespaces' owner sent nothing for {self.owners.timeout:g} s; they are free")

    def _to_dds(self, sample: zenoh.Sample, fq: str, publisher, lane: int) -> None:
        """Zenoh's thread: publish the sample's bytes on DDS, or drop and count what does not decode and what
        the namespace's owner did not send."""
        if self.closing.is_set():
            return
        data = sample.payload.to_bytes()
        try:
            attachment = self._check_attachment(sample.attachment)
            self.check_cmd(data)
        except (MalformedMessageError, MalformedPayloadError) as err:
            self.counters.drop(fq, str(err))
            return
        if not self.owners.accepts(lane, attachment.source_gid):
            return
        publisher.publish(data)
        with self.counters.lock:
            self.counters.forwarded[fq] += 1

    def _serve_queries(self, queryable, key: str, client, fq: str, lane: int) -> None:
        """One thread per reset service: each query becomes a call of the DDS service; the reply carries the
        response and rmw_zenoh's attachment (the request's sequence number and gid)."""
        for query in queryable:
            try:
                self._answer(query, key, client, fq, lane)
            except Exception as err:  # a query must never end the thread; the far side gets the reason
                self.counters.drop(fq, f"{type(err).__name__}: {err}")
                query.reply_err(f"{fq}: {err}".encode())
            finally:
                query.drop()

    def _answer(self, query: zenoh.Query, key: str, client, fq: str, lane: int) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            attachment = self._check_attachment(query.attachment)
            if len(payload) < 4 or payload[:2] != cdr.CDR_LE[:2]:
                raise MalformedPayloadError(f"not little-endian CDR (header {payload[:4].hex()})")
            request = deserialize_message(payload, ResetEpisode.Request)
        except Exception as err:  # rclpy's deserializer raises its own errors on bytes that do not decode
            self.counters.drop(fq, f"malformed ResetEpisode request: {err}")
            query.reply_err(f"{fq}: malformed ResetEpisode request ({err})".encode())
            return
        refusal = self.owners.claim(lane, attachment.source_gid)
        if refusal is not None:
            query.reply_err(f"{refusal} ({fq})".encode())
            return
        timeout = self.p["service_timeout"]
        if not client.wait_for_service(timeout_sec=timeout):
            query.reply_err(f"{fq}: the DDS service is not available (waited {timeout:g} s)".encode())
            return
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout) or future.result() is None:
            client.remove_pending_request(future)
            query.reply_err(f"{fq}: the DDS service did not answer within {timeout:g} s".encode())
            return
        reply = zd.Attachment(attachment.sequence_number, time.time_ns(), attachment.source_gid)
        query.reply(key, serialize_message(future.result()), attachment=reply.encode())
        with self.counters.lock:
            self.counters.forwarded[fq] = self.counters.forwarded.get(fq, 0) + 1

    # ------------------------------------------------------------------------ figures and shutdown
    def _on_stats(self, query: zenoh.Query) -> None:
        figures = json.loads(self.counters.as_json())
        figures["ownership"] = self.owners.figures()
        query.reply(zd.bridge_stats_key(self.domain_id), json.dumps(figures, sort_keys=True))

    def _log_drops(self) -> None:
        with self.counters.lock:
            total, last = sum(self.counters.dropped.values()), dict(self.counters.last_error)
        if total > self.reported_drops:
            self.reported_drops = total
            self.get_logger().warning(f"dropped {total} malformed payloads from Zenoh so far; last: "
                                   + "; ".join(f"{k}: {v}" for k, v in sorted(last.items())))

    def close(self) -> None:
        """Undeclare the Zenoh side first (no callback may touch a publisher being destroyed), then log."""
        self.closing.set()
        for sub in self.zenoh_subscribers:
            sub.undeclare()
        for queryable, _ in self.queryables:
            queryable.undeclare()
        for _, worker in self.queryables:
            worker.join(timeout=self.p["service_timeout"] + 1.0)
        self.stats_queryable.undeclare()
        self.liveliness.undeclare()
        for token in self.tokens:
            token.undeclare()
        self.session.close()
        self.get_logger().info(f"bridge figures: {self.counters.as_json()}")


main = node_main(ZenohBridge)


if __name__ == "__main__":
    main()
