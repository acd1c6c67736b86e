"""The Ray backend (``--backend ray``): the same rows as this process and ``--workers 2``.

The test starts its own Ray cluster of one head node with two worker CPUs (``ray start --head
--block`` in a process group of its own, with a temporary directory), connects to it by address
and ends it by that process group's id. Skipped when the Ray extra is not installed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from dgshield.evaluation import compare
from dgshield.runlog import RunLog
from games import scenario as make_scenario

SCENARIO = "crossing-18d"
EGOS = ["lane-keep"]
OPPONENTS = ["noisily-rational", "random"]
TRIALS = 10
SKIP_REASON = 'the Ray extra is not installed (pip install -e ".[ray]")'


def _results(rows) -> list[dict]:
    """The result part of rows: everything but where and how long they ran."""
    return [{k: v for k, v in row.as_dict().items() if k not in ("timing", "backend")}
            for row in rows]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """The address of a fresh two-CPU Ray cluster (the first Ray evaluation connects this
    process to it, as ``--ray-address`` does)."""
    ray = pytest.importorskip("ray", reason=SKIP_REASON)
    tmp = tmp_path_factory.mktemp("ray")
    port = _free_port()
    ray_cli = Path(sys.executable).with_name("ray")
    out = tmp / "head.log"
    # On some machines Ray 2.61's default authentication mode is token (seen on 2026-12-21), and
    # ray start then refuses to start without ~/.ray/auth_token; ray.init of a local instance
    # creates that file by itself, so do what it does (a no-op when the file exists)
    subprocess.run([str(ray_cli), "get-auth-token", "--generate"], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    with open(out, "w") as fh:
        head = subprocess.Popen(
            [str(ray_cli), "start", "--head", "--block", "--num-cpus=2", f"--port={port}",
             "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={tmp / 't'}"],
            stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while "Ray runtime started" not in out.read_text():
            if head.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"ray start --head did not come up:\n{out.read_text()[-3000:]}")
            time.sleep(0.5)
        yield f"127.0.0.1:{port}"
    finally:
        if ray.is_initialized():
            ray.shutdown()
        _end(head)


def _end(head: subprocess.Popen) -> None:
    """End the head and the processes it started (its own process group, by id)."""
    if head.poll() is None:
        head.send_signal(signal.SIGINT)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(head.pid, signal.SIGKILL)  # what the head left behind in its group
    except ProcessLookupError:
        pass
    head.wait(timeout=30)


def _rows(**options):
    rows, _ = compare(make_scenario(SCENARIO), EGOS, OPPONENTS, trials=TRIALS, seed=3,
                      progress=False, **options)
    return rows


@pytest.fixture(scope="module")
def local_rows():
    return _rows()


def test_ray_rows_equal_local_and_worker_rows(ray_cluster, local_rows):
    import ray

    workers = _rows(workers=2)
    on_ray = _rows(backend="ray", ray_address=ray_cluster)
    assert ray.cluster_resources()["CPU"] == 2  # the fixture's cluster, joined by address
    assert [r.backend for r in local_rows] == ["local"] * 2
    assert [r.backend for r in workers] == ["workers=2"] * 2
    (where,) = {r.backend for r in on_ray}  # ray:HOST:PORT, the host as the cluster sees it
    assert where.startswith("ray:") and where.endswith(":" + ray_cluster.split(":")[1])
    assert [r.trials for r in on_ray] == [TRIALS, TRIALS]
    assert _results(on_ray) == _results(local_rows)
    assert _results(workers) == _results(local_rows)


def test_ray_appends_chunks_and_resumes_a_run(ray_cluster, local_rows, tmp_path):
    path = tmp_path / "run.log.jsonl"
    log = RunLog.open(path, command="test", config={"trials": TRIALS})
    rows = _rows(backend="ray", ray_address=ray_cluster, log=log, chunk=4)
    assert _results(rows) == _results(local_rows)
    lines = path.read_text().splitlines()
    chunks = [json.loads(line) for line in lines[1:]]
    # two cells of 10 trials in chunks of 4: 3 chunks each, every position once
    assert len(chunks) == 6
    for cell in {c["cell"] for c in chunks}:
        positions = sorted(p for c in chunks if c["cell"] == cell for p in c["positions"])
        assert positions == list(range(TRIALS))
    # interrupted after the first chunk of the first cell: resuming on Ray runs the rest
    first = chunks[0]["cell"]
    kept = [lines[0]] + [line for line, c in zip(lines[1:], chunks, strict=True)
                         if c["cell"] == first][:1]
    path.write_text("\n".join(kept) + "\n")
    resumed_log = RunLog.open(path, command="test", config={"trials": TRIALS}, resume=True)
    resumed = _rows(backend="ray", ray_address=ray_cluster, log=resumed_log, chunk=4)
    assert _results(resumed) == _results(local_rows)
    assert len(path.read_text().splitlines()) == 1 + 6


def test_cli_ray_backend_starts_its_own_instance(ray_cluster, local_rows, tmp_path):
    """Without --ray-address the command starts a Ray instance of --workers CPUs (not the
    cluster of the fixture, which ``ray.init()`` would otherwise join)."""
    out = tmp_path / "rows.json"
    # the instance's files in a short folder of its own (Ray's socket paths are limited in
    # length), not in /tmp/ray
    ray_tmp = tempfile.mkdtemp(prefix="dgray")
    try:
        done = subprocess.run(
            [sys.executable, "-m", "dgshield.cli", "compare", "--scenario", SCENARIO,
             "--ego", ",".join(EGOS), "--opponent", ",".join(OPPONENTS), "--trials",
             str(TRIALS), "--seed", "3", "--backend", "ray", "--workers", "2", "--no-progress",
             "--json", str(out)], capture_output=True, text=True, timeout=300,
            env={**os.environ, "RAY_TMPDIR": ray_tmp})
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = json.loads(out.read_text())
    assert [r.pop("backend") for r in rows] == ["ray", "ray"]
    for r in rows:
        r.pop("timing")
    assert rows == _results(local_rows)


def test_backend_arguments_are_checked():
    scenario = make_scenario(SCENARIO)
    with pytest.raises(ValueError, match="backend: expected one of"):
        compare(scenario, EGOS, OPPONENTS, trials=2, seed=0, backend="dask", progress=False)
    with pytest.raises(ValueError, match="ray_address: expected backend 'ray'"):
        compare(scenario, EGOS, OPPONENTS, trials=2, seed=0, ray_address="auto",
                progress=False)


def test_a_missing_ray_says_how_to_install_it(monkeypatch, capsys):
    from dgshield.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ImportError, match=r'pip install -e "\.\[ray\]"'):
        compare(make_scenario(SCENARIO), EGOS, OPPONENTS, trials=2, seed=0, backend="ray",
                progress=False)
    code = main(["compare", "--scenario", SCENARIO, "--trials", "2", "--backend", "ray",
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert 'dgshield compare: error: --backend ray' in err and 'pip install -e ".[ray]"' in err


def test_a_folder_named_ray_is_not_taken_for_ray(monkeypatch, tmp_path):
    (tmp_path / "ray").mkdir()  # what Ray leaves in /tmp: a namespace package when on the path
    monkeypatch.delitem(sys.modules, "ray", raising=False)
    monkeypatch.setattr(sys, "path", [str(tmp_path)] + [p for p in sys.path if "site-packages"
                                                        not in p])
    with pytest.raises(ImportError, match="without ray.init"):
        compare(make_scenario(SCENARIO), EGOS, OPPONENTS, trials=2, seed=0, backend="ray",
                progress=False)


def test_importing_the_application_does_not_import_ray():
    code = ("import sys\nimport dgshield, dgshield.cli, dgshield.evaluation, dgshield.runlog\n"
            "import dgshield.commands.compare, dgshield.commands.table2\n"
            "print('ray' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, timeout=120)
    assert done.stdout.strip() == "False"


def test_a_local_instance_runs_its_workers_at_the_drivers_priority(tmp_path):
    """Ray starts workers at niceness 15 by default; the instance ``--backend ray`` starts for
    itself runs them at the driver's (0 here), like ``--workers`` processes."""
    pytest.importorskip("ray")
    ray_tmp = tempfile.mkdtemp(prefix="dgray")
    code = ("import os, ray\n"
            "from dgshield.ray_runner import _connect\n"
            "_connect(ray, None, 1)\n"
            "print('niceness', ray.get(ray.remote(lambda: os.nice(0)).remote()), os.nice(0))\n"
            "ray.shutdown()\n")
    try:
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=180, env={**os.environ, "RAY_TMPDIR": ray_tmp})
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert done.returncode == 0, done.stderr[-3000:]
    worker, driver = done.stdout.split("niceness")[-1].split()
    assert worker == driver
