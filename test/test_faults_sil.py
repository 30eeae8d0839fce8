"""SIL-level faults: processes killed, restarted, malformed inputs (docs/faults.md).

Every node is its own OS process (scripts/sil.sh, or this file's own launcher for the restart
case). Each test checks that nothing crashes silently (non-zero exit, a message naming the
problem), that no process of the run is left behind, and that what was recorded is readable.
Total on the 2-core machine: about 2.5-3 min (four graph start-ups of ~15-25 s each dominate).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import ROOT

SIL = ROOT / "scripts" / "sil.sh"
EXE = {
    "plant": ROOT / "install/balloon_plant/lib/balloon_plant/plant_node",
    "star_tracker": ROOT / "install/balloon_sensors/lib/balloon_sensors/star_tracker_node",
    "encoder": ROOT / "install/balloon_sensors/lib/balloon_sensors/encoder_node",
    "imu": ROOT / "install/balloon_sensors/lib/balloon_sensors/imu_node",
    "sensors": ROOT / "install/balloon_sensors/lib/balloon_sensors/sensors_node",
    "controller": ROOT / "install/balloon_controller/lib/balloon_controller/controller_node",
    "arbiter": ROOT / "install/balloon_controller/lib/balloon_controller/arbiter_node",
    "recorder": ROOT / "install/balloon_tools/bin/recorder_node",
}


# ----------------------------------------------------------------------------- helpers
def pids_with(fragment: str) -> list[int]:
    """Live processes whose command line contains ``fragment`` (the run directory)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if fragment in cmd and state != "Z":
            out.append(int(d.name))
    return out


def node_pid(run: Path, node: str) -> int:
    """PID of the node's Python process (not a ``setsid`` wrapper) of this run."""
    frag = f"{run}/params/{node}.yaml"
    pids = []
    for p in pids_with(frag):
        argv = Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")
        if not argv[0].endswith(b"setsid") and any(
            a.endswith(EXE[node].name.encode()) for a in argv[:2]
        ):
            pids.append(p)
    assert len(pids) == 1, f"node {node}: processes {pids}"
    return pids[0]


def wait_for(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None):
    t0 = time.monotonic()
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited ({proc.returncode}) while waiting for {what}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timeout ({timeout} s) waiting for {what}")
        time.sleep(0.1)


def _default_signals() -> None:
    # as from a terminal: a suite started under nohup or in the background would hand sil.sh
    # SIGHUP / SIGQUIT ignored, and a shell cannot trap a signal ignored at entry
    for sig in (signal.SIGHUP, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_DFL)


def start_sil(run: Path, *args: str, log: Path) -> subprocess.Popen:
    fh = open(log, "w")
    p = subprocess.Popen(
        [str(SIL), "--out", str(run), *args],
        stdout=fh,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        cwd=ROOT,
        preexec_fn=_default_signals,
    )
    p._fh = fh  # type: ignore[attr-defined]
    return p


def finish(p: subprocess.Popen, timeout: float) -> int:
    try:
        return p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)
        p._fh.close()  # type: ignore[attr-defined]


def assert_no_orphans(run: Path) -> None:
    # sil.sh's EXIT trap SIGKILLs what is left; give the kernel a moment to reap
    deadline = time.monotonic() + 5.0
    while pids_with(str(run)) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = pids_with(str(run))
    assert not left, f"orphaned processes of the run: {left}"


def bag_bytes(run: Path) -> int:
    return sum(f.stat().st_size for f in (run / "bag").glob("*.mcap"))


def wait_flying(run: Path, log: Path | None, proc, nbytes: int = 300_000) -> None:
    """Wait until the graph flies AND the recorder has flushed a few chunks (lock-step progress:
    the first ticks can take seconds on a loaded machine, so a fixed sleep is not enough)."""
    if log is not None:
        wait_for(lambda: "flying" in log.read_text(), 120, "the graph to fly", proc)
    wait_for(lambda: bag_bytes(run) > nbytes, 120, f"{nbytes} bytes flushed to the bag", proc)


def bag_topics_counts(bag: Path) -> dict[str, int]:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {
        t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]
    }


