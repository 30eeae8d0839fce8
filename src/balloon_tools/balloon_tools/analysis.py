"""Bag analysis of a balloon flight (ROS-free): metrics, figures, HTML report.

``analyze(bag, out_dir) -> dict`` reads a bag of ours (``balloon_tools.bag.read_bag``), computes
the metrics below, writes ``metrics.json``, PNG figures and ``report.html`` (self-contained)
into ``out_dir`` and returns the metrics. Every metric that needs a missing topic is left out
and the reason is listed in ``metrics["problems"]``; a truncated bag is analysed as far as it
goes. ``register(subparsers)`` adds ``balloon analyze BAG [--out DIR] [--json]``.

Conventions: times in seconds of sim time (header stamps) unless named ``*_recv`` (bag receive
time: sim time when the recorder ran with ``use_sim_time``); angles reported in degrees
(``_deg``, ``_deg_s``), displacements in metres. The drop requirement is the capsule's TRUE tilt
< 0.5 deg and TRUE tilt rate < 0.1 deg/s at release.

Metric groups (keys of the returned dict): ``bag``, ``drop``, ``window_truth``,
``window_arbiter``, ``actuator``, ``pointing``, ``spectrum``, ``estimator``, ``sensors``,
``loss``, ``control_latency``, ``problems``, ``figures``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from balloon_common.requirement import TILT_MAX_DEG as TILT_LIMIT_DEG
from balloon_common.requirement import TILT_RATE_MAX_DEG_S as TILT_RATE_LIMIT_DEG_S
from balloon_common.topics import (
    ACTUATOR_COMMAND,
    ACTUATOR_STATE,
    CLOCK,
    CONTROLLER_STATUS,
    DISTURBANCE_TRUTH,
    DROP_RELEASE,
    DROP_STATUS,
    ENCODER,
    ESTIMATOR_STATE,
    IMU,
    MAG,
    PLANT_STATE,
    RELEASE_TRUTH,
    STAR_TRACKER,
)

__all__ = ["TILT_LIMIT_DEG", "TILT_RATE_LIMIT_DEG_S", "analyze", "compute_metrics", "register"]


SENSOR_TOPICS = (IMU, MAG, ENCODER, STAR_TRACKER)
# topics of which the analysis needs only header stamp and seq (read without decoding)
STAMPS_ONLY = (IMU, MAG, CLOCK, DISTURBANCE_TRUTH, CONTROLLER_STATUS)
# nominal rates of docs/architecture.md [Hz]
EXPECTED_RATES = {
    PLANT_STATE: 100.0,
    IMU: 100.0,
    MAG: 100.0,
    ENCODER: 20.0,
    STAR_TRACKER: 4.0,
    ACTUATOR_STATE: 20.0,
    ACTUATOR_COMMAND: 20.0,
    ESTIMATOR_STATE: 20.0,
    DROP_STATUS: 20.0,
    CONTROLLER_STATUS: 20.0,
    DISTURBANCE_TRUTH: 20.0,
}


def _f(x: Any) -> float | None:
    """JSON-friendly float (NaN/inf -> None)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0}
    return {
        "n": int(x.size),
        "mean": _f(x.mean()),
        "p50": _f(np.percentile(x, 50)),
        "p99": _f(np.percentile(x, 99)),
        "max": _f(x.max()),
        "min": _f(x.min()),
    }


def _stamp(series: Any) -> np.ndarray:
    if "header.stamp" in series:
        return np.asarray(series["header.stamp"], dtype=float)
    return np.asarray(series.t, dtype=float)


def _dt(t: np.ndarray, default: float) -> float:
    if t.size < 2:
        return default
    d = np.diff(t)
    d = d[d > 0]
    return float(np.median(d)) if d.size else default


def _first_true(t: np.ndarray, cond: np.ndarray) -> int | None:
    idx = np.flatnonzero(cond)
    return int(idx[0]) if idx.size else None


