"""One runner under every sweep: the runs of ``reproduce`` (BC and RL), ``eval-checkpoints --ray`` and
``collect --shards``, on this machine's cores or on a Ray cluster.

A sweep is a list of ``Job``s, each a command line whose results land in its run directory ``out``
(finished when ``out/<done>`` exists) and whose output goes to its log. ``run_jobs`` runs the unfinished
ones and skips the rest, so an interrupted sweep resumes where it stopped:

- the local pool (the default, no Ray needed): ``parallel`` subprocesses at a time;
- Ray (``ray`` = an address, ``auto`` for the cluster this machine belongs to, or ``""`` to start one
  here): one Ray task per job, asking for the job's CPUs and GPUs so that Ray packs the runs onto the
  cluster's machines. A task runs the same command line in a subprocess that dies with it, so a worker
  killed mid-run leaves no orphan writing into the run directory, and Ray retries the task elsewhere
  (``RETRIES`` times). Same command, same seeds, same result, whichever runner ran it.

Where the run directory is on a filesystem the worker shares with this machine, the run writes its files
there directly. Where it is not (the worker does not find the log this machine opened for the task), the
task runs in the same path on the worker and returns the run directory's files, which are written here:
results land in the same place either way. The inputs (bags, checkpoints) must be at the same paths on
every worker. docs/scale.md: pointing a sweep at a cluster, what the workers need, measured overheads.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

from snce_nav.errors import SnceNavError

RETRIES = 3  # Ray task attempts after the first when the worker running it dies
POLL_S = 0.05  # how often the local pool looks at its subprocesses (a finished run is followed at once)
CONNECT_TIMEOUT_S = 10.0  # for the head of a cluster given by address to accept a connection


class RunnerError(SnceNavError):
    """The Ray runner cannot start: Ray missing, or no cluster at the address given."""


@dataclass(frozen=True)
class Job:
    """One run of a sweep: ``command`` writes its results to ``out``; the run is done once ``out/done``
    exists. ``after``: the run directory of another job of the sweep whose results this one reads (its
    checkpoints, say); the job starts once that one has finished. ``cpus``/``gpus`` are what it occupies
    (Ray packs the runs by them). With ``fresh`` the command
    creates ``out`` itself (a bag: its writer refuses an existing directory), so an unfinished ``out`` is
    removed before the run and its log is kept beside ``out`` until the run has finished, then moved in."""

    name: str
    command: list[str]
    out: Path
    done: str = "run.json"
    log_name: str = "train.log"
    cpus: float = 1.0
    gpus: float = 0.0
    fresh: bool = False
    after: Path | None = None

    def finished(self) -> bool:
        return (self.out / self.done).is_file()

    def ready(self) -> bool:
        """Whether the job it waits for (``after``) has finished."""
        return self.after is None or (self.after / self.done).is_file()

    def log(self) -> Path:
        """Where the run's output goes while it runs."""
        return self.out.parent / f".{self.out.name}.{self.log_name}" if self.fresh else self.out / self.log_name

    def clear(self) -> None:
        """Remove what an unfinished fresh run left (a run killed mid-way and run again)."""
        if self.fresh and self.out.exists():
            shutil.rmtree(self.out)

    def prepare(self) -> None:
        """``clear`` and create the log's directory."""
        self.clear()
        self.log().parent.mkdir(parents=True, exist_ok=True)

    def settle(self, returncode: int) -> None:
        """After a successful fresh run, move its log into ``out``."""
        if self.fresh and returncode == 0 and self.out.is_dir():
            self.log().replace(self.out / self.log_name)


def run_jobs(jobs: list[Job], parallel: int = 2, ray: str | None = None,
             on_done: Callable[[Job], None] | None = None) -> None:
    """Run the unfinished ``jobs``: ``parallel`` at a time here, or as Ray tasks (``ray`` not None);
    ``on_done(job)`` as soon as a job has finished well (a sweep stopped part-way keeps what it did)."""
    todo = [j for j in jobs if not j.finished()]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs already done; {len(todo)} to run", flush=True)
    if not todo:
        return
    done = on_done or (lambda job: None)
    failed = _run_local(todo, parallel, done) if ray is None else _run_ray(todo, ray, done)
    if failed:
        logs = ", ".join(str(j.log()) for j in todo if j.name in failed)
        raise RuntimeError(f"{', '.join(failed)} failed: see {logs}")