# ----------------------------------------------------------------------------- node killed
def test_controller_killed_midrun_stops_the_run_and_keeps_the_bag(tmp_path):
    """SIGKILL of the controller while flying (sil.sh): sil.sh notices within its 0.2 s poll,
    names the node, stops every other node in order (the recorder with SIGINT: complete bag),
    exits 1, and leaves no process behind."""
    run = tmp_path / "run"
    log = tmp_path / "sil.log"
    p = start_sil(run, "--duration", "30", "--no-analysis", log=log)
    try:
        wait_flying(run, log, p)
        os.kill(node_pid(run, "controller"), signal.SIGKILL)
        t_kill = time.monotonic()
        rc = finish(p, 90)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    text = log.read_text()
    assert rc == 1, text
    assert "node 'controller' exited during the run" in text
    t_exit = time.monotonic() - t_kill
    print(f"sil.sh exited {t_exit:.1f} s after the controller was killed")
    assert t_exit < 60
    assert_no_orphans(run)
    from balloon_tools.bag import is_incomplete, read_bag

    bag = run / "bag"
    assert not is_incomplete(bag), "recorder did not close the bag"
    counts = bag_topics_counts(bag)
    assert counts["/plant/state"] > 100 and counts["/actuator/command"] > 10
    data = read_bag(bag)
    assert "/plant/state" in data


def _sil_config(run: Path, duration: float, *extra: str) -> list[str]:
    subprocess.run(
        [
            "balloon",
            "sil-config",
            "--scenario",
            "nominal",
            "--seed",
            "1",
            "--duration",
            str(duration),
            *extra,
            "--out",
            str(run / "params"),
        ],
        check=True,
        cwd=ROOT,
        capture_output=True,
    )
    return (run / "params" / "nodes.txt").read_text().split()


