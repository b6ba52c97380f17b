"""The sweep runner (snce_nav/jobs/sweep.py) on a real Ray cluster that this module starts on loopback
(``ray start --head --node-ip-address 127.0.0.1``, a free port, dashboard off, a token of its own, its own
temp directory) and ends whatever happens: a tiny ``reproduce bc-table`` sweep gives the same results on
the local pool and on Ray while the Ray worker running one of its runs is killed mid-run (the run is run
again, the sweep completes, a second call reruns nothing); ``collect --shards`` writes separate bags that
read back as the unsharded collection, episode for episode, and refuses a shard cut short or holding
another shard's episodes; ``eval-checkpoints --ray`` gives the in-process numbers; a task on a machine
that does not share the run directory returns its files."""
from __future__ import annotations

import dataclasses
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from snce_nav.cli.main import main
from snce_nav.data import read_bag, write_episodes
from snce_nav.jobs.collect import ShardError, collect, read_sharded
from snce_nav.jobs.sweep import Job, _header, _land, _ray_run
from snce_nav.sim.config import SimConfig

ray = pytest.importorskip("ray")

CLI = [sys.executable, "-m", "snce_nav.cli.main"]
WALL_CLOCK = {"seconds_per_epoch", "seconds_per_epoch_per_10k_samples", "train_minutes"}  # differ run to run
POSITION_IN_BAG = ("episode_id", "start_time_ns")  # an episode's index and first stamp within its own bag
COLLECT = ["collect", "--policy", "orca", "--episodes", "30", "--noise", "0.2", "--batch-size", "10", "--no-progress"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    """(address, environment of a driver) of a 2-CPU Ray head on 127.0.0.1, stopped at the end. Its temp
    directory is a short one of its own: Ray's socket paths under it must fit AF_UNIX's 107 bytes, which a
    pytest-xdist worker's base temp directory leaves too little room for."""
    root = Path(tempfile.mkdtemp(prefix="ray-"))
    (root / "token").write_text(secrets.token_hex(32))
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN_PATH=str(root / "token"),
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")  # "0": Ray takes 127.0.0.1, not the LAN address, as its own
    port = _free_port()
    log = open(root / "head.log", "w")
    head = subprocess.Popen([str(Path(sys.executable).with_name("ray")), "start", "--head", "--block",
                             "--node-ip-address", "127.0.0.1", "--port", str(port), "--include-dashboard=false",
                             "--num-cpus", "2", "--temp-dir", str(root / "tmp"), "--disable-usage-stats"],
                            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while "Ray runtime started" not in (root / "head.log").read_text():
            assert head.poll() is None and time.monotonic() < deadline, (root / "head.log").read_text()[-2000:]
            time.sleep(0.2)
        yield f"127.0.0.1:{port}", env
    finally:  # the head, its raylet, GCS and workers: one process group, ours (the blocked head ignores SIGTERM)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(head.pid, sig)
            except ProcessLookupError:
                break
            time.sleep(1.0)
        head.wait(10)
        log.close()
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """The unsharded collection (batches of 10, as the shards below), also the sweep's demonstrations."""
    out = tmp_path_factory.mktemp("demos") / "orca"
    collect(policy_name="orca", config=SimConfig(), episodes=30, out_dir=out, noise=0.2, batch_size=10,
            progress=False)
    return out


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _parent(pid: int) -> int:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(next(line.split()[1] for line in status.splitlines() if line.startswith("PPid:")))


def _kill_worker_of_first_run(runs: Path, stop: threading.Event, seen: dict) -> None:
    """Once a train-bc of ``runs`` runs, SIGKILL the Ray worker that started it (before its run.json)."""
    while not stop.is_set():
        for pid in (int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()):
            cmd = _cmdline(pid)
            if "train-bc" in cmd and any(a.startswith(str(runs)) for a in cmd):
                out = Path(cmd[cmd.index("--out") + 1])
                try:
                    worker = _parent(pid)
                except (OSError, StopIteration):
                    continue
                seen.update(run=out.name, run_pid=pid, worker=worker, worker_cmd=" ".join(_cmdline(worker)),
                            finished_before=(out / "run.json").exists())
                os.kill(worker, signal.SIGKILL)
                return
        time.sleep(0.05)


def _without(value, drop: set[str]):
    """``value`` without the keys in ``drop``, at any depth."""
    if isinstance(value, dict):
        return {k: _without(v, drop) for k, v in value.items() if k not in drop}
    if isinstance(value, list):
        return [_without(v, drop) for v in value]
    return value


def _results(root: Path) -> dict:
    """The sweep's report JSON and every run's result JSON, its directory written as ROOT, timings left out."""
    files = [root / "results" / "bc-table.json", *sorted((root / "results" / "runs").glob("*.json"))]
    return {f.name: _without(json.loads(f.read_text().replace(str(root), "ROOT")), WALL_CLOCK) for f in files}


def _equal(u, v) -> bool:
    """Bit-for-bit equal values of an EpisodeRecord field (arrays, dicts of arrays, numbers; NaN == NaN)."""
    if isinstance(u, dict):
        return isinstance(v, dict) and u.keys() == v.keys() and all(_equal(u[k], v[k]) for k in u)
    if isinstance(u, np.ndarray) or isinstance(v, np.ndarray):
        u, v = np.asarray(u), np.asarray(v)
        return u.shape == v.shape and np.array_equal(u, v, equal_nan=u.dtype.kind == "f")
    return u == v or (u != u and v != v)


def _same_episodes(a: list, b: list) -> None:
    assert [r.seed for r in a] == [r.seed for r in b]
    for x, y in zip(a, b):
        different = [f.name for f in dataclasses.fields(x)
                     if f.name not in POSITION_IN_BAG and not _equal(getattr(x, f.name), getattr(y, f.name))]
        assert not different, (x.seed, different)


def test_a_sweep_gives_the_same_results_on_ray_with_a_worker_killed_and_resumes(cluster, demos, tmp_path,
                                                                                 capsys):
    address, env = cluster

    def sweep(root: Path) -> list[str]:
        return ["reproduce", "bc-table", "--data", str(demos), "--demos", "30", "--epochs", "1", "--seeds", "0",
                "--eval-episodes", "5", "--methods", "vanilla", "social", "--runs", str(root / "runs"),
                "--results", str(root / "results"), "--index", str(root / "results")]

    assert main([*sweep(tmp_path / "local"), "--jobs", "2"]) == 0  # the local pool: no Ray
    capsys.readouterr()
    on_ray = [*CLI, *sweep(tmp_path / "ray"), "--ray", address]
    stop, seen = threading.Event(), {}
    killer = threading.Thread(target=_kill_worker_of_first_run, args=(tmp_path / "ray" / "runs", stop, seen))
    killer.start()
    try:
        done = subprocess.run(on_ray, env=env, capture_output=True, text=True, timeout=240)
    finally:
        stop.set()
        killer.join(10)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert seen and "ray::" in seen["worker_cmd"] and not seen["finished_before"], seen
    assert not Path(f"/proc/{seen['run_pid']}").exists()  # the run died with its worker, and ran again:
    assert f"done {seen['run']}" in done.stdout and "2 runs sent to the Ray cluster" in done.stdout
    log = (tmp_path / "ray" / "runs" / seen["run"] / "train.log").read_text()
    attempts = [line for line in log.splitlines() if line.startswith("# attempt on")]
    assert "ray task" in log.splitlines()[0] and len(attempts) == 2  # the killed attempt, the rerun
    assert attempts[0].endswith(f"pid {seen['worker']}") and log.count("epoch 1/1") == 1
    assert _results(tmp_path / "ray") == _results(tmp_path / "local")  # same seeds, same numbers
    again = subprocess.run(on_ray, env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "2 of 2 runs already done; 0 to run" in again.stdout, again.stderr[-2000:]

    runs = sorted(str(p) for p in (tmp_path / "local" / "runs").iterdir())
    evaluate = ["eval-checkpoints", *runs, "--epochs", "1", "1", "--episodes", "5", "--json"]
    assert main([*evaluate, str(tmp_path / "here.json")]) == 0
    on_tasks = subprocess.run([*CLI, *evaluate, str(tmp_path / "tasks.json"), "--ray", address], env=env,
                              capture_output=True, text=True, timeout=120)
    assert on_tasks.returncode == 0, on_tasks.stdout[-2000:] + on_tasks.stderr[-2000:]
    assert json.loads((tmp_path / "tasks.json").read_text()) == json.loads((tmp_path / "here.json").read_text())


def test_sharded_collect_reads_back_as_the_whole_collection(cluster, demos, tmp_path, capsys):
    address, env = cluster
    out = tmp_path / "sharded"
    done = subprocess.run([*CLI, *COLLECT, "--shards", "3", "--out", str(out), "--ray", address], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["shard_000", "shard_001", "shard_002", "shards.json"]
    whole = read_bag(demos)
    _same_episodes(read_sharded(out), whole)  # none lost, none twice, each as in the unsharded bag
    assert len(read_bag(out / "shard_001")) == 10

    (out / "shard_001" / "metadata.yaml").unlink()  # a shard cut short
    with pytest.raises(ShardError, match="shard_001: shard missing or unfinished"):
        read_sharded(out)
    capsys.readouterr()
    assert main([*COLLECT, "--shards", "3", "--out", str(out)]) == 0  # resumed on the local pool
    assert "2 of 3 runs already done; 1 to run" in capsys.readouterr().out
    _same_episodes(read_sharded(out), whole)

    foreign = out / "shard_002"  # a shard holding another shard's episodes
    for f in foreign.iterdir():
        f.unlink()
    foreign.rmdir()
    write_episodes(foreign, read_bag(out / "shard_001"))
    with pytest.raises(ShardError, match="shard_002: episode seed 2020 missing"):
        read_sharded(out)
    assert main([*COLLECT, "--shards", "2", "--out", str(out)]) == 2  # other settings: refused, nothing lost
    assert "shards.json: a sharded collection of other settings" in capsys.readouterr().err


def test_a_task_without_the_shared_filesystem_returns_the_run_directory(tmp_path):
    out = tmp_path / "runs" / "r"
    write = "import pathlib, sys; (pathlib.Path(sys.argv[1]) / 'run.json').write_text('{}'); print('trained')"
    job = Job("r", [sys.executable, "-c", write, str(out)], out)
    job.prepare()
    job.log().write_text(_header(job, "token-of-the-sweep"))  # what the sweep opens for the task
    shared = _ray_run(job, "token-of-the-sweep", str(tmp_path))  # the worker sees it: files stay where they are
    assert shared["returncode"] == 0 and shared["files"] is None and (out / "run.json").is_file()
    for f in out.iterdir():
        f.unlink()
    # a worker that does not see the log runs in the same paths on its own disk and returns what it wrote
    elsewhere = _ray_run(job, "a-token-this-machine-never-wrote", str(tmp_path))
    assert sorted(elsewhere["files"]) == [str(out / "run.json"), str(out / "train.log")]
    for f in out.iterdir():
        f.unlink()
    _land(elsewhere["files"])
    assert (out / "run.json").read_text() == "{}" and "trained" in (out / "train.log").read_text()
