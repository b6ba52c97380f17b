"""Node processes for pip users (no ros2 launch): environment, command lines, start and a stop that always ends them.

``NodeGraph`` is the one launcher: ``snce-nav-graph``, the ROS evaluation backend, the recorder benchmark and the
tests start their node processes through it.
"""
from __future__ import annotations

import collections
import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Any, Mapping, Sequence

from snce_nav.ros.params import write_params_file

# module run by ``python -m`` for each node executable (the console scripts of setup.py run the same mains)
NODE_MODULES = {"sim_node": "sim_node", "policy_node": "policy_node", "recorder_node": "recorder_node",
                "zenoh_bridge": "zenoh_bridge"}
DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
# Fast DDS uses UDP ports 7400 + 250 * domain + ...; above 101 they may collide with Linux's ephemeral range.
MAX_DOMAIN_ID = 101


# A private graph's domain is claimed host-wide by an flock on a file per id, so two evaluations (or two test
# workers) started at once on one machine never share a domain; the kernel drops the lock when the claiming
# process ends, however it ends. A process keeps its latest claims (a graph it started may still be running)
# and lets older ones go. flock locks belong to the open file, so a claim this process holds also refuses a
# second claim of the same id from it.
CLAIMS_KEPT = 16
_claims: collections.deque = collections.deque()  # (domain id, open lock file) of this process, oldest first


def _claim_dir() -> Path:
    path = Path(tempfile.gettempdir()) / f"snce_nav-domains-{os.getuid()}"
    path.mkdir(mode=0o700, exist_ok=True)
    return path