# --------------------------------------------------------------------------------------------
# metric groups
# --------------------------------------------------------------------------------------------
def _drop(data: Any, m: dict[str, Any], problems: list[str]) -> None:
    out: dict[str, Any] = {}
    if DROP_RELEASE in data:
        rel = data[DROP_RELEASE]
        out["release_command_stamp"] = _f(_stamp(rel)[0])
        out["release_command_recv"] = _f(rel.t[0])
        out["estimated_tilt_deg"] = _f(np.degrees(rel["tilt"][0]))
        out["estimated_tilt_rate_deg_s"] = _f(np.degrees(rel["tilt_rate"][0]))
        out["reason"] = rel.get("reason", [""])[0]
    if RELEASE_TRUTH in data:
        rt = data[RELEASE_TRUTH]
        tilt = float(np.degrees(rt["capsule_tilt"][0]))
        rate = float(np.degrees(rt["capsule_tilt_rate"][0]))
        tl = float(np.degrees(rt["tilt_limit"][0])) if rt["tilt_limit"][0] > 0 else TILT_LIMIT_DEG
        rl = (
            float(np.degrees(rt["tilt_rate_limit"][0]))
            if rt["tilt_rate_limit"][0] > 0
            else TILT_RATE_LIMIT_DEG_S
        )
        out.update(
            drop_epoch=_f(_stamp(rt)[0]),
            true_tilt_deg=_f(tilt),
            true_tilt_rate_deg_s=_f(rate),
            tilt_limit_deg=tl,
            tilt_rate_limit_deg_s=rl,
            tilt_met=bool(tilt < TILT_LIMIT_DEG),
            tilt_rate_met=bool(rate < TILT_RATE_LIMIT_DEG_S),
            requirement_met=bool(tilt < TILT_LIMIT_DEG and rate < TILT_RATE_LIMIT_DEG_S),
            plant_verdict=bool(rt["requirement_met"][0]),
        )
    elif "release_command_stamp" in out:
        out["drop_epoch"] = out["release_command_stamp"]
        problems.append(f"{RELEASE_TRUTH} missing: the truth at release is unknown")
    out["released"] = "drop_epoch" in out
    if not out["released"]:
        problems.append("no release in the bag (/drop/release and /plant/release_truth empty)")
    m["drop"] = out


def _window(t: np.ndarray, cond: np.ndarray, t0: float, t_end: float | None) -> dict[str, Any]:
    """First time ``cond`` held (relative to ``t0``) and the fraction it held after that."""
    out: dict[str, Any] = {"samples": int(t.size)}
    i = _first_true(t, cond)
    out["first_held_at"] = _f(t[i]) if i is not None else None
    out["time_to_first_held"] = _f(t[i] - t0) if i is not None else None
    if i is not None:
        sel = slice(i, None) if t_end is None else (t >= t[i]) & (t <= t_end)
        held = cond[sel]
        out["fraction_held_after_first"] = _f(held.mean()) if held.size else None
        edges = np.flatnonzero(np.diff(cond.astype(np.int8)) == 1)
        out["windows_opened"] = int(edges.size + (1 if cond[0] else 0))
    return out


def _windows(data: Any, m: dict[str, Any], problems: list[str]) -> None:
    t_end = m["drop"].get("drop_epoch")
    t0 = None
    if PLANT_STATE in data:
        ps = data[PLANT_STATE]
        t = _stamp(ps)
        t0 = float(t[0])
        tilt = np.degrees(ps["capsule_tilt"])
        rate = np.degrees(ps["capsule_tilt_rate"])
        cond = (tilt < TILT_LIMIT_DEG) & (rate < TILT_RATE_LIMIT_DEG_S)
        m["window_truth"] = _window(t, cond, t0, t_end)
        m["window_truth"]["t_start"] = t0
    else:
        problems.append(f"{PLANT_STATE} missing: no truth (window, pointing, estimator error)")
    if DROP_STATUS in data:
        ds = data[DROP_STATUS]
        t = _stamp(ds)
        cond = ds["tilt_ok"] & ds["tilt_rate_ok"] & ds["inputs_ok"]
        m["window_arbiter"] = _window(t, cond, t0 if t0 is not None else float(t[0]), t_end)
        inwin = np.asarray(ds["state"]) == 1
        i = _first_true(t, inwin)
        m["window_arbiter"]["first_in_window_state_at"] = _f(t[i]) if i is not None else None
        m["window_arbiter"]["inhibited_fraction"] = _f(np.mean(np.asarray(ds["state"]) == 3))
        # the arbiter is outside the lock-step loop: nothing stops a run whose arbiter joined
        # (or matched the controller's writers) late, so say it when it never judged the first
        # ticks (a replay of 2026-12-13 showed it; docs/analysis.md)
        if ESTIMATOR_STATE in data and len(data[ESTIMATOR_STATE]) and len(t):
            t_e0 = float(_stamp(data[ESTIMATOR_STATE])[0])
            late = float(t[0]) - t_e0
            m["window_arbiter"]["first_status_after_first_estimate_s"] = _f(late)
            if late > 1e-6:
                problems.append(
                    f"{DROP_STATUS} starts at t = {float(t[0]):.3f} s, {ESTIMATOR_STATE} at "
                    f"t = {t_e0:.3f} s: the arbiter never judged the first {late:.3f} s (it "
                    "joined late or its readers matched the controller's writers late)"
                )
    else:
        problems.append(f"{DROP_STATUS} missing: the arbiter's view is unknown")


