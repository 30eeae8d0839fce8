"""Software in the loop: the whole graph as separate processes through scripts/sil.sh.

One short lock-stepped run (module fixture) is checked for: every expected topic present at its
rate, no message lost, analysis metrics present, and -- the architecture's promise -- the same
commands, bit for bit, as the in-process runner with the same seed. A second run is interrupted
with SIGINT mid-flight: every child stops and the bag still opens.
"""

import json
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import ROOT

from balloon_tools.bag import read_bag

SIL = ROOT / "scripts" / "sil.sh"
DURATION = 20.0
SEED = 7

RATES = {  # topic: messages per sim second in the lock-stepped schedule
    "/plant/state": 100,
    "/plant/sensor_truth": 20,  # one control period of truth per message (lock-step)
    "/sensors/sync": 20,  # one sensors node: one barrier per tick
    "/sensors/imu": 100,
    "/sensors/mag": 100,
    "/sensors/encoder": 20,
    "/plant/actuator_state": 20,
    "/actuator/command": 20,
    "/estimator/state": 20,
    "/controller/status": 20,
    "/drop/status": 20,
    "/sensors/star_tracker": 4,
}


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _sil(out, *args: str, env: dict | None = None) -> str:
    """Fly ``scripts/sil.sh --out OUT ARGS`` to the end; it must succeed. Its stdout."""
    proc = subprocess.run(
        [str(SIL), "--out", str(out), *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ) | (env or {}),
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


@pytest.fixture(scope="module")
def sil_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sil") / "run"
    return out, _sil(out, "--duration", str(DURATION), "--seed", str(SEED))


def test_sil_run_records_every_topic_at_its_rate_without_loss(sil_run):
    out, stdout = sil_run
    assert "report:" in stdout
    # lock-step default: the chain SCHED_FIFO where permitted, and the run says which
    assert ("control chain SCHED_FIFO 10" in stdout) != (
        "control chain on the normal scheduler (SCHED_FIFO not permitted here)" in stdout
    ), stdout
    # the plant paced itself with the recorder and the arbiter (it says how often it waited)
    assert re.search(
        r"lock-step pacing: waited for /recorder/progress \d+ times .*/arbiter/progress \d+ times",
        (out / "logs" / "plant.log").read_text(),
    )
    for f in ("bag/metadata.yaml", "metrics.json", "report/report.html", "params/plant.yaml"):
        assert (out / f).is_file(), f
    for node in ("plant", "controller", "arbiter", "sensors", "recorder"):
        assert "READY" in (out / "logs" / f"{node}.log").read_text(), node
    data = read_bag(out / "bag")
    assert not data.problems, data.problems
    for topic, rate in RATES.items():
        n = len(data[topic])
        expected = rate * DURATION + 1 if rate >= 20 else rate * DURATION
        assert abs(n - expected) <= 1, (topic, n, expected)
    metrics = json.loads((out / "metrics.json").read_text())
    # a complete run is not reported as cut short
    assert "cut_short" not in metrics and (out / "status.txt").read_text() == "complete\n"
    # the arbiter (outside the lock-step loop) judged every tick from t = 0
    assert metrics["window_arbiter"]["first_status_after_first_estimate_s"] == 0.0
    assert "joined late" not in (out / "logs" / "arbiter.log").read_text()
    loss = metrics["loss"]
    assert set(RATES) <= set(loss["topics"]), "the analysis reports loss per topic"
    assert loss["total_lost"] == 0, loss
    for topic in RATES:
        entry = loss["topics"][topic]
        assert entry["in_bag"] == entry["recorder_count"] == len(data[topic]), (topic, entry)
        if "published" in entry:  # topics with a publisher counter (seq)
            assert entry["published"] == entry["in_bag"], (topic, entry)


def test_sil_commands_equal_in_process_run(sil_run, tmp_path):
    out, _ = sil_run
    from balloon_tools.runner import run

    metrics = run("nominal", duration=DURATION, seed=SEED, out=tmp_path / "inproc")
    ts = np.load(tmp_path / "inproc" / "timeseries.npz")
    u_inproc = np.column_stack([ts["u_1"], ts["u_2"]])
    cmd = read_bag(out / "bag")["/actuator/command"]
    u_sil = np.asarray(cmd["u"], float)
    t_sil = np.asarray(cmd["header.stamp"], float)
    assert u_sil.shape == u_inproc.shape, (u_sil.shape, u_inproc.shape)
    np.testing.assert_allclose(t_sil, ts["t"], atol=1e-9)
    # lock-step: identical, not merely close
    np.testing.assert_array_equal(u_sil, u_inproc)
    assert np.any(u_sil != 0.0)  # the loop did act
    sil_metrics = json.loads((out / "metrics.json").read_text())
    assert sil_metrics["actuator"]["max_abs_delta_1"] == pytest.approx(
        metrics["max_abs_delta_m"], rel=0, abs=1e-12
    ) or sil_metrics["actuator"]["max_abs_delta_2"] == pytest.approx(
        metrics["max_abs_delta_m"], rel=0, abs=1e-12
    )


def test_separate_sensor_processes_fly_the_same_commands(tmp_path):
    """``--separate-sensors`` (star tracker, encoder and IMU as three processes, three syncs per
    tick) flies exactly the commands of the default single sensors node and of the in-process
    run: the layout of the sensor processes is not part of the result. Flown on the normal
    scheduler (``--rt-priority 0``; the default run is SCHED_FIFO where permitted): neither is
    the scheduling."""
    from balloon_tools.runner import run

    duration = 8.0
    out = tmp_path / "separate"
    stdout = _sil(
        out,
        *("--duration", str(duration), "--seed", str(SEED)),
        *("--separate-sensors", "--no-analysis", "--rt-priority", "0"),
    )
    assert "SCHED_FIFO" not in stdout and "normal scheduler" not in stdout, stdout
    for node in ("star_tracker", "encoder", "imu"):
        assert "READY" in (out / "logs" / f"{node}.log").read_text(), node
    assert not (out / "logs" / "sensors.log").exists()
    data = read_bag(out / "bag")
    syncs = data["/sensors/sync"]
    assert sorted(set(syncs["node"])) == ["encoder", "imu", "star_tracker"]
    assert len(syncs["node"]) == 3 * (round(duration * 20) + 1)
    run("nominal", duration=duration, seed=SEED, out=tmp_path / "inproc")
    ts = np.load(tmp_path / "inproc" / "timeseries.npz")
    u_sil = np.asarray(data["/actuator/command"]["u"], float)
    np.testing.assert_array_equal(u_sil, np.column_stack([ts["u_1"], ts["u_2"]]))


def _first(series, t_end: float) -> dict:
    """Every field of a bag topic for the messages stamped up to t_end (bag times excluded)."""
    keep = np.asarray(series["header.stamp"], float) <= t_end + 1e-9
    out = {}
    for name, col in series.fields.items():
        if isinstance(col, np.ndarray):
            out[name] = col[keep]
        else:
            out[name] = [v for v, k in zip(col, keep, strict=True) if k]
    return out


def test_composed_chain_records_the_same_flight_as_separate_processes(sil_run, tmp_path):
    """``--composed`` (plant, sensors and controller nodes in one ``chain_node`` process, one
    executor, intra-process delivery) records every message of the separate-process run: the
    first 7.5 s of every topic decode to the same values, field for field, with nothing lost, and
    the commands are the in-process runner's. This run publishes message objects
    (``BALLOON_CDR_WRITERS=0``), the module's run CDR bytes (balloon_common.cdr): the writers
    are checked against rclpy's serialisation on the whole graph too."""
    sep, _ = sil_run
    duration = 8.0
    out = tmp_path / "composed"
    no_writers = {"BALLOON_CDR_WRITERS": "0"}
    _sil(out, "--duration", str(duration), "--seed", str(SEED), "--composed", env=no_writers)
    log = (out / "logs" / "chain.log").read_text()
    for line in ("READY: sensors", "READY: controller", "READY: lock-step run"):
        assert line in log, line
    assert (out / "logs" / "plant.log").resolve() == (out / "logs" / "chain.log").resolve()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["loss"]["total_lost"] == 0, metrics["loss"]
    a, b = read_bag(out / "bag"), read_bag(sep / "bag")
    assert not a.problems, a.problems
    for topic in RATES:  # up to 0.5 s before the end: a star frame is published ~0.1 s late
        fa, fb = _first(a[topic], duration - 0.5), _first(b[topic], duration - 0.5)
        assert len(fa["header.stamp"]) > 0, topic
        assert fa.keys() == fb.keys(), topic
        for name in fa:
            va, vb = fa[name], fb[name]
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb, err_msg=f"{topic} {name}")
            else:  # strings, variable-length arrays
                assert len(va) == len(vb), (topic, name)
                for x, y in zip(va, vb, strict=True):
                    np.testing.assert_array_equal(x, y, err_msg=f"{topic} {name}")
    from balloon_tools.runner import run

    run("nominal", duration=duration, seed=SEED, out=tmp_path / "inproc")
    ts = np.load(tmp_path / "inproc" / "timeseries.npz")
    u_sil = np.asarray(a["/actuator/command"]["u"], float)
    np.testing.assert_array_equal(u_sil, np.column_stack([ts["u_1"], ts["u_2"]]))


