"""`aoi-trace sweep` over TLS (issue 14, item 10): a real Dask scheduler and worker on 127.0.0.1 that accept
TLS only, with certificates made here by the openssl command; and the plain or certificate-less clients
they refuse, each in one sentence with exit status 2."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from logs import scheduler_address, stop_cluster

from aoi_trace.analysis.report import analyze_log
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl command makes the certificates")

SWEEP = """
slots = 20000
seeds = [5]
[base]
A = 0.9
[grid]
channel = ["geometric:p=0.3"]
policy = ["zero-wait", "optimal"]
"""


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_certificates(where: Path) -> dict[str, Path]:
    """A certificate authority and one certificate for 127.0.0.1 signed by it (scheduler, worker and client)."""
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=aoi-trace test CA", cwd=where)  # fmt: skip
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "key.pem", "-out", "req.csr", "-subj", "/CN=127.0.0.1",
             cwd=where)  # fmt: skip
    (where / "san.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", "req.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out",
             "cert.pem", "-days", "2", "-extfile", "san.cnf", cwd=where)  # fmt: skip
    return {"ca": where / "ca.pem", "cert": where / "cert.pem", "key": where / "key.pem"}


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """A scheduler started with --protocol tls and one single-threaded worker, both with the certificates."""
    tmp = tmp_path_factory.mktemp("tls")
    files = make_certificates(tmp)
    tls = ["--tls-ca-file", str(files["ca"]), "--tls-cert", str(files["cert"]), "--tls-key", str(files["key"])]
    sched_file = tmp / "scheduler.json"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--protocol", "tls", "--host", "127.0.0.1",
             "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file), *tls],
            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    try:
        address = scheduler_address(sched_file, procs[0])
        assert address.startswith("tls://127.0.0.1:")
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--host", "127.0.0.1", "--nthreads",
                 "1", "--no-dashboard", "--no-nanny", *tls],
                env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )
        )  # fmt: skip
        yield {"address": address, **{k: str(v) for k, v in files.items()}}
    finally:
        stop_cluster(procs[0], procs[1:])


def _flags(c: dict[str, str]) -> list[str]:
    return ["--tls-ca", c["ca"], "--tls-cert", c["cert"], "--tls-key", c["key"]]


def test_a_sweep_runs_over_tls_and_gives_what_a_local_record_gives(
    tls_cluster: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    spec = tmp_path / "sweep.toml"
    spec.write_text(SWEEP)
    out = tmp_path / "results.parquet"
    argv = ["sweep", str(spec), "-o", str(out), "--scheduler", tls_cluster["address"], "--timeout", "60", "--json"]
    assert main([*argv, *_flags(tls_cluster)]) == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    assert summary["ran"] == 2 and summary["failed"] == 0
    import pandas as pd  # imported here: pandas takes a second

    rows = pd.read_parquet(out).set_index("policy")
    assert rows["error"].isna().all()
    # the worker's numbers are those of the same run recorded and analyzed here
    for policy in ("zero-wait", "optimal"):
        cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.3", "policy": policy})
        log = tmp_path / f"{policy}.mcap"
        record(cfg, out=log, slots=20_000, seed=5)
        here = analyze_log(log).time_avg_sq_error
        assert rows.loc[policy, "time_avg_sq_error"] == pytest.approx(here.mean, rel=1e-12)
        assert rows.loc[policy, "time_avg_sq_error_ci95_low"] == pytest.approx(here.ci95_low, rel=1e-12)


def _one_sentence(err: str) -> str:
    assert err.startswith("aoi-trace: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_a_plain_tcp_client_is_refused_by_a_tls_only_scheduler_in_one_sentence(
    tls_cluster: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    spec = tmp_path / "sweep.toml"
    spec.write_text(SWEEP)
    plain = tls_cluster["address"].replace("tls://", "tcp://")
    assert main(["sweep", str(spec), "-o", str(tmp_path / "r.parquet"), "--scheduler", plain, "--timeout", "10"]) == 2
    err = _one_sentence(capsys.readouterr().err)
    assert f"the Dask scheduler at {plain} closed the plain tcp:// connection: it accepts TLS only" in err
    assert not (tmp_path / "r.parquet").exists()
    # its tls:// address without certificates (and none in Dask's configuration)
    argv = ["sweep", str(spec), "-o", str(tmp_path / "r.parquet"), "--scheduler", tls_cluster["address"]]
    assert main([*argv, "--timeout", "10"]) == 2
    assert "speaks TLS and no certificates are given" in _one_sentence(capsys.readouterr().err)


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--scheduler", "tcp://127.0.0.1:1"], "are for a scheduler at a tls:// address"),
        ([], "and no --scheduler is not one"),
    ],
)
def test_tls_flags_need_a_tls_scheduler(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, extra: list[str], match: str
) -> None:
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    spec = tmp_path / "sweep.toml"
    spec.write_text(SWEEP)
    pem = tmp_path / "x.pem"
    pem.write_text("not read\n")
    flags = ["--tls-ca", str(pem), "--tls-cert", str(pem)]
    assert main(["sweep", str(spec), "-o", str(tmp_path / "r.parquet"), *flags, *extra]) == 2
    assert match in _one_sentence(capsys.readouterr().err)


def test_tls_files_must_be_readable_and_come_as_ca_and_cert(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "sweep.toml"
    spec.write_text(SWEEP)
    base = ["sweep", str(spec), "-o", str(tmp_path / "r.parquet"), "--scheduler", "tls://127.0.0.1:1"]
    assert main([*base, "--tls-ca", str(tmp_path / "missing.pem"), "--tls-cert", str(spec)]) == 2
    assert "cannot read the --tls-ca file" in _one_sentence(capsys.readouterr().err)
    assert main([*base, "--tls-cert", str(spec)]) == 2
    assert "TLS needs --tls-ca and --tls-cert" in _one_sentence(capsys.readouterr().err)