def _actuator(data: Any, m: dict[str, Any], problems: list[str]) -> None:
    if ACTUATOR_STATE not in data:
        problems.append(f"{ACTUATOR_STATE} missing: no actuator metrics")
        return
    a = data[ACTUATOR_STATE]
    t = _stamp(a)
    dt = _dt(t, 0.05)
    delta = np.atleast_2d(a["delta"])
    ddot = np.atleast_2d(a["delta_dot"])
    out: dict[str, Any] = {"dt": dt}
    for j in range(delta.shape[1]):
        k = j + 1
        out[f"max_abs_delta_{k}"] = _f(np.max(np.abs(delta[:, j])))
        out[f"max_abs_delta_{k}_dot"] = _f(np.max(np.abs(ddot[:, j])))
        if "at_position_limit" in a:
            out[f"time_at_position_limit_{k}"] = _f(np.sum(a["at_position_limit"][:, j]) * dt)
        if "at_rate_limit" in a:
            out[f"time_at_rate_limit_{k}"] = _f(np.sum(a["at_rate_limit"][:, j]) * dt)
    m["actuator"] = out


def _pointing(data: Any, m: dict[str, Any]) -> None:
    if PLANT_STATE not in data:
        return
    ps = data[PLANT_STATE]
    out = {
        "rms_tilt_deg": _f(np.sqrt(np.mean(np.degrees(ps["capsule_tilt"]) ** 2))),
        "rms_theta_p_deg": _f(np.sqrt(np.mean(np.degrees(ps["theta_p"]) ** 2))),
        "rms_phi_p_deg": _f(np.sqrt(np.mean(np.degrees(ps["phi_p"]) ** 2))),
        "max_tilt_deg": _f(np.max(np.degrees(ps["capsule_tilt"]))),
        "rms_tilt_rate_deg_s": _f(np.sqrt(np.mean(np.degrees(ps["capsule_tilt_rate"]) ** 2))),
    }
    m["pointing"] = out


