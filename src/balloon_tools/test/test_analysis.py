"""Analysis on synthetic bags written with rosbags from known signals (no ROS graph needed)."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from balloon_tools.analysis import analyze, register, seq_loss
from balloon_tools.bag import (
    is_incomplete,
    read_bag,
    reindex,
    synthetic_flight,
    write_messages,
)

DURATION = 60.0
FREQ = 0.25  # [Hz] payload pitch oscillation
AMP = 0.02  # [rad]
TAU = 20.0  # [s] decay
LATENCY = 0.005  # [s] every message received this long after its stamp
ST_LATENCY = 0.15  # [s] star tracker exposure -> publish
RELEASE_AT = 45.0
RELEASE_TILT = 0.003  # [rad] 0.172 deg: met
RELEASE_RATE = 0.0005  # [rad/s] 0.0286 deg/s: met
EST_BIAS = 0.001  # [rad]
DROPPED = {"/plant/state": [100, 101, 102], "/actuator/command": [7], "/sensors/sync#encoder": [9]}


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("analysis")
    bag = root / "flight"
    write_messages(
        bag,
        synthetic_flight(
            DURATION,
            pitch_freq=FREQ,
            pitch_amp=AMP,
            decay_tau=TAU,
            release_at=RELEASE_AT,
            release_tilt=RELEASE_TILT,
            release_rate=RELEASE_RATE,
            latency=LATENCY,
            st_latency=ST_LATENCY,
            drop_seq=DROPPED,
            est_bias=EST_BIAS,
        ),
    )
    metrics = analyze(bag, root / "out")
    return root / "out", metrics


def _expected_first_held() -> float:
    """Independent closed form: first 100 Hz sample where tilt < 0.5 deg and rate < 0.1 deg/s."""
    t = np.arange(0, DURATION + 1e-9, 0.01)
    w = 2 * math.pi * FREQ
    env = AMP * np.exp(-t / TAU)
    th = env * np.sin(w * t)
    thd = env * (w * np.cos(w * t) - np.sin(w * t) / TAU)
    ok = (np.abs(th) < math.radians(0.5)) & (np.abs(thd) < math.radians(0.1))
    ok[100:103] = False  # those PlantState samples were dropped from the bag
    return float(t[np.flatnonzero(ok)[0]])


def test_drop_epoch_and_truth_at_release(flight: tuple[Path, dict]) -> None:
    _, m = flight
    d = m["drop"]
    assert d["released"]
    assert d["drop_epoch"] == pytest.approx(RELEASE_AT)
    assert d["release_command_stamp"] == pytest.approx(RELEASE_AT)
    assert d["true_tilt_deg"] == pytest.approx(math.degrees(RELEASE_TILT))
    assert d["true_tilt_rate_deg_s"] == pytest.approx(math.degrees(RELEASE_RATE))
    assert d["tilt_met"] and d["tilt_rate_met"] and d["requirement_met"]


def test_release_out_of_requirement(tmp_path: Path) -> None:
    bag = tmp_path / "bad"
    msgs = synthetic_flight(
        10.0, release_at=5.0, release_tilt=math.radians(0.6), release_rate=math.radians(0.05)
    )
    write_messages(bag, msgs)
    d = analyze(bag, tmp_path / "out")["drop"]
    assert d["true_tilt_deg"] == pytest.approx(0.6)
    assert not d["tilt_met"] and d["tilt_rate_met"] and not d["requirement_met"]


def test_window_times(flight: tuple[Path, dict]) -> None:
    _, m = flight
    expected = _expected_first_held()
    assert m["window_truth"]["time_to_first_held"] == pytest.approx(expected, abs=1e-6)
    # the fake arbiter uses the same signal sampled at 20 Hz: first held at or after the truth
    arb = m["window_arbiter"]["first_held_at"]
    assert expected - 1e-6 <= arb <= expected + 0.05 + 1e-6
    frac = m["window_truth"]["fraction_held_after_first"]
    assert 0.0 < frac < 1.0


def test_spectrum_peak(flight: tuple[Path, dict]) -> None:
    _, m = flight
    s = m["spectrum"]
    assert s["peak_frequency_hz"] == pytest.approx(FREQ, abs=s["resolution_hz"] / 2)
    assert s["peak_period_s"] == pytest.approx(1 / FREQ, rel=0.05)


def test_latencies(flight: tuple[Path, dict]) -> None:
    _, m = flight
    assert all(v.get("rate_ok", True) for v in m["sensors"].values())
    imu = m["sensors"]["/sensors/imu"]
    assert imu["latency_recv_minus_stamp"]["p50"] == pytest.approx(LATENCY, abs=1e-6)
    assert imu["rate_stamp_hz"] == pytest.approx(100.0, rel=1e-3)
    st = m["sensors"]["/sensors/star_tracker"]
    assert st["latency_publish_minus_exposure"]["p50"] == pytest.approx(ST_LATENCY, abs=1e-6)
    assert st["rate_stamp_hz"] == pytest.approx(4.0, rel=1e-3)
    cl = m["control_latency"]
    assert cl["stamp_minus_source_stamp"]["max"] == pytest.approx(0.0, abs=1e-9)
    # command received at stamp + 2 L, its source IMU sample at stamp + L
    assert cl["recv_command_minus_recv_sensor"]["p50"] == pytest.approx(LATENCY, abs=1e-6)
    assert cl["recv_command_minus_recv_sensor"]["p99"] == pytest.approx(LATENCY, abs=1e-6)


def test_loss_from_seq_gaps(flight: tuple[Path, dict]) -> None:
    _, m = flight
    topics = m["loss"]["topics"]
    assert topics["/plant/state"]["lost"] == 3
    assert topics["/plant/state"]["gaps"] == 1
    assert topics["/actuator/command"]["lost"] == 1
    assert topics["/estimator/state"]["lost"] == 0
    if "/sensors/sync" in topics:  # three publishers, one counter each
        sync = topics["/sensors/sync"]
        assert sync["publishers"]["encoder"]["lost"] == 1
        assert sync["publishers"]["imu"]["lost"] == 0
        assert sync["lost"] == 1
        assert m["loss"]["total_lost"] == 5
    else:
        assert m["loss"]["total_lost"] == 4
    assert seq_loss(np.array([0, 1, 2, 5, 6, 6]))["lost"] == 2


def test_estimator_actuator_pointing(flight: tuple[Path, dict]) -> None:
    _, m = flight
    theta = m["estimator"]["states"]["theta_p"]
    assert theta["mean_error"] == pytest.approx(EST_BIAS, abs=2e-5)
    assert theta["within_3sigma_fraction"] == 1.0
    a = m["actuator"]
    assert a["max_abs_delta_1"] == pytest.approx(0.1, abs=1e-4)
    assert a["max_abs_delta_2"] == 0.0
    # rms of A exp(-t/tau) sin(wt) over [0, T] ~ A sqrt(tau (1 - exp(-2T/tau)) / (4 T))
    rms = AMP * math.sqrt(TAU * (1 - math.exp(-2 * DURATION / TAU)) / (4 * DURATION))
    assert m["pointing"]["rms_theta_p_deg"] == pytest.approx(math.degrees(rms), rel=0.02)


def test_outputs(flight: tuple[Path, dict]) -> None:
    out, m = flight
    assert set(m["figures"]) == {
        "pitch_spectrum",
        "pitch_time",
        "actuator_phase",
        "drop_window",
        "estimator_error",
    }
    for name in m["figures"].values():
        assert (out / name).stat().st_size > 10_000
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 5
    assert json.loads((out / "metrics.json").read_text())["drop"]["drop_epoch"] == RELEASE_AT
    assert m["problems"] == []


def test_truncated_bag(tmp_path: Path) -> None:
    bag = tmp_path / "cut"
    write_messages(bag, synthetic_flight(40.0, release_at=None), recorder_counts=False)
    mcap = bag / "cut.mcap"
    raw = mcap.read_bytes()
    mcap.write_bytes(raw[: int(len(raw) * 0.6)])  # writer died mid-chunk: no summary, no footer
    (bag / "metadata.yaml").unlink()
    assert is_incomplete(bag)
    m = analyze(bag, tmp_path / "out")
    assert any("not closed" in p for p in m["problems"])
    assert any("no release" in p for p in m["problems"])
    assert not m["drop"]["released"]
    n = m["bag"]["topics"]["/plant/state"]
    assert 1000 < n < 4001 * 0.6
    assert m["spectrum"]["peak_frequency_hz"] == pytest.approx(0.25, abs=0.02)
    # repair in place, then every reader opens it
    info = reindex(bag)
    assert info["repaired"] and info["counts"]["/plant/state"] == n
    assert read_bag(bag).problems == ["no recorder_stats.json (recorder did not close the bag)"]


def test_an_arbiter_that_missed_the_first_ticks_is_a_problem(tmp_path: Path) -> None:
    """/drop/status starting after /estimator/state: the arbiter never judged those ticks."""
    bag = tmp_path / "late"
    msgs = synthetic_flight(10.0)

    def stamp(msg) -> float:
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    t0 = min(stamp(x[3]) for x in msgs if x[0] == "/estimator/state")
    msgs = [x for x in msgs if not (x[0] == "/drop/status" and stamp(x[3]) < t0 + 1.0 - 1e-6)]
    write_messages(bag, msgs)
    m = analyze(bag, tmp_path / "out")
    late = [p for p in m["problems"] if p.startswith("/drop/status starts at")]
    assert len(late) == 1 and "never judged the first 1.000 s" in late[0], m["problems"]
    assert m["window_arbiter"]["first_status_after_first_estimate_s"] == pytest.approx(1.0)


def test_bag_with_missing_topics(tmp_path: Path) -> None:
    bag = tmp_path / "few"
    msgs = [x for x in synthetic_flight(5.0) if x[0] in ("/sensors/imu", "/clock")]
    write_messages(bag, msgs)
    m = analyze(bag, tmp_path / "out")
    text = " ".join(m["problems"])
    for topic in ("/plant/state", "/drop/status", "/plant/actuator_state", "/actuator/command"):
        assert topic in text
    assert m["sensors"]["/sensors/imu"]["count"] == 501
    assert (tmp_path / "out" / "report.html").is_file()


def test_cli_register_and_lazy_import(
    flight: tuple[Path, dict], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser(prog="balloon")
    register(parser.add_subparsers(dest="command"))
    bag = tmp_path / "cli"
    write_messages(bag, synthetic_flight(5.0, release_at=2.0))
    args = parser.parse_args(["analyze", str(bag), "--out", str(tmp_path / "o"), "--json"])
    assert args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["drop"]["drop_epoch"] == pytest.approx(2.0)
    code = "import sys, balloon_tools.analysis; print('matplotlib' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == "False"


def test_stamps_only_matches_full_decode(tmp_path: Path) -> None:
    bag = tmp_path / "fast"
    write_messages(bag, synthetic_flight(3.0, drop_seq={"/plant/state": [5]}))
    topics = ("/plant/state", "/sensors/imu", "/clock", "/estimator/state")
    full = read_bag(bag)
    fast = read_bag(bag, stamps_only=topics)
    for topic in topics:
        np.testing.assert_allclose(
            fast[topic]["header.stamp"],
            full[topic].get("header.stamp", full[topic].get("clock")),
            atol=1e-9,
        )
        np.testing.assert_array_equal(fast[topic].t, full[topic].t)
        if "seq" in full[topic]:
            np.testing.assert_array_equal(fast[topic]["seq"], full[topic]["seq"])
    assert 5 not in list(fast["/plant/state"]["seq"])


def test_system_receive_time_latency(tmp_path: Path) -> None:
    """receive_times.npz (as the recorder writes it): command received 1.5 ms after the IMU
    sample it used, in system time, although the bag's sim-time stamps are 10 ms apart."""
    bag = tmp_path / "rt"
    msgs = synthetic_flight(5.0)
    write_messages(bag, msgs)
    wall0 = 1_797_000_000_000_000_000  # [ns] some system time
    arrays: dict[str, np.ndarray] = {}
    topics = []
    for i, (topic, offset) in enumerate(
        (("/sensors/imu", 1_000_000), ("/actuator/command", 2_500_000))
    ):
        stamps = np.array(
            sorted(
                {
                    round(m[3].header.stamp.sec * 1e9) + m[3].header.stamp.nanosec
                    for m in msgs
                    if m[0] == topic
                }
            ),
            dtype=np.int64,
        )
        arrays[f"stamp{i}"] = stamps
        arrays[f"recv{i}"] = wall0 + stamps + offset
        topics.append(topic)
    np.savez(bag / "receive_times.npz", topics=np.array(topics), **arrays)
    m = analyze(bag, tmp_path / "out")
    lat = m["control_latency"]["system_recv_command_minus_recv_sensor"]
    assert lat["n"] == 100  # source_stamp 0 (the first tick) means "no sample yet"
    assert lat["p50"] == pytest.approx(1.5e-3, abs=1e-9)
    assert lat["max"] == pytest.approx(1.5e-3, abs=1e-9)


def test_reindex_sqlite3_without_metadata(tmp_path: Path) -> None:
    bag = tmp_path / "lite"
    write_messages(bag, synthetic_flight(2.0), storage="sqlite3", recorder_counts=False)
    expected = read_bag(bag).counts
    (bag / "metadata.yaml").unlink()  # as a SIGKILLed recorder leaves it
    assert is_incomplete(bag)
    data = read_bag(bag)  # repaired copy
    assert data.counts == expected
    assert any("not closed" in p for p in data.problems)
    info = reindex(bag)
    assert info["repaired"] and info["counts"]["/plant/state"] == 201
    assert read_bag(bag).counts == expected
