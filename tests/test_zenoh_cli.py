"""Secured links from the command line: `snce-nav evaluate --backend zenoh --zenoh-config FILE` against a
`snce-nav serve --zenoh-config FILE` over mutual TLS plus user/password (the serve's tls/ endpoint from its
file, no --listen), wrong credentials refused in one line with exit 2, --domain-id on both sides, and the
warning `--allow-remote` prints for an endpoint nothing protects. Certificates are made with openssl; every
endpoint is on 127.0.0.1."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from snce_nav.eval.metrics import summarize
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.zenoh.session import free_loopback_port, session_config, unprotected_endpoints
from test_zenoh_auth import make_ca, make_cert

EPISODES = 4
CLI = [sys.executable, "-m", "snce_nav.cli.main"]


@pytest.fixture(scope="module")
def secured(tmp_path_factory) -> dict:
    """A serve config (tls/ endpoint, mTLS, a credentials dictionary) and client configs, good and bad."""
    d = tmp_path_factory.mktemp("secured")
    make_ca(d, "ca")
    router, client = make_cert(d, "router", "ca"), make_cert(d, "client", "ca")
    port = free_loopback_port()
    endpoint = f"tls/127.0.0.1:{port}"
    (d / "credentials.txt").write_text("evaluator:pa55\n")
    serve = {"listen": {"endpoints": [endpoint]},
             "transport": {"link": {"tls": {"root_ca_certificate": str(router.root_ca),
                                            "listen_certificate": str(router.cert),
                                            "listen_private_key": str(router.key), "enable_mtls": True}},
                           "auth": {"usrpwd": {"dictionary_file": str(d / "credentials.txt")}}}}
    (d / "serve.json5").write_text(json.dumps(serve))

    def client_file(name: str, password: str, connect: str = endpoint) -> Path:
        conf = {"connect": {"endpoints": [connect]},
                "transport": {"link": {"tls": {"root_ca_certificate": str(client.root_ca),
                                               "connect_certificate": str(client.cert),
                                               "connect_private_key": str(client.key), "enable_mtls": True}},
                              "auth": {"usrpwd": {"user": "evaluator", "password": password}}}}
        (d / name).write_text(json.dumps(conf))
        return d / name

    return {"dir": d, "endpoint": endpoint, "port": port, "serve": d / "serve.json5",
            "good": client_file("good.json5", "pa55"), "wrong": client_file("wrong.json5", "guess"),
            "plain": client_file("plain.json5", "pa55", f"tcp/127.0.0.1:{port}")}


def start_serve(conf: Path, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen([*CLI, "serve", "--zenoh-config", str(conf), "--sim", "batched", "--lanes", "2",
                             "--policy", "orca", *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 60
    line, seen = "", []
    while "serving" not in line:
        line = proc.stdout.readline()
        seen.append(line)
        assert line or proc.poll() is None, "".join(seen)
        assert time.monotonic() < deadline, "serve did not start within 60 s"
    assert f"the listen endpoints of {conf}" in line  # the file's tls/ endpoint, no --listen default
    return proc


def evaluate(conf: Path, out: Path, *extra: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "evaluate", "--backend", "zenoh", "--zenoh-config", str(conf), "--lanes", "2",
                           "--episodes", str(EPISODES), "--no-progress", "--json", str(out), *extra],
                          capture_output=True, text=True, timeout=timeout)


def test_evaluate_over_mutual_tls_and_password_from_the_cli_and_wrong_credentials_refused(secured, tmp_path):
    serve = start_serve(secured["serve"], "--domain-id", "7")
    try:
        run = evaluate(secured["good"], tmp_path / "good.json", "--domain-id", "7")
        assert run.returncode == 0, run.stderr[-3000:]
        result = json.loads((tmp_path / "good.json").read_text())
        assert result["zenoh"]["endpoint"] == secured["endpoint"]  # the file's connect endpoint
        reference = summarize(run_episodes(make_policy("orca"), SimConfig(), phase_seeds("test", EPISODES)))
        assert result["per_episode"] == json.loads(json.dumps(reference["per_episode"]))
        for conf in ("wrong", "plain"):  # a wrong password; plain TCP to the TLS port
            started = time.monotonic()
            refused = evaluate(secured[conf], tmp_path / f"{conf}.json", "--domain-id", "7")
            assert refused.returncode == 2, refused.stderr[-3000:]
            lines = refused.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("snce-nav evaluate: error: ") and \
                str(secured["port"]) in lines[0], refused.stderr
            assert time.monotonic() - started < 40 and not (tmp_path / f"{conf}.json").exists()
        assert serve.poll() is None
    finally:
        serve.send_signal(2)
        serve.wait(timeout=30)


def test_zenoh_flags_without_the_zenoh_backend_are_refused():
    run = subprocess.run([*CLI, "evaluate", "--domain-id", "3", "--episodes", "1", "--no-progress"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--zenoh-config and --domain-id go with --backend zenoh" in run.stderr


def _args(**kw) -> argparse.Namespace:
    base = {"listen": None, "zenoh_config": None, "allow_remote": True, "policy": None}
    return argparse.Namespace(**{**base, **kw})


def test_allow_remote_without_protection_warns_what_is_exposed(tmp_path, capsys):
    """The warning comes from the config the serve opens (checked before anything binds)."""
    from snce_nav.cli.serve import warn_if_exposed

    warn_if_exposed(_args(listen="tcp/0.0.0.0:7447"), "batched")
    line = capsys.readouterr().out.strip()
    assert line.startswith("warning: ") and "\n" not in line
    for part in ("tcp/0.0.0.0:7447", "crowd/state and episode/status", "crowd/reset", "publish cmd_vel",
                 "any other key"):
        assert part in line, line
    warn_if_exposed(_args(listen="tcp/0.0.0.0:7447", policy="orca"), "ros")
    line = capsys.readouterr().out
    assert "odom and crowd/markers" in line and "cmd_vel" not in line  # placement a: nothing to drive
    warn_if_exposed(_args(listen="tcp/127.0.0.1:7447"), "batched")  # loopback: nothing to say
    assert capsys.readouterr().out == ""
    creds = tmp_path / "credentials.txt"
    creds.write_text("a:b\n")
    conf = tmp_path / "usrpwd.json5"
    conf.write_text(json.dumps({"transport": {"auth": {"usrpwd": {"dictionary_file": str(creds)}}}}))
    warn_if_exposed(_args(listen="tcp/0.0.0.0:7447", zenoh_config=conf), "batched")
    assert capsys.readouterr().out == ""
    mtls = tmp_path / "mtls.json5"
    mtls.write_text(json.dumps({"transport": {"link": {"tls": {"enable_mtls": True}}}}))
    config = session_config(mode="router", listen=["tls/0.0.0.0:7447", "tcp/0.0.0.0:7448"], config_file=mtls,
                            allow_remote=True)
    assert unprotected_endpoints(config, "router") == ["tcp/0.0.0.0:7448"]  # TLS without mTLS protects nothing
