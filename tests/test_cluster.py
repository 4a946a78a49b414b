"""Multi-process Monte Carlo on jax.distributed (two local CPU processes, coordinator on localhost):
the same samples as one process, resumption after a kill, and one clear line when a process is
missing or dies."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from legjax.cluster import ClusterOptions
from legjax.io import temporaries
from legjax.mc import main
from legjax.supervisor import explain

# 400 smc rollouts of 5 s in chunks of 4 (100 chunks): a second or two of work, long enough to
# be killed mid-way, with a plant mismatch so that every sample draws its own plant.
STUDY = ["--scheme", "smc", "--n", "400", "--T", "5", "--chunk", "4", "--mismatch", "0.1", "--seed", "3", "--quiet"]
RUN_FIELDS = ("command", "processes", "devices", "elapsed_s", "resumed_chunks")  # how it ran, not what it computed


def _env(devices: int) -> dict:
    suite = os.environ.get("XLA_FLAGS", "")  # conftest's settings; the device count is the user's to set
    return {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": f"{suite} --xla_force_host_platform_device_count={devices}"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _mc(args, devices=1, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "legjax.mc", *args], env=_env(devices), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kwargs)  # fmt: skip


def _processes(out, n=2, port=None, extra=()):
    port = port or _free_port()
    cluster = ["--coordinator", f"localhost:{port}", "--num-processes", str(n), *extra]
    return [_mc([*STUDY, "--out", str(out), *cluster, "--process-id", str(i)]) for i in range(n)]


def _finish(proc, timeout=240):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def _what_it_computed(out):
    summary = json.loads((out / "summary.json").read_text())
    samples = np.load(out / "samples.npz")
    return {k: v for k, v in summary.items() if k not in RUN_FIELDS}, {name: samples[name] for name in samples.files}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The study run at once by one process on two host devices (the others run it on two processes
    of one device each, and resume it on one device)."""
    out = tmp_path_factory.mktemp("reference") / "mc"
    code, _, err = _finish(_mc([*STUDY, "--out", str(out)], devices=2))
    assert code == 0, err
    return _what_it_computed(out)


def _assert_same(got, want):
    assert got[0] == want[0]  # summary.json, every statistic and option, to the last digit
    assert set(got[1]) == set(want[1])
    for name in want[1]:
        np.testing.assert_array_equal(got[1][name], want[1][name], err_msg=name)  # bit for bit


def test_two_processes_give_the_one_process_result(tmp_path, reference):
    out = tmp_path / "mc"
    procs = _processes(out)
    results = [_finish(p) for p in procs]
    for code, _, err in results:
        assert code == 0, err
    assert results[1][1] == "" and results[1][2] == ""  # process 1 says nothing; process 0 writes and reports
    summary = json.loads((out / "summary.json").read_text())
    assert summary["processes"] == 2 and len(summary["devices"]) == 2
    _assert_same(_what_it_computed(out), reference)
    assert sorted(p.name for p in out.iterdir()) == ["bands.png", "histograms.png", "samples.npz", "study.json", "summary.csv", "summary.json"]


def _chunk_files(out):
    return sorted((out / "chunks").glob("chunk-*.npz")) if (out / "chunks").is_dir() else []


def _wait_for_chunks(out, count, procs, first=None, timeout=120):
    deadline = time.monotonic() + timeout
    while len(_chunk_files(out)) < count or (first is not None and not first.exists()):
        assert all(p.poll() is None for p in procs), "a process ended before it was to be killed"
        assert time.monotonic() < deadline, "no chunk files appeared"
        time.sleep(0.01)