def test_composed_chain_flies_in_real_time(tmp_path):
    """``--composed --realtime``: the plant paces each step with the wall clock and, at a tick,
    the sensors and the controller of the same process run on its inputs at once: every tick
    gets its command, almost never after the controller's deadline, and nothing is lost."""
    duration = 6.0
    out = tmp_path / "rt"
    stdout = _sil(out, "--duration", str(duration), "--composed", "--realtime", "--no-analysis")
    done = re.search(r"DONE: ([0-9.]+) s of sim time in ([0-9.]+) s wall", stdout)
    assert done and float(done.group(1)) == duration
    assert float(done.group(2)) >= duration * 0.98  # paced by the wall clock
    data = read_bag(out / "bag")
    assert not data.problems, data.problems
    ticks = round(duration * 20) + 1
    cmd = data["/actuator/command"]
    assert abs(len(cmd) - ticks) <= 2, len(cmd)
    late = np.asarray(data["/controller/status"]["inputs_late"], bool)
    assert late.mean() < 0.1, late.mean()  # the deadline is a fallback, not the rule
    stamps = np.asarray(data["/plant/state"]["header.stamp"], float)
    np.testing.assert_allclose(np.diff(stamps), 0.01, atol=1e-9)  # every step, in order


def test_stop_on_release_ends_the_flight_at_the_release(tmp_path):
    """``--stop-on-release``: the plant ends the run at the arbiter's release (the arbiter is
    outside the lock-step loop, but the plant then keeps within a tick of its /drop/status: it
    stops a tick or two after the release); the release and the capsule's true state at it are
    those of the in-process run stopped at its release."""
    from balloon_tools.runner import run

    scn = ROOT / "src/balloon_tools/balloon_tools/scenarios/faults/base.yaml"  # release at ~5 s
    out = tmp_path / "stop"
    _sil(out, "--scenario", str(scn), "--duration", "30", "--seed", "1", "--stop-on-release")
    m = run(str(scn), duration=30.0, seed=1, stop_on_release=True)
    drop = json.loads((out / "metrics.json").read_text())["drop"]
    assert drop["released"] and drop["drop_epoch"] == pytest.approx(m["release_time_s"], abs=1e-9)
    assert drop["true_tilt_deg"] == pytest.approx(m["release_true_tilt_deg"], rel=0, abs=1e-12)
    assert drop["true_tilt_rate_deg_s"] == pytest.approx(
        m["release_true_tilt_rate_deg_s"], rel=0, abs=1e-12
    )
    done = re.search(r"DONE: ([0-9.]+) s of sim time", (out / "logs" / "plant.log").read_text())
    assert done and m["release_time_s"] <= float(done.group(1)) <= m["release_time_s"] + 0.2 + 1e-9


