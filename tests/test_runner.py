"""The local pool of the sweep runner (snce_nav/jobs/sweep.py): a job that reads another job's results starts
only once that one has finished, a job whose input failed is not started and is named, and each finished job
is handed on at once (a sweep stopped part-way keeps what it did)."""
from __future__ import annotations

import json
import sys

import pytest

from snce_nav.jobs.sweep import Job, run_jobs


def _writer(out, text: str, fail: bool = False) -> list[str]:
    """A command that writes ``out/run.json`` holding ``text`` and the time it read ``text`` (or fails)."""
    code = ("import json, pathlib, sys, time; time.sleep(0.3); " + ("sys.exit(3); " if fail else "")
            + f"pathlib.Path({str(out)!r}, 'run.json').write_text(json.dumps({{'text': {text}, 't': time.time()}}))")
    return [sys.executable, "-c", code]


def _reader(out, source) -> list[str]:
    """A command whose run.json copies ``source``'s (it fails if ``source`` has not finished)."""
    code = ("import json, pathlib, time; d = json.loads(pathlib.Path(" + repr(str(source)) + ", 'run.json')"
            ".read_text()); pathlib.Path(" + repr(str(out)) + ", 'run.json').write_text(json.dumps({'text': "
            "d['text'], 'source_t': d['t'], 't': time.time()}))")
    return [sys.executable, "-c", code]


def test_a_job_waits_for_the_run_it_reads_and_each_result_is_handed_on_when_done(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    # listed first, the reader still waits: two slots, its source has not finished
    jobs = [Job("b", _reader(b, a), b, after=a), Job("a", _writer(a, "'from a'"), a), Job("c", _writer(c, "'c'"), c)]
    done = []
    run_jobs(jobs, parallel=2, on_done=lambda job: done.append((job.name, (job.out / "run.json").is_file())))
    got = json.loads((b / "run.json").read_text())
    assert got["text"] == "from a" and got["t"] >= got["source_t"]
    assert sorted(done) == [("a", True), ("b", True), ("c", True)] and done.index(("a", True)) < done.index(("b", True))
    run_jobs(jobs, parallel=2, on_done=lambda job: done.append(job.name))  # all finished: nothing runs again
    assert len(done) == 3


def test_a_job_whose_input_failed_is_not_started_and_named(tmp_path, capsys):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    jobs = [Job("a", _writer(a, "'a'", fail=True), a), Job("b", _reader(b, a), b, after=a),
            Job("c", _writer(c, "'c'"), c)]
    done = []
    with pytest.raises(RuntimeError, match=r"^a, b failed"):
        run_jobs(jobs, parallel=1, on_done=lambda job: done.append(job.name))
    assert done == ["c"] and not (b / "run.json").exists()
    assert "not started: b (the runs they need failed)" in capsys.readouterr().out
