"""Reliability classes of docs/faults.md ("Classes of abuse"): real-time safety, isolation,
crash safety, resources. Each test starts scripts/sil.sh as a user would."""

from __future__ import annotations

import fcntl
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_faults_sil import (
    EXE,
    SIL,
    finish,
    node_pid,
    pids_with,
    start_sil,
    wait_flying,
    wait_for,
)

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


# ----------------------------------------------------------------------------- isolation
def _lowest_unlocked_domain(lo: int = 20, hi: int = 121) -> int:
    """The domain an automatic sil.sh would take now (its lock file is free)."""
    for d in range(lo, hi):
        with open(f"/tmp/balloon-ros-domain-{d}.lock", "w") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue
            return d
    raise RuntimeError("no free ROS domain")


def _first_line(p: subprocess.Popen, log: Path, pattern: str) -> str:
    wait_for(lambda: re.search(pattern, log.read_text()), 60, pattern, p)
    return re.search(pattern, log.read_text()).group(0)


def test_an_explicit_domain_is_locked_like_an_automatic_one(tmp_path):
    """Defect 1: a run with --domain-id D holds D; a second explicit D is refused in one line
    (exit 2, nothing written), and an automatic run does not take D."""
    d = _lowest_unlocked_domain()
    a = start_sil(tmp_path / "a", "--duration", "60", "--domain-id", str(d), log=tmp_path / "a.log")
    c = None
    try:
        _first_line(a, tmp_path / "a.log", r"ROS_DOMAIN_ID=\d+")
        r = subprocess.run(
            [str(SIL), "--domain-id", str(d), "--out", str(tmp_path / "b")],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 2 and f"ROS domain {d} is in use by another run" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "b").exists()
        c = start_sil(tmp_path / "c", "--duration", "60", log=tmp_path / "c.log")
        got = _first_line(c, tmp_path / "c.log", r"ROS_DOMAIN_ID=\d+")
        assert got != f"ROS_DOMAIN_ID={d}"
    finally:
        for p in (a, c):
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
                finish(p, 90)


ROGUE = """
import sys, time, rclpy
from balloon_msgs.msg import ActuatorCommand
rclpy.init()
node = rclpy.create_node("rogue")
pub = node.create_publisher(ActuatorCommand, "/actuator/command", 10)
print("publishing", flush=True)
while True:
    pub.publish(ActuatorCommand())
    time.sleep(0.1)
"""