def test_a_process_that_dies_stops_the_other_with_one_line_and_the_study_resumes(tmp_path, reference):
    """Process 1 is frozen (SIGSTOP, supervisor and worker, at whatever it was doing: computing or
    writing a chunk) while both compute, so that no connection closes and only its missing
    heartbeats tell: process 0 stops when the heartbeat timeout has passed, not before and not at
    the end of the study, with one line; only whole files are left, and one process on one device
    resumes the study to the bits of the uninterrupted run."""
    out = tmp_path / "mc"
    heartbeat = 3
    procs = _processes(out, extra=["--heartbeat-timeout", str(heartbeat)])
    # Chunks go round-robin: process 1's first is chunk 1 (samples 4-8); once it is on disk, both compute.
    _wait_for_chunks(out, 4, procs, first=out / "chunks" / "chunk-d000-000000004-000000008.npz")
    os.killpg(procs[1].pid, signal.SIGSTOP)
    frozen = time.monotonic()
    code, stdout, err = _finish(procs[0])
    stopped = time.monotonic() - frozen
    os.killpg(procs[1].pid, signal.SIGKILL)
    procs[1].communicate()
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert lines[0].startswith("python -m legjax.mc: error: process 0 of 2: "), lines[0]
    assert "process 1 stopped sending heartbeats for 3 s" in lines[0], lines[0]
    # The heartbeat timeout (the message above), not the study's end (summary.json below). XLA's
    # coordination agent sends a heartbeat every half timeout, so the last one can precede the
    # freeze by up to 1.5 s (measured 2.4 s after it with three test workers on two cores); the
    # service polls them, so up to about twice the timeout after.
    assert heartbeat / 2 - 0.5 < stopped < 2 * heartbeat + 5, stopped
    assert not (out / "summary.json").exists()
    on_disk = _chunk_files(out)
    assert 4 <= len(on_disk) < 100
    # No half-written file under a chunk's name: every one loads whole. The killed process may leave
    # the one temporary it was writing (SIGKILL can land mid-write); the resume below removes it.
    for path in on_disk:
        with np.load(path) as chunk:
            assert all(chunk[name].size >= 0 for name in chunk.files), path  # reading each array fails on a truncated file
    assert temporaries(out) == [] and len(temporaries(out / "chunks")) <= 1

    code, _, err = _finish(_mc(["--resume", str(out), "--quiet"], devices=1))
    assert code == 0, err
    got = _what_it_computed(out)
    _assert_same(got, reference)
    assert json.loads((out / "summary.json").read_text())["resumed_chunks"] == len(on_disk)
    assert not (out / "chunks").exists()  # samples.npz holds them all now


def test_a_process_that_never_joins_stops_the_other_with_one_line(tmp_path):
    out = tmp_path / "mc"
    started = time.monotonic()
    proc = _mc([*STUDY, "--out", str(out), "--coordinator", f"localhost:{_free_port()}", "--num-processes", "2",
                "--process-id", "0", "--join-timeout", "2"])  # fmt: skip
    code, _, err = _finish(proc)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert "process 0 of 2: not every process joined within --join-timeout 2 s" in lines[0]
    assert 2 < time.monotonic() - started < 2 + 30  # its join timeout (measured 10 s with the start-up), not the default 300 s
    assert not out.exists() or list(out.iterdir()) == []


# --- the supervisor's reading of JAX's fatal errors (the texts JAX 0.10 writes) ---

HEARTBEATS = """E1215 14:03:19.723393   26006 coordination_service.cc:1549] [944] Use error polling to propagate the following error to all tasks: UNAVAILABLE: The following tasks are unhealthy (stopped sending heartbeats):
1
F1215 14:03:19.724271   26017 client.h:80] Terminating process because the JAX distributed service detected fatal errors. This most likely indicates that another task died; see the other task logs for more details. Disable Python buffering, i.e. `python -u`, to be sure to see all the previous output. absl::Status: UNAVAILABLE: The following tasks are unhealthy (stopped sending heartbeats):
1
The tasks have crashed. Check the task logs for an earlier error, or scheduler events (e.g. preemption, eviction) to debug further.
*** Check failure stack trace: ***
    @     0x7f8491440634  absl::lts_20260107::log_internal::LogMessage::SendToLog()
"""
LEADER = """F1215 14:06:00.641417   26667 client.h:80] Terminating process because the JAX distributed service detected fatal errors. This most likely indicates that another task died; see the other task logs for more details. absl::Status: UNAVAILABLE: Failed to send RPC to coordination service. Either the leader task was preempted/died/restarted unexpectedly or this task is experiencing network issues.
*** Check failure stack trace: ***
"""
REGISTER = """F1215 14:03:10.956110   25865 client.h:80] Terminating process because the JAX distributed service detected fatal errors. absl::Status: DEADLINE_EXCEEDED: Deadline Exceeded

RPC: /xla.coordination.CoordinationService/RegisterTask
*** Check failure stack trace: ***
"""


