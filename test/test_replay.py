"""Bag replay (`balloon replay`, scripts/replay.sh): the flight software against a recorded flight.

One short lock-stepped SIL run (module fixture) is replayed through fresh controller and arbiter
processes: the commands, estimates, statuses and drop decisions must come out bit-identical. A
replay with a lower acceleration limit must diverge exactly at the first tick where the recorded
command exceeded it. Bad input is exit code 2 with a message naming what is missing; SIGINT
stops every child.
"""

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import ROOT

from balloon_common.cdr import header_stamp_ns
from balloon_tools.bag import make_typestore, read_bag

SIL = ROOT / "scripts" / "sil.sh"
REPLAY = ROOT / "scripts" / "replay.sh"
DURATION = 15.0
SEED = 5
TICKS = round(DURATION * 20) + 1  # 20 Hz control, t = 0 .. DURATION inclusive


def _descendants(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-eo", "pid=,ppid="], capture_output=True, text=True).stdout
    children: dict[int, list[int]] = {}
    for line in out.splitlines():
        p, pp = (int(v) for v in line.split())
        children.setdefault(pp, []).append(p)
    todo, found = [pid], []
    while todo:
        for c in children.get(todo.pop(), []):
            found.append(c)
            todo.append(c)
    return found


def _procs_with(text: str) -> list[str]:
    out = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if text in line and "ps -eo" not in line]