@pytest.mark.parametrize(
    "layout", [[], ["--composed"], ["background"]], ids=["processes", "composed", "background"]
)
def test_sigint_mid_run_stops_everything_and_leaves_a_readable_bag(tmp_path, layout):
    """SIGINT mid-flight stops every node in order, leaves no orphan and a readable bag, and
    sil.sh exits 130. ``background``: sil.sh started with ``&`` by a non-interactive shell (as a
    user's script would), which makes it inherit SIGINT ignored; the SIGINT then goes to sil.sh
    alone."""
    out = tmp_path / "interrupted"
    args = [str(SIL), "--duration", "300", "--seed", "2", "--out", str(out), "--no-analysis"]
    background = layout == ["background"]
    if background:
        # the wrapper shell reports sil.sh's pid and returns its exit status
        args = ["bash", "-c", '"$@" & echo "SIL $!"; wait $!', "wrapper", *args]
    else:
        args += layout
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        target = proc.pid
        if background:
            first = proc.stdout.readline()
            assert first.startswith("SIL "), first
            target = int(first.split()[1])
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            log = out / "logs" / "plant.log"
            if log.is_file() and "READY: lock-step run" in log.read_text():
                break
            if proc.poll() is not None:  # say why, at once, instead of waiting out the deadline
                pytest.fail(f"sil.sh exited {proc.returncode} before flying:\n{proc.stdout.read()}")
            time.sleep(0.2)
        else:
            logs = sorted(p.name for p in (out / "logs").glob("*")) if out.exists() else None
            pytest.fail(f"the SIL run never started flying in 240 s (logs: {logs})")
        time.sleep(3.0)  # mid-flight
        children = _children_of(proc.pid)
        assert children, "sil.sh has node processes"
        if background:
            os.kill(target, signal.SIGINT)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        text, _ = proc.communicate(timeout=120)
        assert proc.returncode == 130, text
        assert "stopping every node" in text
        for pid in children:  # no orphan survives the script
            assert (
                not os.path.exists(f"/proc/{pid}") or "zombie" in open(f"/proc/{pid}/status").read()
            ), pid
        data = read_bag(out / "bag")
        assert len(data["/plant/state"]) > 100
        assert len(data["/actuator/command"]) > 20
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