def _claim(domain_id: int) -> bool:
    handle = open(_claim_dir() / f"{domain_id}.lock", "a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return False
    _claims.append((domain_id, handle))
    while len(_claims) > CLAIMS_KEPT:
        _claims.popleft()[1].close()
    return True


def random_domain_id(rng: random.Random | None = None) -> int:
    """A ROS_DOMAIN_ID in 1..101 for a private graph (0 is the default everybody else is on), one that no
    other snce_nav process of this user holds and that this process has not handed out among its latest
    claims. If every id is held (over a hundred graphs at once) it falls back to a random one."""
    rng = rng or random.SystemRandom()
    ids = list(range(1, MAX_DOMAIN_ID + 1))
    rng.shuffle(ids)
    for domain_id in ids:
        if _claim(domain_id):
            return domain_id
    return ids[0]


# Fast DDS's variables naming a profiles file (the second is the deprecated name Fast DDS 3 still reads).
PROFILES_VARIABLES = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")
FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")
# rmw's own LOCALHOST mode still binds the discovery and data sockets on 0.0.0.0 and every interface; this
# profile binds every UDP socket to 127.0.0.1 (no multicast: discovery by unicast to the loopback ports of
# participant ids 0..99) and keeps shared memory, which opens no socket, for the data between processes.
LOCALHOST_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<!-- snce_nav: DDS on the loopback interface only (written by snce_nav.ros.processes) -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>snce_nav_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>100</maxInitialPeersRange>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>snce_nav_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="snce_nav_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>snce_nav_shm</transport_id>
          <transport_id>snce_nav_loopback_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def localhost_profile_file() -> Path:
    """LOCALHOST_PROFILE as a file in this user's private directory under the temporary directory."""
    import tempfile

    folder = Path(tempfile.gettempdir()) / f"snce_nav-{os.getuid()}"
    folder.mkdir(mode=0o700, exist_ok=True)
    info = folder.lstat()
    if not folder.is_dir() or folder.is_symlink() or info.st_uid != os.getuid():  # someone else's: a fresh one
        folder = Path(tempfile.mkdtemp(prefix="snce_nav-"))
    path = folder / "fastdds_localhost.xml"
    if not path.is_file() or path.read_text(encoding="utf-8") != LOCALHOST_PROFILE:
        tmp = folder / f".fastdds_localhost.{os.getpid()}.xml"
        tmp.write_text(LOCALHOST_PROFILE, encoding="utf-8")
        os.replace(tmp, path)
    return path


def wants_localhost_profile(env: Mapping[str, str]) -> bool:
    """Whether ``env`` asks for DDS on this host only and leaves the how to this package: discovery range
    LOCALHOST (or unset: this package's default), Fast DDS, no profiles file and no static peers of its own."""
    return (env.get(DISCOVERY_RANGE, "LOCALHOST") == "LOCALHOST"
            and env.get("RMW_IMPLEMENTATION", "") in FASTDDS_RMWS
            and not any(env.get(v) for v in PROFILES_VARIABLES) and not env.get("ROS_STATIC_PEERS"))


def use_localhost_profile(env: dict[str, str]) -> None:
    """Put DDS of ``env``'s processes on the loopback interface (``wants_localhost_profile``): Fast DDS reads
    LOCALHOST_PROFILE, and ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT stops rmw from replacing its transports
    with its own LOCALHOST mode's, which binds 0.0.0.0. Anything else is left as it is."""
    if wants_localhost_profile(env):
        env[PROFILES_VARIABLES[0]] = str(localhost_profile_file())
        env[DISCOVERY_RANGE] = "SYSTEM_DEFAULT"


def graph_environment(domain_id: int | None = None, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for node processes: the given domain (if any), DDS on this host only (on the loopback
    interface, ``use_localhost_profile``, unless the environment sets a discovery range, a Fast DDS profiles
    file, static peers or another RMW), unbuffered logs."""
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    use_localhost_profile(env)
    env.setdefault(DISCOVERY_RANGE, "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def node_command(executable: str, params_files: Sequence[Path | str] = (), params: Mapping[str, object] | None = None,
                 remaps: Sequence[str] = (), python: str | None = None) -> list[str]:
    """``python -m <module> --ros-args --params-file F1 --params-file F2 -p k:=v ...`` for one of NODE_MODULES.

    Later parameters files override earlier ones, ``-p`` overrides them all.
    """
    if executable not in NODE_MODULES:
        raise ValueError(f"unknown node executable {executable!r}; known: {sorted(NODE_MODULES)}")
    cmd = [python or sys.executable, "-m", NODE_MODULES[executable], "--ros-args"]
    for params_file in params_files:
        cmd += ["--params-file", str(params_file)]
    for key, value in (params or {}).items():
        text = ("true" if value else "false") if isinstance(value, bool) else str(value)
        cmd += ["-p", f"{key}:={text}"]
    for remap in remaps:
        cmd += ["-r", remap]
    return cmd


def _die_with_parent() -> None:
    """In the child: SIGTERM when the parent dies, so a killed launcher or test leaves no node behind."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


class NodeProcess:
    """One node process; ``stop`` sends SIGINT (a clean shutdown), then SIGKILL after ``grace`` seconds."""

    def __init__(self, name: str, cmd: Sequence[str], env: Mapping[str, str], log: Path | None = None) -> None:
        self.name = name
        self.cmd = list(cmd)
        self.log_path = log
        self._log: IO[bytes] | None = open(log, "wb") if log is not None else None
        self.proc = subprocess.Popen(self.cmd, env=dict(env), stdin=subprocess.DEVNULL,
                                     stdout=self._log if self._log else subprocess.DEVNULL, stderr=subprocess.STDOUT,
                                     preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def stop(self, grace: float = 10.0, sig: int | None = signal.SIGINT) -> int:
        """End the process (it is always gone afterwards) and return its exit code.

        ``sig`` None: the signal was sent already; only wait (a second SIGINT could cut a clean shutdown short).
        """
        try:
            if self.alive():
                if sig is not None:
                    self.proc.send_signal(sig)
                try:
                    self.proc.wait(timeout=grace)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=10)
            return int(self.proc.returncode)
        finally:
            if self._log is not None:
                self._log.close()
                self._log = None

    def log_text(self) -> str:
        if self.log_path is None or not Path(self.log_path).exists():
            return ""
        return Path(self.log_path).read_text(encoding="utf-8", errors="replace")


def stop_all(processes: Sequence[NodeProcess], grace: float = 10.0) -> None:
    """Stop every process (SIGINT to all first, so they shut down in parallel)."""
    for p in processes:
        p.send(signal.SIGINT)
    deadline = time.monotonic() + grace
    for p in processes:
        p.stop(grace=max(0.1, deadline - time.monotonic()), sig=None)


class NodeGraph:
    """Node processes on one ROS domain (None: the environment's ROS_DOMAIN_ID); ``close`` ends them all.

    ``start`` runs one node with ``params_files`` and then its own ``params``, written to ``<workdir>/<name>.yaml``
    (a ``/**/<executable>`` section, so they override those files); its output goes to ``<log_dir>/<name>.log``
    (nowhere without a ``log_dir``). ``close`` sends SIGINT to every node at once and SIGKILLs what is left after
    ``grace`` seconds.

    The nodes discover each other on this host only, every DDS socket on the loopback interface, unless the
    environment asks for more (``graph_environment``); when this process sets no discovery range, the
    constructor gives it the nodes' settings, so the rclpy participants it makes afterwards
    (``snce_nav.ros.client.GraphClient``) bind to loopback too and discover the nodes as they discover each other.
    """

    def __init__(self, workdir: Path | str, domain_id: int | None, *, log_dir: Path | str | None = None,
                 grace: float = 10.0) -> None:
        self.workdir = Path(workdir)
        self.domain_id = domain_id
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.grace = float(grace)
        self.env = graph_environment(domain_id)
        if DISCOVERY_RANGE not in os.environ:  # this process's participants: the nodes' settings
            for name in (DISCOVERY_RANGE, PROFILES_VARIABLES[0]):
                if name in self.env:
                    os.environ[name] = self.env[name]
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes: dict[str, NodeProcess] = {}

    def start(self, executable: str, params: Mapping[str, Any] | None = None, name: str | None = None, *,
              params_files: Sequence[Path | str] = (), remaps: Sequence[str] = ()) -> NodeProcess:
        """Start ``executable`` (one of NODE_MODULES) as the process ``name`` (default: the executable)."""
        name = name or executable
        if name in self.processes:
            raise ValueError(f"a node process named {name!r} was started already")
        files = list(params_files)
        if params:
            files.append(write_params_file(self.workdir / f"{name}.yaml", {f"/**/{executable}": dict(params)}))
        log = None if self.log_dir is None else self.log_dir / f"{name}.log"
        proc = NodeProcess(name, node_command(executable, files, remaps=remaps), self.env, log)
        self.processes[name] = proc
        return proc

    def exited(self) -> list[NodeProcess]:
        """The processes that have ended."""
        return [p for p in self.processes.values() if not p.alive()]

    def close(self) -> None:
        stop_all(list(self.processes.values()), grace=self.grace)

    def __enter__(self) -> "NodeGraph":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