def pitch_spectrum(t: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum of payload pitch [rad] (Hann window, mean removed).

    Returns frequencies [Hz] and amplitudes [rad] such that a sinusoid ``A sin(2 pi f t)``
    shows as a peak of height ~``A`` at ``f``. Uniform sampling is assumed (median step).
    """
    dt = _dt(t, 0.01)
    x = np.asarray(theta, dtype=float)
    x = x - x.mean()
    w = np.hanning(x.size)
    spec = np.fft.rfft(x * w)
    amp = 2.0 * np.abs(spec) / w.sum()
    f = np.fft.rfftfreq(x.size, dt)
    return f, amp


def _spectrum(data: Any, m: dict[str, Any]) -> None:
    if PLANT_STATE not in data or len(data[PLANT_STATE]) < 16:
        return
    ps = data[PLANT_STATE]
    f, amp = pitch_spectrum(_stamp(ps), ps["theta_p"])
    k = int(np.argmax(amp[1:]) + 1)
    # parabolic interpolation of the peak on the log amplitude
    fk = f[k]
    if 1 <= k < amp.size - 1 and amp[k - 1] > 0 and amp[k + 1] > 0:
        a, b, c = np.log(amp[k - 1 : k + 2])
        p = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
        fk = f[k] + p * (f[1] - f[0])
    m["spectrum"] = {
        "peak_frequency_hz": _f(fk),
        "peak_period_s": _f(1.0 / fk) if fk > 0 else None,
        "peak_amplitude_deg": _f(np.degrees(amp[k])),
        "resolution_hz": _f(f[1] - f[0]),
    }


def _estimator(data: Any, m: dict[str, Any], problems: list[str]) -> dict[str, Any]:
    """Estimate vs truth (truth interpolated at the estimate's stamp). Returns series for plots."""
    if ESTIMATOR_STATE not in data:
        problems.append(f"{ESTIMATOR_STATE} missing: no estimator statistics")
        return {}
    if PLANT_STATE not in data:
        return {}
    es = data[ESTIMATOR_STATE]
    ps = data[PLANT_STATE]
    t_true = _stamp(ps)
    t = _stamp(es)
    valid = np.asarray(es.get("valid", np.ones(len(es), bool)), dtype=bool)
    fields = {k.lower(): k for k in ps.fields}
    series: dict[str, Any] = {}
    out: dict[str, Any] = {"valid_fraction": _f(valid.mean()) if valid.size else None}
    names_list = es["names"]
    states: dict[str, dict[str, Any]] = {}
    unmatched: set[str] = set()
    rows: dict[str, list[tuple[float, float, float]]] = {}
    for i in range(len(es)):
        if not valid[i]:
            continue
        names = list(names_list[i])
        x = np.asarray(es["x"][i], dtype=float)
        cov = np.asarray(es["covariance"][i], dtype=float)
        n = len(names)
        sig = (
            np.sqrt(np.abs(np.diag(cov.reshape(n, n)))) if cov.size == n * n else np.full(n, np.nan)
        )
        for j, name in enumerate(names):
            if name.lower() not in fields:
                unmatched.add(name)
                continue
            rows.setdefault(name, []).append((t[i], x[j], sig[j]))
    for name, r in rows.items():
        arr = np.asarray(r)
        truth = np.interp(arr[:, 0], t_true, np.asarray(ps[fields[name.lower()]], dtype=float))
        err = arr[:, 1] - truth
        sig = arr[:, 2]
        inside = np.abs(err) <= 3 * sig
        states[name] = {
            "rms_error": _f(np.sqrt(np.mean(err**2))),
            "mean_error": _f(err.mean()),
            "max_abs_error": _f(np.max(np.abs(err))),
            "mean_sigma": _f(np.nanmean(sig)),
            "within_3sigma_fraction": _f(inside.mean()),
        }
        series[name] = (arr[:, 0], err, sig)
    for key in ("capsule_tilt", "capsule_tilt_rate"):
        sel = valid
        if not np.any(sel):
            break
        truth = np.interp(t[sel], t_true, ps[key])
        err = np.asarray(es[key], dtype=float)[sel] - truth
        sig = np.asarray(es[f"{key}_sigma"], dtype=float)[sel]
        states[key] = {
            "rms_error": _f(np.sqrt(np.mean(err**2))),
            "mean_error": _f(err.mean()),
            "max_abs_error": _f(np.max(np.abs(err))),
            "mean_sigma": _f(np.nanmean(sig)),
            "within_3sigma_fraction": _f(np.mean(np.abs(err) <= 3 * sig)),
        }
        series[key] = (t[sel], err, sig)
    if unmatched:
        out["states_without_truth"] = sorted(unmatched)
    out["states"] = states
    m["estimator"] = out
    return series


def _sensors(data: Any, m: dict[str, Any]) -> None:
    out: dict[str, Any] = {}
    for topic, series in data.topics.items():
        if len(series) == 0:
            continue
        entry: dict[str, Any] = {"count": len(series)}
        stamp = _stamp(series) if "header.stamp" in series else None
        if len(series) > 1:
            span = float(series.t[-1] - series.t[0])
            entry["rate_recv_hz"] = _f((len(series) - 1) / span) if span > 0 else None
            if stamp is not None:
                span = float(stamp[-1] - stamp[0])
                entry["rate_stamp_hz"] = _f((len(series) - 1) / span) if span > 0 else None
        if topic in EXPECTED_RATES:
            expected = EXPECTED_RATES[topic]
            entry["expected_rate_hz"] = expected
            rate = entry.get("rate_stamp_hz", entry.get("rate_recv_hz"))
            entry["rate_ok"] = bool(rate is not None and abs(rate - expected) <= 0.05 * expected)
        if stamp is not None:
            entry["latency_recv_minus_stamp"] = _stats(series.t - stamp)
        if "publish_stamp" in series and stamp is not None:
            entry["latency_publish_minus_exposure"] = _stats(series["publish_stamp"] - stamp)
            entry["latency_recv_minus_publish"] = _stats(series.t - series["publish_stamp"])
        out[topic] = entry
    m["sensors"] = out


def seq_loss(seq: np.ndarray) -> dict[str, Any]:
    """Loss from a publisher counter that starts at 0 and grows by 1 per message."""
    s = np.asarray(seq, dtype=np.int64)
    if s.size == 0:
        return {"received": 0}
    d = np.diff(s)
    gaps = d[d > 1] - 1
    return {
        "received": int(s.size),
        "first_seq": int(s[0]),
        "last_seq": int(s[-1]),
        "published": int(s.max() + 1),
        "lost_in_gaps": int(gaps.sum()),
        "gaps": int(gaps.size),
        "lost_before_first": int(s[0]),
        "lost": int(s.max() + 1 - np.unique(s).size),
        "duplicates_or_reordered": int(np.sum(d <= 0)),
    }


def _loss(data: Any, m: dict[str, Any], problems: list[str]) -> None:
    out: dict[str, Any] = {}
    stats = (data.recorder_stats or {}).get("counts", {})
    for topic, series in data.topics.items():
        entry: dict[str, Any] = {"in_bag": len(series)}
        if "seq" in series and len(series):
            order = np.argsort(_stamp(series), kind="stable")
            seq = np.asarray(series["seq"])[order]
            if "node" in series:  # several publishers (SensorSync): one counter per node
                nodes = np.asarray(series["node"], dtype=object)[order]
                per = {str(n): seq_loss(seq[nodes == n]) for n in sorted(set(nodes))}
                entry["publishers"] = per
                for key in ("received", "published", "lost", "lost_in_gaps", "gaps"):
                    entry[key] = int(sum(v[key] for v in per.values()))
            else:
                entry.update(seq_loss(seq))
        if topic in stats:
            entry["recorder_count"] = int(stats[topic])
            if int(stats[topic]) != len(series):
                problems.append(
                    f"{topic}: recorder wrote {stats[topic]} messages, bag holds {len(series)}"
                )
        out[topic] = entry
    total = sum(int(v.get("lost", 0)) for v in out.values())
    m["loss"] = {"total_lost": total, "topics": out}
    ledger = Path(data.path).parent / "ledger"  # a SIL run's: what every node sent
    if ledger.is_dir() and any(ledger.glob("*.json")):
        from .loss import account, lines, read_ledger

        acc = account(read_ledger(ledger), {t: len(s) for t, s in data.topics.items()})
        m["loss"]["accounting"] = acc
        m["loss"]["total_lost"] = max(total, acc["lost"])
        problems.extend(lines(acc))


def _control_latency(data: Any, m: dict[str, Any], problems: list[str]) -> None:
    if ACTUATOR_COMMAND not in data:
        problems.append(f"{ACTUATOR_COMMAND} missing: no control latency")
        return
    cmd = data[ACTUATOR_COMMAND]
    stamp = _stamp(cmd)
    out: dict[str, Any] = {}
    if "source_stamp" in cmd:
        src = np.asarray(cmd["source_stamp"], dtype=float)
        ok = src > 0
        out["stamp_minus_source_stamp"] = _stats((stamp - src)[ok])
        # receive-time latency: command received - newest sensor sample with that stamp received
        recv: dict[float, float] = {}
        for topic in SENSOR_TOPICS:
            if topic in data:
                s = data[topic]
                for ts, tr in zip(np.round(_stamp(s), 6), s.t, strict=False):
                    if ts not in recv or tr < recv[ts]:
                        recv[float(ts)] = float(tr)
        lat = [
            tc - recv[float(ts)]
            for ts, tc, good in zip(np.round(src, 6), cmd.t, ok, strict=False)
            if good and float(ts) in recv
        ]
        out["recv_command_minus_recv_sensor"] = _stats(np.asarray(lat))
        out["matched_commands"] = len(lat)
        # the same with the recorder's system receive times (resolution finer than a /clock
        # step; meaningful in real-time and in lock-step runs alike)
        rt = data.receive_times
        if ACTUATOR_COMMAND in rt:
            # keys: stamps in whole microseconds (float seconds of a system-time stamp are
            # exact to ~0.2 us only)
            def us(ns: np.ndarray) -> list[int]:
                return ((np.asarray(ns, dtype=np.int64) + 500) // 1000).tolist()

            sys_recv: dict[int, int] = {}
            for topic in SENSOR_TOPICS:
                if topic in rt:
                    for ts, tr in zip(us(rt[topic][0]), rt[topic][1].tolist(), strict=True):
                        if ts not in sys_recv or tr < sys_recv[ts]:
                            sys_recv[ts] = tr
            cmd_recv = dict(
                zip(us(rt[ACTUATOR_COMMAND][0]), rt[ACTUATOR_COMMAND][1].tolist(), strict=True)
            )
            src_ns = np.round(src * 1e6).astype(np.int64).tolist()
            st_ns = np.round(stamp * 1e6).astype(np.int64).tolist()
            lat_sys = [
                (cmd_recv[c] - sys_recv[s_]) * 1e-9
                for c, s_, good in zip(st_ns, src_ns, ok, strict=False)
                if good and c in cmd_recv and s_ in sys_recv
            ]
            out["system_recv_command_minus_recv_sensor"] = _stats(np.asarray(lat_sys))
    out["recv_minus_stamp"] = _stats(cmd.t - stamp)
    out["time_source"] = (data.recorder_stats or {}).get("time_source", "unknown")
    m["control_latency"] = out


def compute_metrics(data: Any) -> dict[str, Any]:
    """Every metric that the bag's topics allow (see module docstring)."""
    problems = list(data.problems)
    m: dict[str, Any] = {
        "bag": {
            "path": str(data.path),
            "start": _f(data.start),
            "end": _f(data.end),
            "duration": _f(data.end - data.start),
            "topics": {k: len(v) for k, v in data.topics.items()},
            "time_source": (data.recorder_stats or {}).get("time_source", "unknown"),
        }
    }
    _drop(data, m, problems)
    _windows(data, m, problems)
    _actuator(data, m, problems)
    _pointing(data, m)
    _spectrum(data, m)
    series = _estimator(data, m, problems)
    _sensors(data, m)
    _loss(data, m, problems)
    _control_latency(data, m, problems)
    m["problems"] = problems
    m["_series"] = series  # removed before writing JSON
    return m


def analyze(bag_path: str | Path, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Analyse ``bag_path``; write metrics.json, figures and report.html to ``out_dir``.

    ``out_dir`` defaults to ``<bag>_analysis`` beside the bag. Returns the metrics dict.
    """
    from balloon_tools.bag import read_bag

    bag_path = Path(bag_path)
    out = Path(out_dir) if out_dir is not None else bag_path.with_name(bag_path.name + "_analysis")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = read_bag(bag_path, stamps_only=STAMPS_ONLY)
    t_read = time.perf_counter() - t0
    metrics = compute_metrics(data)
    series = metrics.pop("_series")
    cut = cut_short(bag_path, data)
    if cut is not None:  # a complete run's metrics have no such key
        metrics["cut_short"] = cut
        metrics["problems"].insert(
            0,
            f"cut short: the flight ends at {cut['end_s']:.2f} s of the {cut['planned_s']:g} s "
            f"planned ({cut['why']}): not a complete run",
        )
    from balloon_tools import report

    try:
        metrics["figures"] = report.make_figures(data, metrics, series, out)
    except Exception as exc:
        metrics["problems"].append(f"figures failed: {exc!r}")
        metrics["figures"] = {}
    metrics["timing"] = {"read_s": round(t_read, 3), "total_s": round(time.perf_counter() - t0, 3)}
    from balloon_common.atomic import write_text_atomic

    write_text_atomic(out / "metrics.json", json.dumps(metrics, indent=2, default=str) + "\n")
    report.write_html(metrics, out / "report.html")
    metrics["timing"]["total_s"] = round(time.perf_counter() - t0, 3)
    return metrics


def cut_short(bag_path: Path, data: Any) -> dict[str, Any] | None:
    """``{"planned_s", "end_s", "why"}`` when the bag of a ``scripts/sil.sh`` run ends before
    the flight it planned (``params/run.json`` beside the bag), else None (also for a bag
    without that file, and for a ``--stop-on-release`` run that released).

    ``why``: the run's ``status.txt`` (sil.sh writes the cause of a stop there; "flying" means
    sil.sh itself was killed) or, without one, "unknown"."""
    run_dir = bag_path.parent
    try:
        plan = json.loads((run_dir / "params" / "run.json").read_text())
        planned = float(plan["duration"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    states = data[PLANT_STATE] if PLANT_STATE in data else None
    end = float(_stamp(states).max()) if states is not None and len(states) else 0.0
    released = "/drop/release" in data and len(data["/drop/release"]) > 0
    if end >= planned - 0.011 or (plan.get("stop_on_release") and released):
        return None
    try:
        why = (run_dir / "status.txt").read_text().strip() or "unknown"
    except OSError:
        why = "unknown"
    return {"planned_s": planned, "end_s": round(end, 3), "why": why}


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------
def _run(args: argparse.Namespace) -> int:
    bag = Path(args.bag)
    if not bag.exists():
        print(f"balloon analyze: bag not found: {bag}", file=__import__("sys").stderr)
        return 2
    try:
        metrics = analyze(bag, args.out)
    except Exception as exc:  # not a bag at all (a readable-but-damaged bag is analysed)
        import sys

        print(f"balloon analyze: cannot read {bag} as a rosbag2 bag: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(metrics, indent=2, default=str))
        return 0
    out = Path(args.out) if args.out else bag.with_name(bag.name + "_analysis")
    drop = metrics.get("drop", {})
    if drop.get("released"):
        print(
            f"drop at t={drop.get('drop_epoch'):.2f} s: true tilt {drop.get('true_tilt_deg')} deg,"
            f" rate {drop.get('true_tilt_rate_deg_s')} deg/s -> requirement "
            f"{'MET' if drop.get('requirement_met') else 'NOT met'}"
        )
    else:
        print("no release in this bag")
    print(f"messages lost: {metrics['loss']['total_lost']}")
    for p in metrics["problems"]:
        print(f"note: {p}")
    print(f"report: {out / 'report.html'}  metrics: {out / 'metrics.json'}")
    return 0


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``analyze BAG [--out DIR] [--json]`` to a ``balloon`` CLI's subparsers."""
    p = subparsers.add_parser(
        "analyze",
        help="metrics, figures and an HTML report from a bag",
        description="Analyse a bag of the balloon graph: drop epoch and truth at release, "
        "drop window, actuator use, pointing, estimator error, sensor rates and latencies, "
        "message loss, control latency; writes metrics.json, PNG figures, report.html.",
    )
    p.add_argument("bag", help="rosbag2 directory (mcap or sqlite3), may be truncated")
    p.add_argument("--out", help="output directory (default: <bag>_analysis)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_run)
    r = subparsers.add_parser(
        "repair",
        help="make a bag whose recorder was killed readable (in place)",
        description="Repair, in place, a bag left without its summary and metadata by a killed "
        "recorder: every flushed chunk is kept (a prefix of the flight), the partial tail is "
        "cut. A complete bag is left alone. Exit code 0, 2 for a path that is not a bag.",
    )
    r.add_argument("bag", help="rosbag2 directory (mcap or sqlite3)")
    r.set_defaults(func=_repair)
    return p


def _repair(args: argparse.Namespace) -> int:
    from .bag import reindex

    try:
        info = reindex(args.bag)
    except (OSError, ValueError) as exc:
        print(f"balloon repair: error: {exc}", file=sys.stderr)
        return 2
    if not info["repaired"]:
        print(f"{args.bag}: complete, nothing to repair")
    else:
        chunks = f" in {info['chunks']} chunks" if info.get("chunks") else ""
        print(
            f"{args.bag}: repaired: {info['messages']} messages{chunks} kept, "
            f"{info['dropped_bytes']} bytes of a partial tail dropped"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m balloon_tools.analysis BAG ...`` (same as ``balloon analyze``)."""
    parser = argparse.ArgumentParser(prog="balloon")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(
        ["analyze", *(argv if argv is not None else __import__("sys").argv[1:])]
    )
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