class _Graph:
    """The nodes of a ``sil-config`` run started by hand (our own launcher, so that one node can
    be killed and restarted): every node but the plant, each up (READY), then the plant."""

    def __init__(self, run: Path, ros_domain: int, nodes: list[str]) -> None:
        self.run, self.nodes = run, nodes
        self.env = dict(
            os.environ,
            ROS_DOMAIN_ID=str(ros_domain),
            ROS_LOG_DIR=str(run / "logs" / "ros"),
            PYTHONUNBUFFERED="1",
        )
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, tag: str = "") -> None:
        self.logs[name + tag] = self.run / "logs" / f"{name}{tag}.log"
        with open(self.logs[name + tag], "w") as fh:
            self.procs[name] = subprocess.Popen(
                [
                    str(EXE[name]),
                    "--ros-args",
                    "--params-file",
                    str(self.run / "params" / f"{name}.yaml"),
                    "-r",
                    f"__node:={name}",
                ],
                env=self.env,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def ready(self, name: str, tag: str = "") -> bool:
        return "READY" in self.logs[name + tag].read_text()

    def start_all(self) -> None:
        for n in self.nodes:
            if n != "plant":
                self.start(n)
        for n in self.nodes:
            if n != "plant":
                wait_for(lambda n=n: self.ready(n), 90, f"{n} READY", self.procs[n])
        self.start("plant")
        wait_for(lambda: self.ready("plant"), 90, "plant READY", self.procs["plant"])

    def stop_others(self) -> dict[str, int]:
        """SIGINT every node but the plant; their exit codes."""
        rcs = {}
        # reverse start order (sensors, controller, arbiter), the recorder last: it drains
        order = [n for n in reversed(self.nodes) if n not in ("plant", "recorder")]
        for n in [*order, "recorder"]:
            if self.procs[n].poll() is None:
                os.killpg(self.procs[n].pid, signal.SIGINT)
            rcs[n] = self.procs[n].wait(30)
        return rcs

    def kill_all(self) -> None:
        for pr in self.procs.values():
            if pr.poll() is None:
                os.killpg(pr.pid, signal.SIGKILL)
                pr.wait(5)


def test_controller_restart_in_lockstep_is_a_fail_stop(tmp_path, ros_domain):
    """Specification (docs/faults.md): in lock-step a controller restart cannot resume (the
    command for the pending tick and the estimator state are lost; the run could no longer equal
    the in-process run), so the run must fail-stop: the plant exits 3 naming the second
    /actuator/command publisher (the restarted controller beside its predecessor, still in the
    DDS graph) or, when it comes up later, the silent /actuator/command within
    ``command_timeout``; the other nodes stop on SIGINT; the
    recorder closes a complete bag. This test kills the controller (SIGKILL), restarts it with the
    same parameters at once, and checks exactly that."""
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    g = _Graph(run, ros_domain, _sil_config(run, 60.0))  # plant command_timeout: 10 s wall
    procs = g.procs
    try:
        g.start_all()
        wait_flying(run, None, procs["plant"])
        procs["controller"].send_signal(signal.SIGKILL)
        procs["controller"].wait(10)
        t_kill = time.monotonic()
        g.start("controller", "-restarted")
        t_ready = None
        while procs["plant"].poll() is None and time.monotonic() - t_kill < 60:
            if t_ready is None and g.ready("controller", "-restarted"):
                t_ready = time.monotonic() - t_kill
            time.sleep(0.1)
        rc_plant = procs["plant"].wait(5)
        t_plant = time.monotonic() - t_kill
        wait_for(lambda: g.ready("controller", "-restarted"), 60, "restarted controller READY")
        rcs = g.stop_others()
    finally:
        g.kill_all()
    plant_log = g.logs["plant"].read_text()
    assert rc_plant == 3, plant_log[-2000:]
    assert "/actuator/command" in plant_log and (
        "controller is silent" in plant_log or "/actuator/command has 2 publishers" in plant_log
    ), plant_log[-2000:]
    print(
        f"plant exited {t_plant:.1f} s after the kill (command_timeout 10 s); restarted "
        f"controller READY after {t_ready} s"
    )
    assert t_plant < 10.0 + 10.0
    # the restarted controller came up (READY) but could not resume the pending tick
    assert rcs["recorder"] == 0
    assert_no_orphans(run)
    from balloon_tools.bag import is_incomplete, read_bag

    bag = next(p.parent for p in run.rglob("metadata.yaml"))
    assert not is_incomplete(bag)
    counts = bag_topics_counts(bag)
    assert counts["/plant/state"] > 100 and counts["/actuator/command"] > 10
    assert "/plant/state" in read_bag(bag)


def test_controller_restart_in_real_time_resumes_and_the_watchdog_holds_the_carriage(
    tmp_path, ros_domain
):
    """Specification (docs/faults.md, D10): in REAL TIME a controller SIGKILLed mid-run and
    restarted resumes: the plant never waits; with no command newer than ``command_watchdog``
    (0.5 s) the emulated stepper driver brakes the carriage to rest and holds it (instead of
    applying the dead controller's last acceleration into an end stop); the restarted controller
    comes up, ticks on its inputs and commands again (the watchdog re-arms); no release happens
    from the kill until the restarted flight software has held the drop window for the dwell."""
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    g = _Graph(run, ros_domain, _sil_config(run, 30.0, "--realtime"))
    procs = g.procs
    try:
        g.start_all()
        time.sleep(6.0)  # real time: ~6 s of flight
        procs["controller"].send_signal(signal.SIGKILL)
        procs["controller"].wait(10)
        g.start("controller", "-restarted")
        wait_for(lambda: g.ready("controller", "-restarted"), 60, "restarted controller READY")
        rc_plant = procs["plant"].wait(90)  # flies to its 30 s of sim time
        rcs = g.stop_others()
    finally:
        g.kill_all()
    plant_log = g.logs["plant"].read_text()
    assert rc_plant == 0, plant_log[-2000:]
    # every trip re-armed (which trips are allowed: below)
    trips = [float(x) for x in re.findall(r"newer than t = ([0-9.]+) s at t", plant_log)]
    assert len(trips) == plant_log.count("watchdog re-armed"), plant_log[-2000:]
    assert rcs["recorder"] == 0
    assert_no_orphans(run)
    from balloon_tools.bag import read_bag

    bag = next(pp.parent for pp in run.rglob("metadata.yaml"))
    data = read_bag(bag)
    t_cmd = np.asarray(data["/actuator/command"]["header.stamp"], float)
    gaps = np.diff(t_cmd)
    i = int(np.argmax(gaps))
    t_dead, t_back = t_cmd[i], t_cmd[i + 1]  # last command of the killed one, first of the new
    assert gaps[i] > 1.0, f"no outage in the command stream (largest gap {gaps[i]:.2f} s)"
    assert t_back < 29.0, "the restarted controller never commanded"
    act = data["/plant/actuator_state"]
    ta = np.asarray(act["header.stamp"], float)
    v = np.abs(np.asarray(act["delta_dot"], float)).max(axis=1)
    d = np.abs(np.asarray(act["delta"], float)).max(axis=1)
    # the plant's own view of the first new command (the recorder can match the restarted
    # publisher later than the plant does and then lacks its first commands: seen 8.20 s in the
    # plant log vs 10.80 s in the bag)
    rearms = [float(x) for x in re.findall(r"command at t = ([0-9.]+) s: watchdog", plant_log)]
    t_rearm = min(r for r in rearms if r > t_dead)  # the restarted controller's first command
    # the outage is a trip at the killed controller's last command (a controller stall longer
    # than command_watchdog, 0.5 s, would trip it too, by design: docs/faults.md)
    assert pytest.approx(t_dead, abs=1e-6) in trips, (trips, t_dead)
    # the plant and the recorder each match the restarted publisher in their own time: the
    # outage ends at the first new command either of them has
    t_new = min(t_rearm, t_back)
    assert t_new > t_dead + 1.0
    # braked to rest within the watchdog time + v_max / a_brake (0.5 + 0.1 / 0.5 s), then held
    held = (ta > t_dead + 0.5 + 0.2 + 0.1) & (ta < t_new)
    assert held.any() and v[held].max() < 1e-6, v[held].max()
    assert d[ta < t_new].max() < 0.19  # never near a stop
    # commands resumed for good after the restart
    assert np.all(np.diff(t_cmd[i + 1 :]) < 0.2)
    rel = data.topics.get("/drop/release")
    if rel is not None and len(rel):
        t_rel = float(np.asarray(rel["header.stamp"], float)[0])
        assert not (t_dead < t_rel < t_back + 2.0), (t_dead, t_back, t_rel)
    print(
        f"controller dead from {t_dead:.2f} s to {t_rearm:.2f} s sim (first new command in the "
        f"bag: {t_back:.2f} s); carriage held at rest"
    )


# ----------------------------------------------------------------------------- recorder killed
def test_recorder_sigkill_bag_opens_after_repair(tmp_path):
    """SIGKILL of the recorder: sil.sh names it and stops the graph (exit 1, no orphans); the
    MCAP bag is incomplete (no summary/footer, no metadata counts); ``bag.reindex`` keeps every
    flushed chunk (flush_period 1 s wall) and the bag then opens, with /plant/state contiguous
    from the first step up to the last flushed one."""
    run = tmp_path / "run"
    log = tmp_path / "sil.log"
    p = start_sil(run, "--duration", "30", "--no-analysis", log=log)
    try:
        wait_flying(run, log, p)
        os.kill(node_pid(run, "recorder"), signal.SIGKILL)
        t_kill = time.monotonic()
        rc = finish(p, 90)
        print(f"sil.sh exited {time.monotonic() - t_kill:.1f} s after the recorder was killed")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    text = log.read_text()
    assert rc == 1, text
    assert "node 'recorder' exited during the run" in text
    assert_no_orphans(run)
    from balloon_tools.bag import is_incomplete, read_bag, reindex

    bag = run / "bag"
    assert is_incomplete(bag)
    info = reindex(bag)
    assert info["repaired"] and info["messages"] > 0, info
    assert not is_incomplete(bag)
    data = read_bag(bag)
    st = data["/plant/state"]
    import numpy as np

    t = np.asarray(st["header.stamp"], float)  # sim time of each plant step
    assert t.size > 50, "less than one flushed chunk of /plant/state"
    steps = np.sort(np.round(t / 0.01).astype(int))
    assert steps[0] == 0 and np.all(np.diff(steps) == 1), "gap in the recovered states"
    # the plant's publisher counter agrees: nothing inside the kept chunks is lost
    seq = np.sort(np.asarray(st["seq"], int))
    assert np.all(np.diff(seq) == 1)
    # what is lost is only the tail after the last flush: the plant flew on until sil.sh
    # stopped it (its DONE line gives the sim time it reached)
    import re

    done = re.findall(r"DONE: ([0-9.]+) s of sim", (run / "logs" / "plant.log").read_text())
    if done:
        print(f"plant reached {float(done[-1]):.2f} s sim; bag keeps 0..{t.max():.2f} s")
    print(f"recovered {t.size} plant states, sim 0..{t.max():.2f} s; reindex: {info}")
    # the repaired metadata agrees with what is readable
    assert bag_topics_counts(bag)["/plant/state"] == t.size


# ----------------------------------------------------------------------------- bad inputs
def _run_sil_fast(tmp_path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([str(SIL), *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_malformed_parameter_file(tmp_path):
    bad = tmp_path / "plant.yaml"
    bad.write_text("plant_node:\n  ros__parameters:\n    wind_scale: [0.1\n")
    run = tmp_path / "run"
    r = _run_sil_fast(tmp_path, "--params", str(bad), "--duration", "2", "--out", str(run))
    assert r.returncode == 2
    assert "invalid configuration" in r.stderr
    assert str(bad) in r.stderr and "line" in r.stderr
    assert "Traceback" not in r.stderr  # one line (D4, fixed in aab740d)
    assert not (run / "bag").exists() and not (run / "params" / "nodes.txt").exists()
    assert_no_orphans(run)


@pytest.mark.parametrize(
    "content,needle",
    [
        (
            "plant_node:\n  ros__parameters:\n    wind_scale: -5.0\n",
            "wind_scale = -5.0 out of range",
        ),
        ("plant_node:\n  ros__parameters:\n    no_such_param: 1.0\n", "unknown plant parameter"),
    ],
)
def test_invalid_parameter_values(tmp_path, content, needle):
    bad = tmp_path / "plant.yaml"
    bad.write_text(content)
    r = _run_sil_fast(
        tmp_path, "--params", str(bad), "--duration", "2", "--out", str(tmp_path / "run")
    )
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr


def test_existing_bag_is_never_overwritten(tmp_path):
    run = tmp_path / "run"
    (run / "bag").mkdir(parents=True)
    keep = run / "bag" / "bag.mcap"
    keep.write_bytes(b"recorded flight")
    r = _run_sil_fast(tmp_path, "--duration", "2", "--out", str(run))
    assert r.returncode == 2 and "refusing to overwrite" in r.stderr
    assert keep.read_bytes() == b"recorded flight"


def test_unknown_arguments(tmp_path):
    r = _run_sil_fast(tmp_path, "--bogus")
    assert r.returncode == 2 and "unknown argument '--bogus'" in r.stderr
    r = subprocess.run(
        [
            "balloon",
            "simulate",
            "--duration",
            "1",
            "--seed",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--bogus",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "unrecognized arguments: --bogus" in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("node", ["sensors", "imu", "encoder", "star_tracker"])
def test_sensor_node_rejects_unknown_argument_and_bad_param_file(tmp_path, node, ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), ROS_LOG_DIR=str(tmp_path / "ros"))
    r = subprocess.run(
        [str(EXE[node]), "--bogus"], env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and "unknown argument(s) ['--bogus']" in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("x:\n  ros__parameters:\n    a: [1\n")
    r = subprocess.run(
        [str(EXE[node]), "--ros-args", "--params-file", str(bad)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "Couldn't parse params file" in r.stderr
    assert "Traceback" not in r.stderr


# ----------------------------------------------------------------------------- timing faults, SIL
@pytest.mark.parametrize(
    ("key", "spec"),
    [
        ("star_tracker.faults", "kind=delay value=0.3"),  # late frames, fused by replay
        ("encoder.faults", "kind=stamp_offset value=0.2"),  # future stamps, refused
    ],
    ids=["star_delay_0.3", "encoder_stamp_+0.2"],
)
def test_timing_fault_through_sil_equals_in_process(tmp_path, key, spec):
    """A message-timing fault (docs/faults.md, "Timing faults": tested case by case in process)
    through sil.sh, every node a process over DDS in lock-step: the commands, the controller's
    modes and the release are the in-process run's, bit for bit; the release is not inside the
    fault window [4, 8) s."""
    import numpy as np

    from balloon_tools.bag import read_bag
    from balloon_tools.runner import run as run_inprocess

    doc = yaml.safe_load(
        (ROOT / "src/balloon_tools/balloon_tools/scenarios/faults/base.yaml").read_text()
    )
    doc["name"] = f"timing-{key.split('.')[0]}"
    doc["sensors"] = {key: f"{spec} t_start=4 t_end=8"}
    scn = tmp_path / "timing.yaml"
    scn.write_text(yaml.safe_dump(doc, sort_keys=False))
    run = tmp_path / "run"
    log = tmp_path / "sil.log"
    # 16 s: the releases after these faults come with the 5 s consistency hold-off (13.05 and
    # 14.95 s in process, docs/faults.md "Timing faults")
    p = start_sil(run, "--scenario", str(scn), "--duration", "16", "--no-analysis", log=log)
    rc = finish(p, 300)
    assert rc == 0, log.read_text()[-3000:]
    assert_no_orphans(run)
    out = tmp_path / "inproc"
    m = run_inprocess(str(scn), duration=16.0, seed=1, out=out)
    ts = np.load(out / "timeseries.npz")
    data = read_bag(run / "bag")
    u_sil = np.asarray(data["/actuator/command"]["u"], float)
    np.testing.assert_array_equal(u_sil, np.column_stack([ts["u_1"], ts["u_2"]]))
    st = data["/controller/status"]
    t = np.round(np.asarray(st["header.stamp"], float) / 0.05) * 0.05
    mode = np.asarray(st["mode"], int)
    changes = [
        (round(float(t[i]), 2), int(mode[i])) for i in range(1, len(t)) if mode[i] != mode[i - 1]
    ]
    assert changes == [(round(tt, 2), mm) for tt, mm, _ in m["controller_transitions"]]
    rel = data["/drop/release"]
    assert len(rel) == 1 and m["release_time_s"] is not None
    t_rel = float(np.asarray(rel["header.stamp"], float)[0])
    assert t_rel == pytest.approx(m["release_time_s"], abs=1e-9) and not 4.0 <= t_rel < 8.0
    assert bool(np.asarray(data["/plant/release_truth"]["requirement_met"])[0])


# ----------------------------------------------------------------------------- sensor fault, SIL
def test_imu_dropout_through_sil_matches_in_process(tmp_path):
    """The same fault scenario file through sil.sh (every node a process, lock-step): SAFE,
    INHIBITED, recovery and release at exactly the ticks of the in-process run (4.10 s SAFE
    'imu stale', 8.00 s CONTROL, release 12.95 s with the default law), and no release while the
    IMU is out."""
    import numpy as np

    from balloon_tools.bag import read_bag
    from balloon_tools.runner import run as run_inprocess

    scn = ROOT / "src/balloon_tools/balloon_tools/scenarios/faults/imu-dropout.yaml"
    run = tmp_path / "run"
    log = tmp_path / "sil.log"
    # 14 s: the release comes 5 s after the last inhibited tick (12.95 s)
    p = start_sil(run, "--scenario", str(scn), "--duration", "14", "--no-analysis", log=log)
    rc = finish(p, 240)
    text = log.read_text()
    plog = run / "logs" / "plant.log"
    plant_log = plog.read_text() if plog.exists() else ""
    assert rc == 0, (
        text[-3000:] + "\nplant: " + plant_log[-600:] + "\n(if the plant timed out at "
        "t = 0.000 s: the lock-step start-up race D7 of docs/faults.md)"
    )
    assert_no_orphans(run)
    m = run_inprocess(str(scn), duration=14.0, seed=1)
    data = read_bag(run / "bag")
    st = data["/controller/status"]
    t = np.round(np.asarray(st["header.stamp"], float) / 0.05) * 0.05
    mode = np.asarray(st["mode"], int)
    changes = [
        (round(float(t[i]), 2), int(mode[i]))
        for i in range(len(t))
        if i == 0 or mode[i] != mode[i - 1]
    ]
    expect = [(round(tt, 2), mm) for tt, mm, _ in m["controller_transitions"]]
    # IDLE at 0.00, then exactly the in-process transitions: CONTROL 0.10, SAFE 4.10, CONTROL 8.00
    assert changes[0] == (0.0, 0) and changes[1:] == expect, (changes, expect)
    i_safe = int(np.argmax(mode == 2))
    assert "imu stale" in st["reason"][i_safe]
    ds = data["/drop/status"]
    td = np.asarray(ds["header.stamp"], float)
    state = np.asarray(ds["state"], int)
    assert np.all(state[(td >= 4.1 - 1e-6) & (td < 8.0 - 1e-6)] == 3)  # INHIBITED
    rel = data["/drop/release"]
    assert len(rel) == 1
    t_rel = float(np.asarray(rel["header.stamp"], float)[0])
    assert t_rel == pytest.approx(m["release_time_s"]) and not 4.0 <= t_rel < 6.0
    truth = data["/plant/release_truth"]
    assert bool(np.asarray(truth["requirement_met"])[0])


def test_composed_chain_refuses_bad_parameters_naming_them(tmp_path, ros_domain):
    """``chain_node`` (scripts/sil.sh --composed) refuses, exit code 2 and one line, an invalid
    plant parameter (before the controller designs its gains), a malformed parameter file of
    any of its nodes (naming the node), an unknown argument and a missing file."""
    run = tmp_path / "run"
    _sil_config(run, 5.0)
    par = run / "params"
    exe = ROOT / "install/balloon_tools/bin/chain_node"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), ROS_LOG_DIR=str(tmp_path / "ros"))
    files = {n: par / f"{n}.yaml" for n in ("plant", "sensors", "controller")}

    def chain(*extra, **over):
        f = files | over
        args = [str(exe)]
        for n in ("plant", "sensors", "controller"):
            args += [f"--{n}-params", str(f[n])]
        return subprocess.run([*args, *extra], env=env, capture_output=True, text=True, timeout=120)

    bad = tmp_path / "plant.yaml"
    bad.write_text(files["plant"].read_text().replace("m_B: 1600.0", "m_B: -5.0"))
    r = chain(plant=bad)
    assert r.returncode == 2 and "m_B = -5.0 out of range" in r.stderr, r.stderr
    assert "warm-up" not in r.stdout + r.stderr  # refused before the controller was built
    broken = tmp_path / "broken.yaml"
    broken.write_text("x:\n  ros__parameters:\n    a: [1\n")
    r = chain(sensors=broken)
    assert r.returncode == 2 and "sensors:" in r.stderr and "Couldn't parse params file" in r.stderr
    assert "Traceback" not in r.stderr
    r = chain(controller=tmp_path / "missing.yaml")
    assert r.returncode == 2 and "--controller-params: no such file" in r.stderr
    r = chain("--bogus")
    assert r.returncode == 2 and "unrecognized arguments: --bogus" in r.stderr


def _help(path) -> str:
    r = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_sil_help_lists_every_option_it_parses():
    """--help shows the whole header, with every option of sil.sh's argument parser."""
    path = ROOT / "scripts" / "sil.sh"
    parsed = set(re.findall(r"^\s+(--[a-z][a-z-]*)[|)]", path.read_text(), re.MULTILINE))
    assert {"--composed", "--realtime", "--duration", "--no-analysis"} <= parsed, parsed
    text = _help(path)
    assert not sorted(o for o in parsed if o not in text)
    assert "Ctrl-C stops every child" in text  # the header's last line


def test_replay_help_lists_every_option_of_balloon_replay():
    """scripts/replay.sh passes its options to `balloon replay`: its --help names them all."""
    r = subprocess.run(["balloon", "replay", "--help"], capture_output=True, text=True, timeout=60)
    options = set(re.findall(r"^\s+(--[a-z][a-z-]*)", r.stdout, re.MULTILINE)) - {"--help"}
    assert {"--out", "--set", "--json"} <= options, options
    text = _help(ROOT / "scripts" / "replay.sh")
    assert not sorted(o for o in options if o not in text)
    assert "130 interrupted" in text  # the header's last line