def _replay(*args, timeout=300):
    return subprocess.run(
        [str(REPLAY), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ),
    )


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    proc = subprocess.run(
        [
            str(SIL),
            "--duration",
            str(DURATION),
            "--seed",
            str(SEED),
            "--out",
            str(out),
            "--no-analysis",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ),
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def test_replay_reproduces_the_commands_exactly(flight, tmp_path):
    out = tmp_path / "rep"
    proc = _replay(flight / "bag", "--out", out, "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert report["identical"], report["first_divergence"]
    assert report["first_divergence"] is None
    assert report["ticks_played"] == report["ticks_compared"] == TICKS
    for topic in ("/actuator/command", "/estimator/state", "/controller/status", "/drop/status"):
        entry = report["topics"][topic]
        assert entry["original"] == entry["replayed"] == entry["compared"] == TICKS, (topic, entry)
        assert entry["differing"] == 0
    assert "IDENTICAL" in proc.stderr
    assert json.loads((out / "replay.json").read_text())["identical"]
    # the replay's own bag: the inputs as recorded, the outputs as published
    assert report["replay_bag_complete"], report["warnings"]
    assert report["bag_accounting"]["complete"], report["bag_problems"]
    for topic, entry in report["bag_accounting"]["topics"].items():
        assert entry["recorded"] == entry["sent"], (topic, entry)
    rep = read_bag(out / "bag")
    orig = read_bag(flight / "bag")
    for topic in ("/sensors/imu", "/sensors/sync", "/plant/actuator_state", "/actuator/command"):
        assert len(rep[topic]) == len(orig[topic]), topic
    np.testing.assert_array_equal(rep["/actuator/command"]["u"], orig["/actuator/command"]["u"])
    for node in ("controller", "arbiter", "recorder"):
        assert "READY" in (out / "logs" / f"{node}.log").read_text(), node
        assert report["node_exit_codes"][node] == 0, node
    assert not _procs_with(str(out)), "a node of the replay outlived it"


def _bag_counts(bag):
    from balloon_tools.loss import bag_counts

    return bag_counts(bag)


def _unpaced_copy(flight, dst):
    """The flight with the plant's follower lags 0: the replay's player then does not pace."""
    import shutil

    import yaml

    shutil.copytree(flight / "bag", dst / "bag")
    shutil.copytree(flight / "params", dst / "params")
    path = dst / "params" / "plant.yaml"
    doc = yaml.safe_load(path.read_text())
    doc["/**"]["ros__parameters"].update(recorder_max_lag=0.0, arbiter_max_lag=0.0)
    path.write_text(yaml.safe_dump(doc))
    return dst


@pytest.mark.parametrize("paced", [True, False], ids=["paced", "unpaced"])
def test_a_stalled_recorder_loses_nothing_when_the_player_paces_itself(flight, tmp_path, paced):
    """The recorder is stopped (SIGSTOP) 0.5 s into playback. Without flow control the player
    plays the whole flight into it (it is resumed once playback is over), the writers' KEEP_LAST
    histories overwrite what the recorder has not taken, and the bag loses most of the flight:
    the replay must say so, per topic, and exit 1. With the player pacing itself on
    /recorder/progress, a 2 s stall loses nothing."""
    src = flight if paced else _unpaced_copy(flight, tmp_path / "unpaced")
    out = tmp_path / "rep"
    proc = subprocess.Popen(
        [str(REPLAY), str(src / "bag"), "--out", str(out), "--tick-timeout", "10"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ),
    )
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if "playing" in line:
                break
        recorder = subprocess.run(
            ["pgrep", "-f", f"recorder_node -o {out / 'bag'}"], capture_output=True, text=True
        ).stdout.split()
        assert recorder, "".join(lines)
        # into playback, past the start-up (the first ticks' matching is the start-up race's
        # business, docs/faults.md D7)
        time.sleep(0.5)
        os.kill(int(recorder[0]), signal.SIGSTOP)
        if paced:  # the player waits for the recorder: any stall loses nothing
            time.sleep(2.0)
        else:  # the player runs on: the whole flight is played into the stopped recorder
            for line in proc.stdout:
                lines.append(line)
                if "ticks played" in line:
                    break
        os.kill(int(recorder[0]), signal.SIGCONT)
        lines += proc.stdout.readlines()
        rc = proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines)
    report = json.loads((out / "replay.json").read_text())
    assert report["identical"], text  # the capture of the player is complete either way
    acc = report["bag_accounting"]
    rep = _bag_counts(out / "bag")
    for topic, entry in acc["topics"].items():
        assert entry["recorded"] == rep.get(topic, 0), topic
    if not paced:
        assert rc == 1, text
        imu = acc["topics"]["/sensors/imu"]
        assert imu["lost"] > 200, imu  # more than the writer's history holds
        assert f"/sensors/imu: {imu['lost']} of 1501 messages sent are not in the bag" in text
        assert not report["replay_bag_complete"]
        return
    assert rc == 0, text
    assert "waited for /recorder/progress" in text, text
    assert report["replay_bag_complete"] and acc["lost"] == acc["extra"] == 0, acc
    orig = _bag_counts(flight / "bag")
    for topic in (
        "/clock",
        "/sensors/imu",
        "/sensors/mag",
        "/sensors/encoder",
        "/sensors/star_tracker",
        "/sensors/sync",
        "/plant/actuator_state",
        "/actuator/command",
        "/estimator/state",
        "/controller/status",
        "/drop/status",
    ):
        assert rep[topic] == orig[topic] == acc["topics"][topic]["sent"], topic


def test_replay_with_a_changed_parameter_diverges_at_the_first_clipped_tick(flight, tmp_path):
    cmd = read_bag(flight / "bag", ["/actuator/command"])["/actuator/command"]
    umax = np.abs(cmd["u"]).max(axis=1)
    limit = round(0.6 * float(umax.max()), 4)
    first = int(np.argmax(umax > limit))
    assert umax[first] > limit and first > 0, "the flight must command above the limit"
    t_expected = round(cmd["header.stamp"][first], 6)
    out = tmp_path / "rep"
    proc = _replay(
        flight / "bag",
        "--out",
        out,
        "--json",
        "--set",
        f"controller.accel_max={limit}",
        "--set",
        f"controller.brake_accel={min(limit, 0.5)}",
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert not report["identical"]
    assert report["ticks_compared"] == TICKS
    div = report["topics"]["/actuator/command"]["first_divergence"]
    assert div is not None
    assert div["t"] == pytest.approx(t_expected, abs=1e-9), (div, t_expected)
    assert div["field"].startswith("u[")
    assert abs(div["replayed"]) == pytest.approx(limit, rel=0, abs=1e-12)
    assert abs(div["original"]) > limit
    assert report["first_divergence"]["t"] <= div["t"]
    assert "DIVERGED" in proc.stderr and f"t = {t_expected:.3f} s" in proc.stderr
    assert not _procs_with(str(out))


def test_bad_input_is_exit_code_2_naming_what_is_missing(flight, tmp_path):
    proc = _replay(tmp_path / "nowhere" / "bag")
    assert proc.returncode == 2 and "no bag" in proc.stderr, proc.stderr
    proc = _replay(flight / "bag", "--params-dir", tmp_path / "noparams", "--out", tmp_path / "a")
    assert proc.returncode == 2 and "noparams" in proc.stderr, proc.stderr
    empty = tmp_path / "emptyparams"
    empty.mkdir()
    proc = _replay(flight / "bag", "--params-dir", empty, "--out", tmp_path / "b")
    assert proc.returncode == 2 and "controller.yaml" in proc.stderr, proc.stderr
    proc = _replay(flight / "bag", "--set", "controller.no_such=1", "--out", tmp_path / "c")
    assert proc.returncode == 2 and "controller.no_such" in proc.stderr, proc.stderr
    blocker = tmp_path / "a_file"  # an --out that cannot be created (root ignores modes)
    blocker.write_text("")
    proc = _replay(flight / "bag", "--out", blocker / "rep")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"cannot write the replay directory {blocker / 'rep'}" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    # a bag without the sync barrier and the actuator state cannot be replayed
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    store = make_typestore()
    cut = tmp_path / "cut" / "bag"
    cut.parent.mkdir()
    with (
        Reader(flight / "bag") as reader,
        Writer(cut, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        conns = {}
        for c in reader.connections:
            if c.topic not in ("/sensors/sync", "/plant/actuator_state"):
                conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=store)
        for c, stamp, raw in reader.messages():
            if c.id in conns:
                writer.write(conns[c.id], stamp, raw)
    proc = _replay(cut, "--params-dir", flight / "params", "--out", tmp_path / "d")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "/sensors/sync" in proc.stderr and "/plant/actuator_state" in proc.stderr


def test_a_cut_short_flight_is_compared_as_far_as_it_was_recorded(flight, tmp_path):
    """A flight whose recorder was killed: its inputs stop at 10 s and its outputs at 9.5 s
    (the recorder takes them after the inputs). The replay compares each output as far as it
    was recorded and says where the original stops, instead of calling the missing tail a
    divergence."""
    import shutil

    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from balloon_tools.replay import INPUT_TOPICS

    store = make_typestore()
    run = tmp_path / "cut"
    shutil.copytree(flight / "params", run / "params")
    with (
        Reader(flight / "bag") as reader,
        Writer(run / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        conns = {
            c.id: writer.add_connection(c.topic, c.msgtype, typestore=store)
            for c in reader.connections
        }
        for c, stamp, raw in reader.messages():
            t = header_stamp_ns(raw)
            if t <= (10_000_000_000 if c.topic in INPUT_TOPICS else 9_500_000_000):
                writer.write(conns[c.id], stamp, raw)
    proc = _replay(run, "--out", tmp_path / "rep", "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert report["identical"] and report["original_ends_s"] == pytest.approx(9.5)
    assert "IDENTICAL up to t = 9.500 s, where the original recording stops" in proc.stderr
    cmd = report["topics"]["/actuator/command"]
    assert cmd["compared"] == 191 and cmd["beyond_original"] == 10, cmd  # 9.55 .. 10.0 s
    assert any("cut-short flight" in w for w in report["warnings"]), report["warnings"]


def test_sigint_stops_every_node(flight, tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.Popen(
        [str(REPLAY), str(flight / "bag"), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ),
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the nodes are starting
            logs = out / "logs"
            if all((logs / f"{n}.log").is_file() for n in ("controller", "arbiter", "recorder")):
                break
            time.sleep(0.1)
        time.sleep(2.0)
        kids = _descendants(proc.pid)
        assert kids, "the replay started no node"
        os.kill(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=60)
        text = proc.stdout.read()
        assert rc == 130, text
        assert "interrupted" in text
        # the replay waited for its children before it exited: give the kernel the reaping
        deadline = time.monotonic() + 5.0
        alive = kids
        while alive and time.monotonic() < deadline:
            alive = [p for p in kids if os.path.exists(f"/proc/{p}")]
            time.sleep(0.05)
        assert not alive, f"children left: {alive}"
        assert not _procs_with(str(out))
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_comparison_names_the_first_differing_field(flight):
    """ROS-free: the flight against itself is identical; one changed estimate is found."""
    from balloon_tools.replay import compare_bags, load_flight

    fl = load_flight(flight / "bag", 0.01, perfect=False)
    assert len(fl.ticks) == TICKS
    # every tick holds its actuator state and the sync of each sensor node (one: sensors)
    assert all(sum(t == "/sensors/sync" for t, _r in tick.msgs) == 1 for tick in fl.ticks)
    assert compare_bags(fl.outputs, fl.outputs, fl.types)["identical"]
    store = make_typestore()
    changed = {t: list(v) for t, v in fl.outputs.items()}
    k = 100
    stamp, raw = changed["/estimator/state"][k]
    msg = store.deserialize_cdr(raw, "balloon_msgs/msg/EstimatorState")
    x = np.array(msg.x, dtype=np.float64)
    x[3] = np.nextafter(x[3], np.inf)  # one ulp
    msg.x = x
    changed["/estimator/state"][k] = (stamp, store.serialize_cdr(msg, msg.__msgtype__))
    report = compare_bags(fl.outputs, changed, fl.types)
    assert not report["identical"]
    div = report["first_divergence"]
    assert div["topic"] == "/estimator/state" and div["t"] == pytest.approx(stamp * 1e-9)
    assert div["field"] == f"x[3] ({msg.names[3]})"
    assert report["topics"]["/estimator/state"]["differing"] == 1
    assert report["topics"]["/actuator/command"]["differing"] == 0
