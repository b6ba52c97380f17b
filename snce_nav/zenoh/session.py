"""Zenoh session configuration for the bridge and its clients, safe by default.

``session_config`` builds a ``zenoh.Config`` from an optional JSON5 file (the base) and keyword arguments (which
override it): the mode (``router`` lets the bridge be the robot's Zenoh router, ``peer``, or ``client``), listen
and connect endpoints, user/password authentication and TLS with mutual authentication. Multicast scouting is
off (discovery goes through the endpoints named, as rmw_zenoh's router-based setup does) and a session never
listens beyond loopback unless ``allow_remote=True`` says so. ``open_session`` opens it with a deadline and
turns every failure into one line naming the endpoints.
"""
from __future__ import annotations

import ipaddress
import json
import re
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from snce_nav.zenoh.errors import SessionError

MODES = ("router", "peer", "client")
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)


@dataclass(frozen=True)
class TlsFiles:
    """PEM files for TLS with mutual authentication: the CA that signs both sides, this side's certificate and
    its private key. The same three serve a listening and a connecting session."""

    root_ca: Path
    cert: Path
    key: Path


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for a listen endpoint of a test or a local serve)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint ``proto/host:port[?...][#...]`` (brackets of an IPv6 address removed)."""
    if "/" not in endpoint:
        raise SessionError(f"Zenoh endpoint {endpoint!r}: expected PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    address = endpoint.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise SessionError(f"Zenoh endpoint {endpoint!r}: expected PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` binds or points to this machine only (127.0.0.0/8, ::1, localhost)."""
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _zenoh_reason(exc: Exception) -> str:
    """The first line of a zenoh error, without the Rust source locations it appends."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return re.sub(r" at \S+\.rs:\d+\.?", "", text)


def _insert(config: zenoh.Config, key: str, value) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as exc:  # zenoh raises its own ZError for a value the schema rejects
        raise SessionError(f"Zenoh config {key}={value!r}: {_zenoh_reason(exc)}") from exc


def _listen_endpoints(config: zenoh.Config, mode: str) -> list[str]:
    """The endpoints a session in ``mode`` will listen on, whether the config holds a list or a per-mode dict."""
    value = json.loads(config.get_json("listen/endpoints"))
    if isinstance(value, dict):
        value = value.get(mode) or []
    return list(value or [])


def session_config(*, mode: str | None = "peer", listen: Sequence[str] | None = None, connect: Sequence[str] = (),
                   config_file: Path | None = None, user: str | None = None, password: str | None = None,
                   credentials_file: Path | None = None, tls: TlsFiles | None = None,
                   allow_remote: bool = False) -> zenoh.Config:
    """A Zenoh config: ``config_file`` (JSON5) as the base, the arguments on top.

    mode: ``router``, ``peer`` or ``client``; None: the file's (peer without one). listen: endpoints to listen on
    (router and peer; None: the file's, else ``tcp/127.0.0.1:7447``; a client never listens). connect: endpoints to connect to. user/password: credentials this session presents
    (zenoh's usrpwd authentication); credentials_file: the ``user:password`` lines a listening session accepts.
    tls: mutual TLS for ``tls/...`` endpoints. A listen endpoint beyond loopback raises ``SessionError`` unless
    ``allow_remote``."""
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise SessionError(f"{path}: Zenoh config file not found")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:
            raise SessionError(f"{path}: not a valid Zenoh JSON5 config ({_zenoh_reason(exc)})") from exc
    else:
        config = zenoh.Config()
    if mode is None:
        mode = json.loads(config.get_json("mode")) or "peer"
    if mode not in MODES:
        raise SessionError(f"Zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
    _insert(config, "mode", mode)
    for endpoint in (*(listen or ()), *connect):
        endpoint_host(endpoint)  # a malformed endpoint is named here, before zenoh's longer message
    if mode == "client":
        if listen:
            raise SessionError("a Zenoh client does not listen: drop the listen endpoints or use mode peer/router")
        _insert(config, "listen/endpoints", [])
    elif listen is not None:
        _insert(config, "listen/endpoints", list(listen))
    elif config_file is None or not _listen_endpoints(config, mode):
        _insert(config, "listen/endpoints", list(DEFAULT_LISTEN))
    if connect:
        _insert(config, "connect/endpoints", list(connect))
    _insert(config, "scouting/multicast/enabled", False)
    _insert(config, "scouting/gossip/enabled", True)
    if (user is None) != (password is None):
        raise SessionError("Zenoh user/password authentication needs both a user and a password")
    if user is not None:
        _insert(config, "transport/auth/usrpwd/user", user)
        _insert(config, "transport/auth/usrpwd/password", password)
    if credentials_file is not None:
        if not Path(credentials_file).is_file():
            raise SessionError(f"{credentials_file}: Zenoh credentials file (user:password lines) not found")
        _insert(config, "transport/auth/usrpwd/dictionary_file", str(credentials_file))
    if tls is not None:
        for what, path in (("root CA", tls.root_ca), ("certificate", tls.cert), ("private key", tls.key)):
            if not Path(path).is_file():
                raise SessionError(f"{path}: TLS {what} file not found")
        for key, value in (("root_ca_certificate", tls.root_ca), ("listen_certificate", tls.cert),
                           ("listen_private_key", tls.key), ("connect_certificate", tls.cert),
                           ("connect_private_key", tls.key)):
            _insert(config, f"transport/link/tls/{key}", str(value))
        _insert(config, "transport/link/tls/enable_mtls", True)
    remote = [e for e in _listen_endpoints(config, mode) if not is_loopback(e)]
    if remote and not allow_remote:
        raise SessionError(f"Zenoh listen endpoint {remote[0]} is beyond loopback; pass allow_remote "
                           "(and use TLS or user/password) to open the link off this host")
    return config


def unprotected_endpoints(config: zenoh.Config, mode: str) -> list[str]:
    """The listen endpoints beyond loopback that anyone who reaches them may use: neither mutual TLS (a
    ``tls/`` or ``quic/`` endpoint with ``enable_mtls``) nor a user/password dictionary protects them."""
    def get(key: str):
        return json.loads(config.get_json(key))

    if get("transport/auth/usrpwd/dictionary_file"):
        return []
    mtls = bool(get("transport/link/tls/enable_mtls"))
    return [e for e in _listen_endpoints(config, mode) if not is_loopback(e)
            and not (mtls and e.split("/", 1)[0] in ("tls", "quic"))]


def exposure_warning(endpoints: Sequence[str], exposed: str) -> str:
    """The one-line warning for ``unprotected_endpoints``: where, and exactly what a stranger can do there."""
    return (f"warning: listening beyond loopback with neither TLS client certificates nor user/password: anyone "
            f"who reaches {', '.join(endpoints)} can {exposed}; protect it with mutual TLS or transport/auth/usrpwd "
            "in the Zenoh config file")


def configured_endpoints(config: zenoh.Config, key: str) -> list[str]:
    """``connect/endpoints`` or ``listen/endpoints`` of ``config`` as a flat list, for messages."""
    value = json.loads(config.get_json(key))
    if isinstance(value, dict):
        return [e for v in value.values() for e in (v or [])]
    return list(value or [])


def open_session(config: zenoh.Config, timeout_s: float = 5.0) -> zenoh.Session:
    """Open ``config``'s session within ``timeout_s``; with connect endpoints, also wait until one of them
    answers (a router or peer is connected). Raises ``SessionError`` naming the endpoints and the reason."""
    mode = json.loads(config.get_json("mode")) or "peer"
    connect = configured_endpoints(config, "connect/endpoints")
    where = f"{mode} session (connect {', '.join(connect) or 'none'}, listen " \
            f"{', '.join(_listen_endpoints(config, mode)) or 'none'})"
    if connect:
        _insert(config, "connect/timeout_ms", int(timeout_s * 1000))
        _insert(config, "connect/exit_on_failure", True)
    result: dict = {}

    def opener() -> None:
        try:
            result["session"] = zenoh.open(config)
        except Exception as exc:  # zenoh's ZError: the reason is its message
            result["error"] = exc

    thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
    thread.start()
    thread.join(timeout_s + 1.0)
    if thread.is_alive():
        raise SessionError(f"Zenoh {where}: did not open within {timeout_s:g} s")
    if "error" in result:
        raise SessionError(f"Zenoh {where}: could not open: {_zenoh_reason(result['error'])}")
    session = result["session"]
    if connect:
        _wait_connected(session, where, timeout_s)
    return session


def _wait_connected(session: zenoh.Session, where: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if list(session.info.routers_zid()) or list(session.info.peers_zid()):
            return
        time.sleep(0.01)
    session.close()
    raise SessionError(f"Zenoh {where}: no router or peer answered within {timeout_s:g} s (refused credentials "
                       "or certificate, or nothing listening there)")
