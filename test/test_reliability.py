"""Reliability classes of docs/faults.md ("Classes of abuse"): real-time safety, isolation,
crash safety, resources. Each test starts scripts/sil.sh as a user would."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from test_faults_sil import EXE, finish, node_pid, start_sil, wait_for

SCHED_OTHER, SCHED_FIFO = 0, 1


def _fifo_permitted() -> bool:
    return subprocess.run(["chrt", "-f", "10", "true"], capture_output=True).returncode == 0


def _policy(tid_dir: Path) -> int:
    """Scheduling policy of a process or thread (field 41 of /proc/.../stat)."""
    return int((tid_dir / "stat").read_text().rsplit(")", 1)[1].split()[38])


def _thread_policies(pid: int) -> list[int]:
    out = []
    for t in Path(f"/proc/{pid}/task").iterdir():
        try:
            out.append(_policy(t))
        except (OSError, IndexError):
            pass  # the thread ended
    return out


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(e.decode().split("=", 1) for e in raw if b"=" in e)


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO not permitted here")
def test_realtime_nodes_start_on_the_normal_scheduler_with_blas_pinned(tmp_path):
    """``--rt-priority``: every chain node does its start-up (gains design, the plant's expm)
    on the normal scheduler and then runs SCHED_FIFO, with one BLAS thread (OpenBLAS workers
    spin-wait: under SCHED_FIFO two runs started together never became ready)."""
    run, log = tmp_path / "run", tmp_path / "sil.log"
    p = start_sil(run, "--duration", "20", "--seed", "3", "--rt-priority", "10", log=log)
    try:
        wait_for(lambda: (run / "logs" / "plant.log").is_file(), 60, "the plant's log", p)
        plant = None
        while plant is None or "flying" not in log.read_text():
            assert p.poll() is None, log.read_text()
            time.sleep(0.02)
            if plant is None:
                try:
                    plant = node_pid(run, "plant")
                except (AssertionError, OSError):
                    continue
            policy = _policy(Path(f"/proc/{plant}"))
            started = "start-up done: SCHED_FIFO 10" in (run / "logs" / "plant.log").read_text()
            assert policy == SCHED_OTHER or started, "plant SCHED_FIFO during its start-up"
        for node in ("plant", "sensors", "controller"):
            pid = node_pid(run, node)
            env = _environ(pid)
            assert env.get("OPENBLAS_NUM_THREADS") == "1" and env.get("OMP_NUM_THREADS") == "1"
            assert set(_thread_policies(pid)) == {SCHED_FIFO}, node
        for node in ("arbiter", "recorder"):
            assert set(_thread_policies(node_pid(run, node))) == {SCHED_OTHER}, node
        os.killpg(p.pid, signal.SIGINT)
        assert finish(p, 90) == 130
    finally:
        if p.poll() is None:
            finish(p, 1)


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO not permitted here")
def test_a_node_started_real_time_with_blas_free_is_refused(ros_env):
    r = subprocess.run(
        ["chrt", "-f", "10", str(EXE["arbiter"])],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "BLAS thread pools free" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    env = dict(ros_env, BALLOON_RT_PRIORITY="10")
    r = subprocess.run([str(EXE["arbiter"])], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "needs OPENBLAS_NUM_THREADS=1" in r.stderr, r.stderr