def _header(job: Job, token: str = "") -> str:
    """The log's first line: the command (and, on Ray, the task's token, see ``_ray_run``)."""
    return f"# {subprocess.list2cmdline(job.command)}" + (f"  [ray task {token}]" if token else "") + "\n"


def add_ray_argument(parser: argparse.ArgumentParser, what: str = "the runs") -> None:
    """``--ray [ADDRESS]``: ``what`` as Ray tasks (ns.ray: None without the flag, "" with no address)."""
    parser.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                        help=f"run {what} as Ray tasks: on the cluster at ADDRESS (host:port; auto: the cluster "
                             "this machine belongs to; no ADDRESS: a cluster started here for the runs); default: "
                             "the local pool, no Ray needed (docs/scale.md)")


# ---------------------------------------------------------------------------------------- local pool
def _run_local(todo: list[Job], parallel: int, on_done: Callable[[Job], None]) -> list[str]:
    """``parallel`` subprocesses at a time; the names of the runs that failed."""
    # one torch thread per run; the compiled key kernel's threads share the cores among the runs (more
    # threads than cores would have every run's threads contend for them)
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS=str(max(1, (os.cpu_count() or 1) // parallel)))
    running: list[tuple[Job, subprocess.Popen, float]] = []
    failed = []
    todo = list(todo)
    while todo or running:
        while len(running) < parallel and (job := next((j for j in todo if j.ready()), None)) is not None:
            todo.remove(job)
            job.prepare()
            with open(job.log(), "w") as log:
                log.write(_header(job))
                log.flush()
                proc = subprocess.Popen(job.command, stdout=log, stderr=subprocess.STDOUT, env=env)
            running.append((job, proc, time.perf_counter()))
            print(f"  started {job.name}", flush=True)
        time.sleep(POLL_S)
        for item in list(running):
            job, proc, t0 = item
            if proc.poll() is not None:
                running.remove(item)
                job.settle(proc.returncode)
                status = "done" if proc.returncode == 0 else f"FAILED (exit {proc.returncode})"
                print(f"  {status} {job.name} in {time.perf_counter() - t0:.0f} s", flush=True)
                if proc.returncode != 0:
                    failed.append(job.name)
                else:
                    on_done(job)
        if todo and not running and not any(j.ready() for j in todo):  # what they wait for failed
            print(f"  not started: {', '.join(j.name for j in todo)} (the runs they need failed)", flush=True)
            failed += [j.name for j in todo]
            break
    return failed


# ---------------------------------------------------------------------------------------- Ray
def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RunnerError("--ray needs the ray package (pip install ray, pinned in requirements.txt); without "
                          "--ray the runs go to the local pool") from None
    return ray


def connect(address: str) -> Any:
    """``ray.init`` on ``address`` ("" starts a cluster on this machine, "auto" finds the one it is in);
    the ray module, connected. A cluster that cannot be reached is one line naming the address."""
    ray = _import_ray()
    if ray.is_initialized():
        return ray
    if address not in ("", "auto") and "://" not in address:
        _probe(address)  # ray.init waits minutes on an address where nothing listens
    options: dict[str, Any] = {"logging_level": "ERROR", "log_to_driver": False}
    try:
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(include_dashboard=False, **options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise RunnerError(f"--ray {address or '(a cluster on this machine)'}: cannot connect: "
                          f"{' '.join(str(exc).split())[:300]}") from None
    return ray


def _probe(address: str) -> None:
    """A TCP connection to the cluster's head (host:port) within CONNECT_TIMEOUT_S, else one line."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise RunnerError(f"--ray {address}: not host:port (or auto, or nothing to start a cluster here)")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise RunnerError(f"--ray {address}: no Ray cluster answers there within {CONNECT_TIMEOUT_S:g} s "
                          f"({exc.strerror or exc})") from None


def _die_with_parent(libc: Any, parent: int) -> None:  # libc: ctypes.CDLL
    """In the run's subprocess before it starts: SIGKILL it when the Ray worker that started it dies."""
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the worker died before the line above
        os._exit(1)


def _ray_run(job: Job, token: str, cwd: str) -> dict[str, Any]:
    """The body of a job's Ray task, on whichever machine Ray chose (``job.out`` absolute): run the
    command in ``cwd`` (the sweep's directory), one torch thread and ``job.cpus`` kernel threads. Where
    this machine does not see the log the sweep opened for this task (its first line holds ``token``),
    the run directory is not shared: the task runs in the same paths here and returns the run
    directory's files and its log, {absolute path: bytes}."""
    import ctypes
    import socket

    log = job.log()
    shared = log.is_file() and token in log.read_text().split("\n", 1)[0]
    if shared:
        job.clear()  # a retried fresh run starts again from nothing
    else:
        Path(cwd).mkdir(parents=True, exist_ok=True)
        job.prepare()
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS=str(max(1, int(job.cpus))))
    libc = ctypes.CDLL(None, use_errno=True)
    parent = os.getpid()
    t0 = time.perf_counter()
    with open(log, "a" if shared else "w") as out:
        if not shared:
            out.write(_header(job, token))
        out.write(f"# attempt on {socket.gethostname()}, Ray worker pid {parent}\n")  # one line per attempt
        out.flush()
        returncode = subprocess.run(job.command, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    preexec_fn=lambda: _die_with_parent(libc, parent)).returncode
    result: dict[str, Any] = {"returncode": returncode, "seconds": time.perf_counter() - t0,
                              "node": socket.gethostname(), "files": None}
    if not shared:
        files = [p for p in job.out.rglob("*") if p.is_file()] + [log]
        result["files"] = {str(p): p.read_bytes() for p in dict.fromkeys(files)}
    return result


def _land(files: dict[str, bytes]) -> None:
    """Write a run's files, returned by a worker without the shared filesystem, where they belong here."""
    for name, data in files.items():
        path = Path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def _run_ray(todo: list[Job], address: str, on_done: Callable[[Job], None]) -> list[str]:
    """One Ray task per job (its CPUs and GPUs declared); the names of the runs that failed."""
    import uuid

    ray = connect(address)
    task = ray.remote(_ray_run)
    cwd = os.getcwd()
    pending = {}
    waiting = [replace(j, out=j.out.absolute(), after=None if j.after is None else j.after.absolute()) for j in todo]

    def submit() -> None:  # the jobs whose inputs are there; the others once the runs they wait for land
        for job in [j for j in waiting if j.ready()]:
            waiting.remove(job)
            token = uuid.uuid4().hex
            job.prepare()
            job.log().write_text(_header(job, token))
            ref = task.options(num_cpus=job.cpus, num_gpus=job.gpus, max_retries=RETRIES,
                               name=f"snce-nav {job.name}").remote(job, token, cwd)
            pending[ref] = job

    submit()
    cpus = ray.cluster_resources().get("CPU", 0)
    print(f"  {len(pending)} runs sent to the Ray cluster ({len(ray.nodes())} node(s), {cpus:g} CPUs)"
          + (f", {len(waiting)} more once the runs they need are done" if waiting else ""), flush=True)
    failed = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        job = pending.pop(ready[0])
        try:
            result = ray.get(ready[0])
        except ray.exceptions.RayError as exc:  # the task's worker died RETRIES + 1 times
            print(f"  FAILED {job.name}: {' '.join(str(exc).split())[:300]}", flush=True)
            failed.append(job.name)
            continue
        if result["files"] is not None:
            _land(result["files"])
        job.settle(result["returncode"])
        ok = result["returncode"] == 0 and job.finished()
        status = "done" if ok else f"FAILED (exit {result['returncode']})"
        print(f"  {status} {job.name} in {result['seconds']:.0f} s on {result['node']}", flush=True)
        if not ok:
            failed.append(job.name)
        else:
            on_done(job)
        submit()
    if waiting:
        print(f"  not started: {', '.join(j.name for j in waiting)} (the runs they need failed)", flush=True)
        failed += [j.name for j in waiting]
    return failed


__all__ = ["RETRIES", "Job", "RunnerError", "add_ray_argument", "connect", "run_jobs"]