def test_a_foreign_publisher_on_the_control_path_stops_the_run_without_release(tmp_path):
    """Another flight or tool publishing /actuator/command in the run's domain: the run stops
    within seconds, names it (the node 'rogue'), releases nothing and writes no result."""
    run, log = tmp_path / "run", tmp_path / "sil.log"
    d = _lowest_unlocked_domain(150, 230)
    p = start_sil(run, "--duration", "300", "--seed", "3", "--domain-id", str(d), log=log)
    rogue = None
    try:
        wait_for(lambda: "flying" in log.read_text(), 120, "the graph to fly", p)
        env = dict(os.environ, ROS_DOMAIN_ID=str(d), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        rogue = subprocess.Popen(
            [sys.executable, "-c", ROGUE], env=env, stdout=subprocess.PIPE, text=True
        )
        assert finish(p, 120) == 1
    finally:
        if rogue is not None:
            rogue.kill()
            rogue.wait(10)
        if p.poll() is None:
            finish(p, 1)
    text = log.read_text()
    assert re.search(r"FOREIGN PUBLISHER \(\w+\): /actuator/command has 2 publishers", text), text
    assert "/rogue [" in text and "not a result" in text
    assert not (run / "metrics.json").exists() and not (run / "report").exists()
    rel = [ln for f in (run / "logs").glob("*.log") for ln in f.read_text().splitlines()]
    assert not [ln for ln in rel if "RELEASE at" in ln]


# ----------------------------------------------------------------------------- crash safety
def _run_pids(run: Path) -> list[int]:
    return pids_with(str(run))


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGHUP, signal.SIGQUIT], ids=str)
def test_killing_sil_sh_leaves_no_orphan_and_a_readable_bag(tmp_path, sig):
    """SIGKILL, SIGHUP (a closed terminal) or SIGQUIT of sil.sh alone: every node of the run is
    gone within 2 s (SIGKILL: each node gets SIGINT from the kernel when its parent dies); the
    recorder got SIGINT, not SIGKILL; the bag opens as a prefix of the flight, after one
    ``balloon repair`` at most."""
    run, log = tmp_path / "run", tmp_path / "sil.log"
    p = start_sil(run, "--duration", "120", "--seed", "3", "--no-analysis", log=log)
    try:
        wait_flying(run, log, p)
        os.kill(p.pid, sig)
        code = finish(p, 60)
        t_exit = time.monotonic()
        while _run_pids(run) and time.monotonic() - t_exit < 2.0:
            time.sleep(0.05)
        assert not _run_pids(run), f"orphans 2 s after sil.sh exited: {_run_pids(run)}"
    finally:
        if p.poll() is None:
            finish(p, 1)
    if sig == signal.SIGKILL:
        assert code == -signal.SIGKILL
    else:
        assert code == 128 + sig and f"interrupted (SIG{sig.name[3:]})" in log.read_text()
    rec = (run / "logs" / "recorder.log").read_text()
    assert "closed " in rec, rec[-2000:]  # the recorder drained and closed its bag
    r = subprocess.run(["balloon", "repair", str(run / "bag")], capture_output=True, text=True)
    assert r.returncode == 0 and "nothing to repair" in r.stdout, r.stdout + r.stderr
    import numpy as np

    from balloon_tools.bag import read_bag

    steps = np.round(np.asarray(read_bag(run / "bag")["/plant/state"]["header.stamp"]) / 0.01)
    steps = np.sort(steps.astype(int))
    assert steps[0] == 0 and np.all(np.diff(steps) == 1) and steps.size > 50
    # its report says the run was cut short, where it ends and why
    r = subprocess.run(
        ["balloon", "analyze", str(run / "bag"), "--out", str(run / "report"), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    cut = json.loads(r.stdout)["cut_short"]
    why = "flying: the run did not end" if sig == signal.SIGKILL else f"by SIG{sig.name[3:]}"
    assert cut["planned_s"] == 120.0 and cut["end_s"] < 120.0 and why in cut["why"], cut
    assert "cut short: the flight ends at" in (run / "report" / "report.html").read_text()


# ----------------------------------------------------------------------------- paths, resources
def test_relative_paths_are_the_callers(tmp_path):
    """sil.sh works from the repository root; relative --scenario and --out are the caller's."""
    (tmp_path / "s.yaml").write_text("initial: {theta_P_deg: 2.0}\n")
    r = subprocess.run(
        [
            str(SIL),
            "--scenario",
            "s.yaml",
            "--out",
            "rel",
            "--duration",
            "1",
            "--seed",
            "3",
            "--rt-priority",
            "0",
            "--no-analysis",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "rel" / "bag" / "metadata.yaml").is_file()
    assert "theta_P_deg" in (tmp_path / "rel" / "params" / "run.json").read_text()


def _can_mount_tmpfs(where: Path) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(where)])
    return r.returncode == 0


def test_a_full_disk_stops_the_run_at_once_with_the_cause(tmp_path):
    """A bag on a full filesystem: the recorder stops at once (exit 4) naming the cause, sil.sh
    stops the graph and exits 1 with that line; no metrics.json is left."""
    disk = tmp_path / "disk"
    if not _can_mount_tmpfs(disk):
        pytest.skip("cannot mount a small tmpfs here")
    try:
        r = subprocess.run(
            [str(SIL), "--duration", "120", "--seed", "3", "--out", str(disk / "run")],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 1, r.stdout + r.stderr
        assert "node 'recorder' exited during the run: cannot write the bag" in r.stderr
        assert "No space left on device" in r.stderr, r.stderr
        assert not (disk / "run" / "metrics.json").exists()
        plant = (disk / "run" / "logs" / "plant.log").read_text()
        assert "DONE: 120.00 s" not in plant  # stopped, not flown to its end
    finally:
        subprocess.run(["umount", "-l", str(disk)])
