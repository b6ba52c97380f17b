"""``snce-nav serve`` as a child process: what the zenoh evaluation backend starts when given no endpoint
(the command itself is ``snce_nav.cli.serve``), and the defaults both share.
"""
from __future__ import annotations

import json
import signal
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from snce_nav.ros.processes import NodeProcess, graph_environment
from snce_nav.sim.config import SimConfig

SIMS = ("ros", "batched")
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def default_sim(lanes: int) -> str:
    return "ros" if lanes == 1 else "batched"


@dataclass
class ServeProcess:
    """``snce-nav serve`` as a child process on a free loopback port (ended with its parent, too)."""

    process: NodeProcess
    endpoint: str
    workdir: tempfile.TemporaryDirectory
    final_log: str | None = None  # its output, kept when ``stop`` removes the working directory

    @classmethod
    def start(cls, config: SimConfig, *, lanes: int = 1, sim: str | None = None, phase: str = "test",
              dialect: str = "rmw_zenoh", domain_id: int = 0, policy: str | None = None,
              checkpoint: Path | str | None = None, log_dir: Path | None = None, listen: str | None = None,
              extra: tuple[str, ...] = (), wrap: tuple[str, ...] = ()) -> "ServeProcess":
        """Start it on ``listen`` (default: a free loopback port); ``extra``: more serve arguments; ``wrap``:
        interpreter arguments before the module (the benchmark's ``-m cProfile -o FILE``)."""
        from snce_nav.zenoh.session import free_loopback_port

        work = tempfile.TemporaryDirectory(prefix="snce_nav_serve_")
        sim_file = Path(work.name) / "sim_config.json"
        sim_file.write_text(json.dumps(config.to_dict()), encoding="utf-8")
        endpoint = listen or f"tcp/127.0.0.1:{free_loopback_port()}"
        dialect = str(getattr(dialect, "value", dialect))
        cmd = [sys.executable, *wrap, "-m", "snce_nav.cli.main", "serve", "--listen", endpoint, "--lanes", str(lanes),
               "--sim", sim or default_sim(lanes), "--phase", phase, "--dialect", dialect,
               "--domain-id", str(domain_id), "--sim-config", str(sim_file), *extra]
        if policy is not None:
            cmd += ["--policy", policy]
            if checkpoint is not None:
                cmd += ["--checkpoint", str(checkpoint)]
        log = Path(log_dir or work.name) / "serve.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        return cls(NodeProcess("serve", cmd, graph_environment(), log), endpoint, work)

    def problem(self) -> str | None:
        """None while it runs; else a line saying how it ended."""
        if self.process.alive():
            return None
        lines = self.process.log_text().strip().splitlines()
        return f"snce-nav serve on {self.endpoint} exited with code {self.process.proc.returncode}: " \
               f"{lines[-1] if lines else '(no output)'}"

    def stop(self, grace: float = 10.0) -> int:
        """SIGTERM (a clean stop), SIGKILL after ``grace`` seconds; returns the exit code."""
        try:
            return self.process.stop(grace=grace, sig=signal.SIGTERM)
        finally:
            if self.final_log is None:
                self.final_log = self.process.log_text()
            self.workdir.cleanup()

    def log_text(self) -> str:
        return self.process.log_text() if self.final_log is None else self.final_log