@pytest.mark.parametrize("log,expected", [
    (HEARTBEATS, "process 1 stopped sending heartbeats for 7 s"),
    (LEADER, "lost the coordinator (process 0 died or cannot be reached)"),
    (REGISTER, "not every process joined within --join-timeout 9 s"),
    ("F1215 14:06:00.641417   26667 client.h:80] something new\n", "the JAX runtime stopped this process: something new"),
    ("", "the worker was killed by SIGKILL"),
], ids=["heartbeats", "leader", "join", "other", "no log"])  # fmt: skip
def test_the_supervisor_names_what_stopped_the_worker(log, expected):
    signum = signal.SIGKILL if not log else signal.SIGABRT
    assert expected in explain(log, signum, ClusterOptions(join_timeout=9, heartbeat_timeout=7))


BAD = [
    (["--process-id", "2", "--num-processes", "2", "--coordinator", "localhost:1234"], "--process-id 2 must be below --num-processes 2"),
    (["--num-processes", "2", "--process-id", "0"], "needs --coordinator as well"),
    (["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"], "must read HOST:PORT"),
    (["--distributed", "--heartbeat-timeout", "0"], "--heartbeat-timeout 0 must be a positive number of seconds"),
    (["--resume", "nowhere"], "--resume 'nowhere' is not a directory"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_cluster_options_exit_2_with_one_line(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    scheme = [] if "--resume" in argv else ["--scheme", "smc"]
    assert main([*scheme, *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m legjax.mc: error: ") and message in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_resume_refuses_new_options_and_finished_studies(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["--scheme", "smc", "--n", "2", "--T", "0.5", "--chunk", "2", "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["--resume", str(out), "--n", "4"]) == 2
    assert "--resume takes the study's options from its study.json; drop ['--n']" in capsys.readouterr().err
    assert main(["--resume", str(out)]) == 2
    assert "the study there is finished (summary.json)" in capsys.readouterr().err


SHARED_ROWS = """
import sys
import numpy as np
from legjax import cluster
from legjax.tuning.population import shared_rows
cluster.initialize(cluster.ClusterOptions(sys.argv[1], 2, int(sys.argv[2]), join_timeout=60, heartbeat_timeout=10))
seen = []
def fn(rows):
    seen.append(np.asarray(rows).tolist())
    return {"square": rows ** 2, "row": rows}
out = shared_rows(fn, np.arange(5.0)[:, None])
print(repr((seen, out["square"].ravel().tolist(), out["row"].ravel().tolist())))
"""


def test_the_population_is_shared_out_over_processes_and_gathered_in_order():
    """shared_rows, as the tuner's population uses it: process p computes block p (the last
    padded), every process gets every row's result in order."""
    address = f"localhost:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-c", SHARED_ROWS, address, str(i)], env=_env(1), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]  # fmt: skip
    results = [_finish(p, timeout=120) for p in procs]
    for code, _, err in results:
        assert code == 0, err
    (seen0, squares0, rows0), (seen1, squares1, rows1) = (eval(out.strip().splitlines()[-1]) for _, out, _ in results)
    assert seen0 == [[[0.0], [1.0], [2.0]]] and seen1 == [[[3.0], [4.0], [4.0]]]  # blocks of 3, the last padded
    assert squares0 == squares1 == [0.0, 1.0, 4.0, 9.0, 16.0]
    assert rows0 == rows1 == [0.0, 1.0, 2.0, 3.0, 4.0]
