"""Opening the Zenoh link safely: loopback by default, user/password, mutual TLS, all on 127.0.0.1.

Certificates are made here with the openssl command line (a CA, the router's and a client's certificate it
signs, and a second, unknown CA's client certificate). The failure mode observed and asserted for a refused
client: zenoh's handshake fails, so its session does not open (``open_session`` raises ``SessionError`` naming
the endpoint), and nothing it tried to send reaches the router.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from snce_nav.errors import SnceNavError
from snce_nav.zenoh.errors import SessionError
from snce_nav.zenoh.session import (TlsFiles, free_loopback_port, is_loopback, open_session, session_config)

OPEN_S = 1.5  # how long every client here tries to open (the accepted ones open in milliseconds)


def openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_ca(d: Path, name: str) -> None:
    openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2",
            "-subj", f"/CN={name}", "-keyout", f"{name}.key", "-out", f"{name}.pem",
            "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign", cwd=d)


def make_cert(d: Path, name: str, ca: str) -> TlsFiles:
    (d / f"{name}.ext").write_text("basicConstraints=CA:FALSE\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n")
    openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-subj", "/CN=localhost",
            "-keyout", f"{name}.key", "-out", f"{name}.csr", cwd=d)
    openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
            "-days", "2", "-extfile", f"{name}.ext", "-out", f"{name}.pem", cwd=d)
    return TlsFiles(root_ca=d / f"{ca}.pem", cert=d / f"{name}.pem", key=d / f"{name}.key")


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, TlsFiles]:
    d = tmp_path_factory.mktemp("pki")
    make_ca(d, "ca")
    make_ca(d, "rogue_ca")
    files = {"router": make_cert(d, "router", "ca"), "client": make_cert(d, "client", "ca")}
    rogue = make_cert(d, "rogue", "rogue_ca")
    files["rogue"] = TlsFiles(root_ca=d / "ca.pem", cert=rogue.cert, key=rogue.key)  # trusts the router, unknown to it
    files["distrustful"] = TlsFiles(root_ca=d / "rogue_ca.pem", cert=files["client"].cert, key=files["client"].key)
    return files


def received_by_router(router, client_config, key: str = "auth/probe") -> list[bytes]:
    """Open the client, put a sample until one arrives and return the distinct payloads the router's
    subscriber got (raises if refused)."""
    got: list[bytes] = []
    sub = router.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    try:
        client = open_session(client_config, OPEN_S)
        try:
            # put until one arrives: the router's subscription reaches the client's routing table after a
            # moment, later on a loaded machine
            deadline = time.monotonic() + 5.0
            while not got and time.monotonic() < deadline:
                client.put(key, b"hello")
                time.sleep(0.1)
        finally:
            client.close()
    finally:
        sub.undeclare()
    return sorted(set(got))


def refused(router, client_config) -> str:
    """Assert the client is refused: its session does not open and the router receives nothing."""
    got: list[bytes] = []
    sub = router.declare_subscriber("auth/**", lambda s: got.append(s.payload.to_bytes()))
    try:
        with pytest.raises(SessionError) as err:
            open_session(client_config, OPEN_S).put("auth/probe", b"should not arrive")
        time.sleep(0.3)
    finally:
        sub.undeclare()
    assert got == []
    assert "\n" not in str(err.value)
    return str(err.value)


def test_user_password(tmp_path):
    port = free_loopback_port()
    (tmp_path / "credentials.txt").write_text("alice:s3cret\nbob:hunter2\n")
    router = open_session(session_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"],
                                         credentials_file=tmp_path / "credentials.txt"), 5.0)
    endpoint = [f"tcp/127.0.0.1:{port}"]
    try:
        assert received_by_router(router, session_config(mode="client", connect=endpoint, user="alice",
                                                          password="s3cret")) == [b"hello"]
        message = refused(router, session_config(mode="client", connect=endpoint, user="alice", password="wrong"))
        assert f"tcp/127.0.0.1:{port}" in message
        refused(router, session_config(mode="client", connect=endpoint))  # no credentials at all
        refused(router, session_config(mode="client", connect=endpoint, user="mallory", password="s3cret"))
    finally:
        router.close()


def test_mutual_tls(pki):
    port = free_loopback_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = open_session(session_config(mode="router", listen=[endpoint], tls=pki["router"]), 5.0)
    try:
        assert received_by_router(router, session_config(mode="client", connect=[endpoint], tls=pki["client"])) \
            == [b"hello"]
        # no client certificate: the client trusts the router's CA but has nothing to show
        bare = session_config(mode="client", connect=[endpoint])
        bare.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(pki["client"].root_ca)))
        refused(router, bare)
        refused(router, session_config(mode="client", connect=[endpoint], tls=pki["rogue"]))  # unknown CA
        # a valid client certificate, but the client does not trust the router's CA: the client refuses
        refused(router, session_config(mode="client", connect=[endpoint], tls=pki["distrustful"]))
        refused(router, session_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))  # plain TCP to TLS
    finally:
        router.close()


def test_bridge_with_tls_and_password(tmp_path, pki):
    """The bridge node as the router: mutual TLS plus user/password from its parameters."""
    from snce_nav.ros.processes import NodeProcess, graph_environment, random_domain_id
    from snce_nav.zenoh import dialect as zd

    port = free_loopback_port()
    endpoint = f"tls/127.0.0.1:{port}"
    (tmp_path / "credentials.txt").write_text("robot:pa55\n")
    r = pki["router"]
    cmd = [sys.executable, "-m", "zenoh_bridge", "--ros-args", "-p", f"listen:={endpoint}",
           "-p", f"credentials_file:={tmp_path / 'credentials.txt'}", "-p", f"tls_root_ca:={r.root_ca}",
           "-p", f"tls_cert:={r.cert}", "-p", f"tls_key:={r.key}"]
    bridge = NodeProcess("bridge", cmd, graph_environment(random_domain_id()), tmp_path / "bridge.log")
    try:
        good = session_config(mode="client", connect=[endpoint], tls=pki["client"], user="robot", password="pa55")
        deadline = time.monotonic() + 40.0
        while True:
            try:
                session = open_session(good, 1.0)
                break
            except SessionError:
                assert bridge.alive() and time.monotonic() < deadline, bridge.log_text()
                time.sleep(0.2)
        try:  # the session opens as soon as the bridge listens; the stats queryable comes once it is set up
            replies: list = []
            while not replies:
                replies = [r.ok for r in session.get(zd.bridge_stats_key(0), timeout=1.0) if r.ok is not None]
                assert time.monotonic() < deadline, bridge.log_text()
            assert "forwarded" in json.loads(replies[0].payload.to_bytes())
        finally:
            session.close()
        with pytest.raises(SessionError):
            open_session(session_config(mode="client", connect=[endpoint], tls=pki["client"], user="robot",
                                        password="wrong"), OPEN_S)
        with pytest.raises(SessionError):
            open_session(session_config(mode="client", connect=[endpoint], tls=pki["rogue"], user="robot",
                                        password="pa55"), OPEN_S)
        assert bridge.alive(), bridge.log_text()
    finally:
        bridge.stop()


@pytest.mark.parametrize("params,line", [
    (["listen:=tcp/0.0.0.0:7447"], "Zenoh listen endpoint tcp/0.0.0.0:7447 is beyond loopback; pass allow_remote "
                                   "(and use TLS or user/password) to open the link off this host"),
    (["dialect:=dds"], "parameter 'dialect': 'dds' must be one of rmw_zenoh, ros2dds"),
    (["service_timeout:=0.0"], "parameter 'service_timeout': 0.0 must be > 0"),
    (["namespaces:=/lane0,/lane 1"], "not a topic or service name the dialects resolve: 'crowd/state' in namespace "
                                     "'/lane 1' (tokens of letters, digits and _, not starting with a digit)"),
])
def test_bridge_mistakes_are_one_line_and_exit_2(params, line):
    from snce_nav.ros.processes import graph_environment, random_domain_id

    cmd = [sys.executable, "-m", "zenoh_bridge", "--ros-args"]
    for param in params:
        cmd += ["-p", param]
    done = subprocess.run(cmd, env=graph_environment(random_domain_id()), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert [s for s in done.stderr.splitlines() if "[FATAL]" in s] == [f"[FATAL] [zenoh_bridge]: {line}"], done.stderr


# --- configuration -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("endpoint,local", [("tcp/127.0.0.1:7447", True), ("tcp/127.8.9.10:1", True),
                                            ("tcp/localhost:7447", True), ("tcp/[::1]:7447", True),
                                            ("tls/127.0.0.1:7447#iface=lo", True), ("tcp/0.0.0.0:7447", False),
                                            ("tcp/[::]:7447", False), ("udp/192.168.1.5:7447", False),
                                            ("tcp/robot.example.com:7447", False)])
def test_loopback_endpoints(endpoint, local):
    assert is_loopback(endpoint) is local
    if local:
        session_config(mode="router", listen=[endpoint])
    else:
        with pytest.raises(SessionError, match="beyond loopback"):
            session_config(mode="router", listen=[endpoint])
        session_config(mode="router", listen=[endpoint], allow_remote=True)


def test_defaults():
    config = session_config(mode="router")
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is True
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(session_config(mode="client", connect=["tcp/127.0.0.1:1"]).get_json("listen/endpoints")) == []


def test_json5_file_is_the_base_and_arguments_override(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{ // a comment, as JSON5 allows\n  mode: "peer",\n  listen: { endpoints: ["tcp/127.0.0.1:7555"] },\n'
                    '  transport: { link: { tx: { lease: 4321 } } },\n}\n')
    config = session_config(mode="peer", config_file=path)
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7555"]
    assert json.loads(config.get_json("transport/link/tx/lease")) == 4321
    config = session_config(mode="router", config_file=path, listen=["tcp/127.0.0.1:7666"], connect=["tcp/127.0.0.1:1"])
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7666"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    assert json.loads(config.get_json("mode")) == "router"
    path.write_text(path.read_text().replace('"peer"', '"client"').replace('["tcp/127.0.0.1:7555"]', "[]"))
    assert json.loads(session_config(mode=None, config_file=path).get_json("mode")) == "client"  # the file's
    assert json.loads(session_config(mode=None).get_json("mode")) == "peer"
    remote = tmp_path / "remote.json5"
    remote.write_text('{ listen: { endpoints: ["tcp/0.0.0.0:7447"] } }')
    with pytest.raises(SessionError, match="beyond loopback"):
        session_config(mode="router", config_file=remote)


@pytest.mark.parametrize("kwargs,match", [
    ({"mode": "broker"}, "Zenoh mode 'broker'"),
    ({"mode": "client", "listen": ["tcp/127.0.0.1:1"]}, "does not listen"),
    ({"user": "alice"}, "both a user and a password"),
    ({"config_file": Path("/nonexistent/zenoh.json5")}, "/nonexistent/zenoh.json5: Zenoh config file not found"),
    ({"credentials_file": Path("/nonexistent/creds")}, "/nonexistent/creds"),
    ({"tls": TlsFiles(Path("/nonexistent/ca.pem"), Path("a"), Path("b"))}, "/nonexistent/ca.pem: TLS root CA"),
    ({"mode": "router", "listen": ["127.0.0.1:7447"]}, "expected PROTOCOL/HOST:PORT"),
    ({"mode": "router", "listen": ["tcp/127.0.0.1"]}, "expected PROTOCOL/HOST:PORT"),
])
def test_configuration_mistakes_are_one_line(kwargs, match):
    with pytest.raises(SnceNavError, match=match) as err:
        session_config(**kwargs)
    assert "\n" not in str(err.value)


def test_invalid_json5_file(tmp_path):
    path = tmp_path / "broken.json5"
    path.write_text("{ mode: ")
    with pytest.raises(SessionError, match="broken.json5: not a valid Zenoh JSON5 config"):
        session_config(config_file=path)


def test_nothing_listening_is_a_clear_error():
    port = free_loopback_port()
    started = time.monotonic()
    with pytest.raises(SessionError, match=f"tcp/127.0.0.1:{port}.*could not open"):
        open_session(session_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]), 1.0)
    assert time.monotonic() - started < 10.0  # it gave up on its deadline instead of hanging
