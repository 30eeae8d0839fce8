"""`balloon replay BAG`: lock-step replay of a recorded flight through fresh flight software.

The regression test of the flight software against recorded flights (issue 6). The recorded
inputs of the estimator/controller -- ``/sensors/imu``, ``/sensors/encoder``,
``/sensors/star_tracker``, ``/sensors/mag``, ``/sensors/sync``, ``/plant/actuator_state``,
``/clock`` and, in perfect-measurement runs, ``/plant/state`` -- are republished, as the very CDR
bytes of the bag, tick by tick on the recorded sim time into fresh ``controller`` and ``arbiter``
node processes (run with the parameter files the flight ran with, ``DIR/params``), while a fresh
``recorder`` writes the replay's own bag. Tick k's inputs are the messages the original graph
delivered between the commands of ticks k-1 and k: the actuator state and the syncs stamped t_k
and, per sensor topic, the messages up to the count the sensor node announced in its sync of
t_k (``/plant/state`` and unannounced topics by stamp in (t_{k-1}, t_k]). The player publishes
tick k+1 only once the new controller's ``/actuator/command`` of t_k has arrived: the controller
sees exactly what it saw in flight, in lock-step, so its outputs must be bit-identical.

The comparison (:func:`compare_bags`, ROS-free) matches messages by header stamp and compares
every field, bit for bit, of ``/actuator/command``, ``/estimator/state``,
``/controller/status``, ``/drop/status`` and ``/drop/release``; it reports the number of ticks
compared and the first divergence (tick time, topic, field, original and replayed value).

Output (``--out``, default ``<run dir>/replay-<UTC time>``): ``bag/`` (the replay's bag),
``params/`` (the parameter files the nodes ran with, ``--set`` overrides applied), ``logs/``,
``replay.json`` (the report; also printed with ``--json``).

Every message the player played and the nodes published must be in the replay's bag
(:func:`balloon_tools.loss.account`, per topic in ``replay.json`` ``bag_accounting``).

Exit codes: 0 identical, nothing lost; 1 divergence, a node failure during the replay, or a
bag that misses messages (each printed);
2 bad input (no bag, no parameter files, missing topics, bad ``--set``); 130 interrupted.
Every child runs in its own session and is stopped in every outcome (and gets SIGTERM should
this process die).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from balloon_common.cdr import header_stamp_ns
from balloon_common.topics import ACTUATOR_COMMAND as CMD
from balloon_common.topics import ACTUATOR_STATE as ACT
from balloon_common.topics import CLOCK, DROP_RELEASE, DROP_STATUS, ENCODER, IMU, MAG, PLANT_STATE
from balloon_common.topics import CONTROLLER_STATUS as STATUS
from balloon_common.topics import ESTIMATOR_STATE as EST
from balloon_common.topics import SENSOR_SYNC as SYNC
from balloon_common.topics import STAR_TRACKER as STAR

from .loss import account, missing_ledgers, read_ledger
from .loss import lines as loss_lines

__all__ = [
    "INPUT_TOPICS",
    "OUTPUT_TOPICS",
    "BadInput",
    "Flight",
    "compare_bags",
    "load_flight",
    "register",
    "run_replay",
]

#: republished topics, in the order they are published within a tick
INPUT_TOPICS = (CLOCK, IMU, MAG, ENCODER, STAR, PLANT_STATE, SYNC, ACT)
#: compared topics, in the order a divergence at the same tick is reported
OUTPUT_TOPICS = (CMD, EST, STATUS, DROP_STATUS, DROP_RELEASE)
REQUIRED_INPUTS = (IMU, ENCODER, STAR, SYNC, ACT)
REQUIRED_OUTPUTS = (CMD, EST)
EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
NODE_EXES = {  # node -> (package, executable)
    "controller": ("balloon_controller", "controller_node"),
    "arbiter": ("balloon_controller", "arbiter_node"),
    "recorder": ("balloon_tools", "recorder_node"),
}


class BadInput(Exception):
    """The bag or the parameter files cannot be replayed (exit code 2)."""


# --------------------------------------------------------------------------------------------
# reading the flight (ROS-free)
# --------------------------------------------------------------------------------------------
@dataclass
class Tick:
    k: int  # plant step index of the tick (t = k * dt_plant)
    stamp_ns: int
    msgs: list[tuple[str, bytes]]


@dataclass
class Flight:
    bag: Path
    types: dict[str, str]  # topic -> msgtype
    ticks: list[Tick]
    outputs: dict[str, list[tuple[int, bytes]]]  # topic -> [(stamp ns, raw)]
    counts: dict[str, int]  # messages per topic in the bag
    dt_ns: int
    perfect: bool
    warnings: list[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return (self.ticks[-1].stamp_ns - self.ticks[0].stamp_ns) * 1e-9 if self.ticks else 0.0

    def recorded_until_ns(self) -> dict[str, int]:
        """Per output topic of every tick (not the release), its last recorded stamp."""
        return {t: v[-1][0] for t, v in self.outputs.items() if v and t != DROP_RELEASE}


def _read_raw(bag: Path) -> tuple[dict[str, str], dict[str, list[bytes]]]:
    from rosbags.highlevel import AnyReader

    from .bag import make_typestore

    types: dict[str, str] = {}
    raws: dict[str, list[bytes]] = {}
    with AnyReader([bag], default_typestore=make_typestore()) as reader:
        for conn in reader.connections:
            types[conn.topic] = conn.msgtype
        for conn, _t, raw in reader.messages():
            raws.setdefault(conn.topic, []).append(bytes(raw))
    return types, raws


def load_flight(bag: str | Path, dt_plant: float, perfect: bool) -> Flight:
    """Split a SIL bag into the per-tick input groups and the recorded outputs.

    Raises :class:`BadInput` naming what is missing.
    """
    from .bag import is_incomplete, make_typestore

    bag = Path(bag)
    if not bag.exists():
        raise BadInput(f"no bag at {bag}")
    if is_incomplete(bag):
        raise BadInput(
            f"bag {bag} was not closed (recorder killed?): repair it first with "
            f"`balloon repair {bag}` (the replay then compares the flight as far as it was "
            "recorded)"
        )
    try:
        types, raws = _read_raw(bag)
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise BadInput(f"bag {bag} is unreadable: {exc}") from exc
    need = list(REQUIRED_INPUTS) + list(REQUIRED_OUTPUTS) + ([PLANT_STATE] if perfect else [])
    missing = [t for t in need if not raws.get(t)]
    if missing:
        raise BadInput(
            f"bag {bag} lacks the topic(s) {', '.join(missing)} (with messages): "
            "it is not a lock-step SIL bag of the whole graph"
        )
    store = make_typestore()
    dt_ns = round(dt_plant * 1e9)
    warnings: list[str] = []

    def sort_key_seq(topic: str):
        out = []
        for i, raw in enumerate(raws.get(topic, [])):
            m = store.deserialize_cdr(raw, types[topic])
            out.append(((m.seq, header_stamp_ns(raw), i), raw))
        return [r for _k, r in sorted(out, key=lambda x: x[0])]

    def sort_by_stamp(topic: str) -> list[tuple[int, bytes]]:
        rows = [(header_stamp_ns(r), i, r) for i, r in enumerate(raws.get(topic, []))]
        rows.sort(key=lambda x: (x[0], x[1]))
        return [(s, r) for s, _i, r in rows]

    # sensor streams in publication order (seq where the message has one, else stamp)
    streams: dict[str, list[bytes]] = {
        IMU: [r for _s, r in sort_by_stamp(IMU)],
        MAG: [r for _s, r in sort_by_stamp(MAG)],
        ENCODER: sort_key_seq(ENCODER),
        STAR: sort_key_seq(STAR),
    }
    acts = {}
    for s, r in sort_by_stamp(ACT):
        acts.setdefault(round(s / dt_ns), r)
    syncs: dict[int, list[tuple[bytes, Any]]] = {}
    for s, r in sort_by_stamp(SYNC):
        syncs.setdefault(round(s / dt_ns), []).append((r, store.deserialize_cdr(r, types[SYNC])))
    clocks: dict[int, list[bytes]] = {}
    for s, r in sort_by_stamp(CLOCK):
        clocks.setdefault(round(s / dt_ns), []).append(r)
    truths = sort_by_stamp(PLANT_STATE) if perfect else []
    announced = {
        m.topics[j] for lst in syncs.values() for _r, m in lst for j in range(len(m.topics))
    }
    pos = dict.fromkeys(streams, 0)
    ti = 0
    ticks: list[Tick] = []
    prev_ns = -(1 << 62)
    for k in sorted(acts):
        t_ns = k * dt_ns
        msgs: list[tuple[str, bytes]] = [(CLOCK, r) for r in clocks.get(k, [])]
        counts: dict[str, int] = {}
        for _r, m in syncs.get(k, []):
            for topic, n in zip(m.topics, m.published, strict=False):
                counts[topic] = max(counts.get(topic, 0), int(n))
        for topic, stream in streams.items():
            if topic in counts:
                end = counts[topic]
                if end > len(stream):
                    raise BadInput(
                        f"{topic}: the sync of t = {t_ns * 1e-9:.3f} s announces "
                        f"{end} messages, the bag holds {len(stream)} (lossy bag)"
                    )
            elif topic in announced:
                end = pos[topic]  # announced by a node that sent no sync at t_k: nothing new
            else:  # not counted by any sync: by stamp
                end = pos[topic]
                while end < len(stream) and header_stamp_ns(stream[end]) <= t_ns:
                    end += 1
            msgs += [(topic, r) for r in stream[pos[topic] : end]]
            pos[topic] = max(pos[topic], end)
        while ti < len(truths) and truths[ti][0] <= t_ns:
            if truths[ti][0] > prev_ns:
                msgs.append((PLANT_STATE, truths[ti][1]))
            ti += 1
        msgs += [(SYNC, r) for r, _m in syncs.get(k, [])]
        msgs.append((ACT, acts[k]))
        ticks.append(Tick(k, t_ns, msgs))
        prev_ns = t_ns
    left = {t: len(s) - pos[t] for t, s in streams.items() if len(s) > pos[t]}
    if left:
        warnings.append(f"messages after the last tick, not replayed: {left}")
    outputs = {t: sort_by_stamp(t) for t in OUTPUT_TOPICS if t in raws}
    return Flight(
        bag=bag,
        types=types,
        ticks=ticks,
        outputs=outputs,
        counts={t: len(v) for t, v in raws.items()},
        dt_ns=dt_ns,
        perfect=perfect,
        warnings=warnings,
    )


# --------------------------------------------------------------------------------------------
# comparison (ROS-free)
# --------------------------------------------------------------------------------------------
def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    return bool(a == b)


def _show(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else repr(v)
    if hasattr(v, "tolist"):
        return v.tolist()
    return v if isinstance(v, (int, str, bool)) or v is None else repr(v)


def first_field_difference(a: Any, b: Any, prefix: str = "") -> tuple[str, Any, Any] | None:
    """First field (dotted name, index in brackets) where two decoded messages differ, bitwise."""
    import numpy as np

    if dataclasses.is_dataclass(a):
        for name in (f.name for f in dataclasses.fields(a)):
            d = first_field_difference(
                getattr(a, name), getattr(b, name), f"{prefix}.{name}" if prefix else name
            )
            if d is not None:
                return d
        return None
    if isinstance(a, np.ndarray) or isinstance(a, (list, tuple)):
        la, lb = len(a), len(b)
        for i in range(min(la, lb)):
            d = first_field_difference(_py(a[i]), _py(b[i]), f"{prefix}[{i}]")
            if d is not None:
                return d
        if la != lb:
            return (f"{prefix} (length)", la, lb)
        return None
    return None if _same(_py(a), _py(b)) else (prefix, _show(_py(a)), _show(_py(b)))


def _py(v: Any) -> Any:
    return v.item() if hasattr(v, "item") and not hasattr(v, "__len__") else v


def compare_bags(
    original: dict[str, list[tuple[int, bytes]]],
    replayed: dict[str, list[tuple[int, bytes]]],
    types: dict[str, str],
    until_ns: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Compare the recorded and replayed outputs, matched by header stamp; bit for bit.

    ``until_ns``: per topic, where the original recording stops (a cut-short flight); later
    replayed stamps are counted (``beyond_original``), not compared."""
    from .bag import make_typestore

    store = make_typestore()
    per_topic: dict[str, Any] = {}
    firsts = []
    for rank, topic in enumerate(OUTPUT_TOPICS):
        orig = original.get(topic, [])
        rep = replayed.get(topic, [])
        if not orig and not rep:
            continue
        om: dict[int, bytes] = {}
        for s, r in orig:
            om.setdefault(s, r)
        rm: dict[int, bytes] = {}
        beyond = 0
        end = (until_ns or {}).get(topic)
        for s, r in rep:
            if end is not None and s > end:
                beyond += 1
                continue
            rm.setdefault(s, r)
        diffs = 0
        first = None
        for s in sorted(set(om) | set(rm)):
            a, b = om.get(s), rm.get(s)
            if a == b:
                continue
            diffs += 1
            if first is not None:
                continue
            if a is None or b is None:
                first = {
                    "field": "<message>",
                    "original": "present" if a else "missing",
                    "replayed": "present" if b else "missing",
                }
            else:
                ma = store.deserialize_cdr(a, types[topic])
                mb = store.deserialize_cdr(b, types[topic])
                d = first_field_difference(ma, mb)
                if d is None:  # same values, different bytes (padding): not a divergence
                    diffs -= 1
                    continue
                name, va, vb = d
                if topic == EST and name.startswith("x["):
                    i = int(name[2 : name.index("]")])
                    if i < len(ma.names):
                        name += f" ({ma.names[i]})"
                first = {"field": name, "original": va, "replayed": vb}
            first = {"t": s * 1e-9, "topic": topic, **first}
            firsts.append((s, rank, first))
        per_topic[topic] = {
            "original": len(om),
            "replayed": len(rm),
            "compared": len(set(om) & set(rm)),
            "differing": diffs,
            "first_divergence": first,
            "beyond_original": beyond,
        }
    firsts.sort(key=lambda x: (x[0], x[1]))
    first = firsts[0][2] if firsts else None
    return {
        "identical": first is None,
        "ticks_compared": per_topic.get(CMD, {}).get("compared", 0),
        "topics": per_topic,
        "first_divergence": first,
        "original_ends_s": None if not until_ns else min(until_ns.values()) * 1e-9,
    }


def summary_line(report: dict[str, Any]) -> str:
    n = report["ticks_compared"]
    end = report.get("original_ends_s")
    upto = "" if end is None else f" up to t = {end:.3f} s, where the original recording stops"
    if report["identical"]:
        counts = ", ".join(f"{t} {v['compared']}" for t, v in report["topics"].items())
        return f"replay IDENTICAL{upto}: {n} ticks compared bit for bit ({counts})"

    def where(f: dict[str, Any]) -> str:
        return (
            f"t = {f['t']:.3f} s on {f['topic']} field {f['field']}: original "
            f"{f['original']!r}, replayed {f['replayed']!r}"
        )

    f = report["first_divergence"]
    ndiff = ", ".join(
        f"{t} {v['differing']}" for t, v in report["topics"].items() if v["differing"]
    )
    cmd = report["topics"].get(CMD, {}).get("first_divergence")
    if f["topic"] == CMD:
        cmd_text = ""
    elif cmd is None:
        cmd_text = "; the commands themselves are identical"
    else:
        cmd_text = f"; first command divergence at {where(cmd)}"
    return (
        f"replay DIVERGED: first at {where(f)}{cmd_text} (differing messages: {ndiff}; "
        f"{n} ticks compared{upto})"
    )


# --------------------------------------------------------------------------------------------
# parameters
# --------------------------------------------------------------------------------------------
def _parse_set(items: list[str]) -> dict[str, Any]:
    import yaml

    from balloon_controller.node_common import NODE_PARAMS
    from balloon_controller.params import SPEC

    out: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise BadInput(f"--set expects NAME=VALUE, got {item!r}")
        if name not in SPEC and name not in NODE_PARAMS:
            raise BadInput(f"--set: unknown flight-software parameter {name!r}")
        try:
            out[name] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise BadInput(f"--set {name}: value {value!r} is not YAML: {exc}") from exc
    return out


def _load_params(path: Path) -> dict[str, Any]:
    import yaml

    if not path.is_file():
        raise BadInput(f"parameter file {path} is missing")
    doc = yaml.safe_load(path.read_text())
    try:
        return doc["/**"]["ros__parameters"]
    except (TypeError, KeyError):
        raise BadInput(
            f"{path}: expected '/**: ros__parameters: ...' (from balloon sil-config)"
        ) from None


def _set_nested(d: dict[str, Any], name: str, value: Any) -> None:
    *parents, leaf = name.split(".")
    for p in parents:
        d = d.setdefault(p, {})
    d[leaf] = value


def _get_nested(d: dict[str, Any], name: str, default: Any = None) -> Any:
    for p in name.split("."):
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    return d


def prepare_params(params_dir: Path, out: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """Write OUT/params/{controller,arbiter,recorder}.yaml from the run's files + overrides."""
    import yaml

    from balloon_controller.lqr import weights_path
    from balloon_controller.params import SPEC, load_config

    dst = out / "params"
    dst.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {}
    for node in ("controller", "arbiter"):
        p = _load_params(params_dir / f"{node}.yaml")
        for name, value in overrides.items():
            _set_nested(p, name, value)
        for key in ("plant_params_file", "controller.gains_file", "controller.weights_file"):
            f = _get_nested(p, key, "")
            if key == "controller.weights_file" and f and weights_path(f).is_file():
                continue  # a file here or a packaged one by its bare name (lqr.weights_path)
            if f and not Path(f).is_file():
                moved = params_dir / Path(f).name  # run directory moved since the flight
                if not moved.is_file():
                    raise BadInput(f"{params_dir / (node + '.yaml')}: {key} = {f} does not exist")
                _set_nested(p, key, str(moved.resolve()))
        flat: dict[str, Any] = {}

        def walk(d: dict[str, Any], prefix: str, flat: dict[str, Any] = flat) -> None:
            for k, v in d.items():
                if isinstance(v, dict):
                    walk(v, f"{prefix}{k}.")
                else:
                    flat[f"{prefix}{k}"] = v

        walk(p, "")
        try:
            load_config(overrides={k: v for k, v in flat.items() if k in SPEC})
        except ValueError as exc:
            raise BadInput(f"{node} parameters: {exc}") from exc
        if node == "controller":
            info = flat
        (dst / f"{node}.yaml").write_text(
            f"# {node} parameters of a replay, from {params_dir / (node + '.yaml')}"
            + (f" with --set {overrides}" if overrides else "")
            + "\n"
            + yaml.safe_dump({"/**": {"ros__parameters": p}}, sort_keys=False)
        )
    rec = {"use_sim_time": True}
    (dst / "recorder.yaml").write_text(
        "# recorder parameters of a replay\n"
        + yaml.safe_dump({"/**": {"ros__parameters": rec}}, sort_keys=False)
    )
    return info


# --------------------------------------------------------------------------------------------
# child processes
# --------------------------------------------------------------------------------------------
def _preexec() -> None:  # in the child: die with us (SIGTERM) even if we are SIGKILLed
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def _executable(package: str, exe: str) -> str:
    candidates = []
    try:
        from ament_index_python.packages import get_package_prefix

        prefix = Path(get_package_prefix(package))
        candidates += [prefix / "lib" / package / exe, prefix / "bin" / exe]
    except Exception:
        pass
    root = Path(__file__).resolve().parents[3] / "install" / package
    candidates += [root / "lib" / package / exe, root / "bin" / exe]
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    raise BadInput(f"executable {exe} of {package} not found (run scripts/setup.sh)")


class Children:
    """The replay's node processes, each in its own session; stopped in every outcome."""

    def __init__(self, logs: Path, env: dict[str, str]) -> None:
        self.logs, self.env = logs, env
        self.procs: dict[str, Any] = {}
        self.files: dict[str, Any] = {}

    def start(self, name: str, argv: list[str]) -> None:
        import subprocess

        log = open(self.logs / f"{name}.log", "w")
        self.files[name] = log
        self.procs[name] = subprocess.Popen(
            argv,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_preexec,
        )

    def log_text(self, name: str) -> str:
        try:
            return (self.logs / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def stop(self, name: str, sig: int = signal.SIGINT, timeout: float = 10.0) -> int | None:
        import subprocess

        p = self.procs.get(name)
        if p is None:
            return None
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=5)
                rc = 124
                self._close(name)
                return rc
        self._close(name)
        return p.returncode

    def _close(self, name: str) -> None:
        f = self.files.pop(name, None)
        if f is not None:
            f.close()

    def stop_all(self) -> None:
        """Stop whatever still runs: SIGINT (the recorder last: it closes its bag), then
        SIGKILL for a node that ignores it."""
        for name in ("controller", "arbiter", "recorder", *self.procs):
            if name in self.procs and self.procs[name].poll() is None:
                self.stop(name, signal.SIGINT, 30.0 if name == "recorder" else 10.0)
            self._close(name)


def _follower_lags(params_dir: Path) -> dict[str, int]:
    """How far the player may run ahead of the recorder and the arbiter [ns sim]: the flight's
    own pacing (its plant.yaml, else the plant's defaults)."""
    from balloon_plant.node import FOLLOWERS, NODE_PARAMS

    path = params_dir / "plant.yaml"
    plant = _load_params(path) if path.is_file() else {}
    return {
        topic: round(float(plant.get(name, NODE_PARAMS[name][0])) * 1e9)
        for topic, name in FOLLOWERS.items()
    }


def _free_domain() -> tuple[int, Any]:
    """A ROS domain id in [20, 120] held with sil.sh's lock files for the life of the replay."""
    import fcntl

    for d in range(20, 121):
        f = open(f"/tmp/balloon-ros-domain-{d}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return d, f
        except OSError:
            f.close()
    raise BadInput("no free ROS domain id in [20, 120]; give one with --domain-id")


# --------------------------------------------------------------------------------------------
# the replay
# --------------------------------------------------------------------------------------------
class _Interrupted(Exception):
    pass


class _NodeFailed(Exception):
    pass


#: readers each output topic needs before playback: the player and the recorder, and the
#: arbiter for the controller's two outputs it pairs (a count of 2 there let playback start
#: before the arbiter was discovered: it then missed the first ticks, CI of 2026-12-13)
OUTPUT_READERS = {CMD: 2, EST: 3, STATUS: 3, DROP_STATUS: 2, DROP_RELEASE: 2}


def first_tick_missing(
    flight: Flight, tick_ns: int, captured: dict[str, list[tuple[int, bytes]]]
) -> str | None:
    """Why the first played tick is not complete yet, or None when it is (ROS-free).

    The arbiter is outside the lock-step loop: nothing waits for it, so if its readers of
    /estimator/state or /controller/status matched after tick 0 was published it silently
    misses the first ticks and every later status differs. Its answer to the first tick is
    therefore awaited like the controller's command: the original's status at that stamp
    must come back (a later first status means tick 0 is lost for good).
    """
    want = [s for s, _r in flight.outputs.get(DROP_STATUS, []) if s == tick_ns]
    if not want:  # the original arbiter said nothing at the first tick: nothing to await
        return None
    got = sorted(s for s, _r in captured.get(DROP_STATUS, []))
    if got and got[0] == tick_ns:
        return None
    t = tick_ns * 1e-9
    if got:
        return (
            f"the arbiter's first /drop/status is for t = {got[0] * 1e-9:.3f} s, not the "
            f"first tick t = {t:.3f} s: its readers matched the controller's writers too late"
        )
    return f"no /drop/status for the first tick (t = {t:.3f} s) from the replayed arbiter"


class _FirstTickLost(Exception):
    """The fresh controller never answered tick 0: its readers matched the player's writers
    too late (the lock-step start-up race, docs/faults.md D7). Nothing was fed: start over."""


def _play_once(
    flight: Flight,
    out: Path,
    kids: Children,
    domain: int,
    perfect: bool,
    stop: dict[str, Any],
    wall0: float,
    tick_timeout: float,
    startup_timeout: float,
    settle: float,
    first_tick_timeout: float,
    lags: dict[str, int],
    log,
) -> tuple[dict[str, list[tuple[int, bytes]]], float, float, dict[str, Any], dict[str, int]]:
    """One attempt: start the nodes, play every tick, stop the nodes.

    Returns (captured outputs, playback wall time, start-up wall time, node exit codes,
    messages the player sent per topic).
    """
    node = None
    rclpy = None
    try:
        exes = {n: _executable(*pe) for n, pe in NODE_EXES.items()}
        kids.start(
            "recorder",
            [
                exes["recorder"],
                "-o",
                str(out / "bag"),
                "--ros-args",
                "--params-file",
                str(out / "params" / "recorder.yaml"),
                "-r",
                "__node:=recorder",
            ],
        )
        for n in ("arbiter", "controller"):
            kids.start(
                n,
                [
                    exes[n],
                    "--ros-args",
                    "--params-file",
                    str(out / "params" / f"{n}.yaml"),
                    "-r",
                    f"__node:={n}",
                ],
            )

        import rclpy as _rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from balloon_common.ledger import CountingNode, sent_counts
        from balloon_common.pacing import FollowerPacer
        from balloon_common.qos import CLOCK_QOS, DATA_QOS, DECISION_QOS, FOLLOWER_QOS, OUTPUT_QOS
        from balloon_common.topics import ALL_TOPICS, RECORDER_PROGRESS
        from balloon_msgs.msg import Progress

        rclpy = _rclpy
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        node = CountingNode("replay_player")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # the player is the lock-stepped publisher here: it paces itself with the recorder and
        # the arbiter as the plant does in flight, else a recorder that falls behind loses
        # what the writers' KEEP_LAST histories overwrite (balloon_common.pacing)
        pacer = FollowerPacer(node, lags)
        recorder_taken = [0]  # messages the recorder has taken (its /recorder/progress)

        def on_recorder_progress(msg: Progress) -> None:
            recorder_taken[0] = max(recorder_taken[0], int(msg.received))

        def recorder_caught_up(timeout: float) -> bool:
            """Wait until the recorder has taken what the player sent and what the nodes
            published so far (the player takes all of it itself)."""
            expected = sum(n for t, n in sent_counts([node]).items() if t in ALL_TOPICS)
            expected += sum(len(captured[t]) for t in OUTPUT_TOPICS if t in ALL_TOPICS)
            deadline = time.monotonic() + timeout
            while recorder_taken[0] < expected:
                if time.monotonic() > deadline:
                    return False
                executor.spin_once(timeout_sec=0.05)
                check()
            return True

        node.create_subscription(Progress, RECORDER_PROGRESS, on_recorder_progress, FOLLOWER_QOS)

        def check() -> None:
            if stop["sig"] is not None:
                raise _Interrupted()
            dead = kids.dead()
            if dead:
                n = dead[0]
                tail = "\n".join(kids.log_text(n).splitlines()[-15:])
                rc = kids.procs[n].returncode
                msg = f"node '{n}' exited with code {rc}; its log ({out / 'logs'}/{n}.log):\n{tail}"
                if rc == 2 and n != "recorder":
                    raise BadInput(msg)
                raise _NodeFailed(msg)

        # publishers of every replayed topic, with the graph's QoS
        import importlib

        pubs = {}
        for topic in INPUT_TOPICS:
            if topic == PLANT_STATE and not perfect:
                continue
            if topic not in flight.types:
                continue
            pkg, sub, name = flight.types[topic].split("/")
            cls = getattr(importlib.import_module(f"{pkg}.{sub}"), name)
            pubs[topic] = node.create_publisher(
                cls, topic, CLOCK_QOS if topic == CLOCK else DATA_QOS
            )
        # the player captures every output itself (the comparison's replayed side; the
        # replay's bag is checked against this capture afterwards)
        captured: dict[str, list[tuple[int, bytes]]] = {t: [] for t in OUTPUT_TOPICS}
        cmd_seen: set[int] = set()
        last_rx = [time.monotonic()]

        def on_out(topic: str, raw: bytes) -> None:
            s = header_stamp_ns(raw)
            captured[topic].append((s, raw))
            if topic == CMD:
                cmd_seen.add(s)
            last_rx[0] = time.monotonic()

        from balloon_msgs.msg import (
            ActuatorCommand,
            ControllerStatus,
            DropStatus,
            EstimatorState,
            ReleaseCommand,
        )

        subs = {}
        for topic, cls, qos in (
            # TRANSIENT_LOCAL readers (the writers' OUTPUT_QOS): a late match still delivers
            (CMD, ActuatorCommand, OUTPUT_QOS),
            (EST, EstimatorState, OUTPUT_QOS),
            (STATUS, ControllerStatus, OUTPUT_QOS),
            (DROP_STATUS, DropStatus, OUTPUT_QOS),
            (DROP_RELEASE, ReleaseCommand, DECISION_QOS),
        ):
            subs[topic] = node.create_subscription(
                cls, topic, lambda raw, t=topic: on_out(t, raw), qos, raw=True
            )

        # start-up: every node READY, every replayed topic matched by the recorder and (for
        # the controller's inputs) by the controller, the outputs by us and the recorder
        ctl_inputs = {IMU, ENCODER, STAR, SYNC, ACT} | ({PLANT_STATE} if perfect else set())
        deadline = time.monotonic() + startup_timeout
        while True:
            check()
            ready = all("READY" in kids.log_text(n) for n in kids.procs)
            waiting = [
                t
                for t, p in pubs.items()
                if p.get_subscription_count() < (2 if t in ctl_inputs else 1)
            ]
            waiting += [
                t
                for t, sub in subs.items()
                if sub.get_publisher_count() < 1 or node.count_subscribers(t) < OUTPUT_READERS[t]
            ]
            waiting += [t for t in lags if node.count_publishers(t) < 1]
            if ready and not waiting:
                break
            if time.monotonic() > deadline:
                not_ready = [n for n in kids.procs if "READY" not in kids.log_text(n)]
                raise _NodeFailed(
                    f"start-up not complete after {startup_timeout} s: nodes not "
                    f"ready {not_ready}, topics not matched {waiting}"
                )
            executor.spin_once(timeout_sec=0.05)
        # let the endpoint matching of the other processes (controller -> recorder) settle
        end = time.monotonic() + settle
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        t_start = time.monotonic() - wall0
        log(f"replay: nodes up after {t_start:.1f} s (ROS_DOMAIN_ID={domain}); playing")

        # lock-step playback
        t_play = time.monotonic()
        prev_ns = None
        for tick in flight.ticks:
            if prev_ns is not None:
                error = pacer.wait(executor, prev_ns, tick_timeout)
                if error:
                    raise _NodeFailed(error)
            prev_ns = tick.stamp_ns
            for topic, raw in tick.msgs:
                p = pubs.get(topic)
                if p is not None:
                    p.publish(raw)
            if not cmd_seen:  # tick 0 lost at start-up (D7): start over
                deadline = time.monotonic() + first_tick_timeout
                while not cmd_seen:
                    executor.spin_once(timeout_sec=0.02)
                    check()
                    if time.monotonic() > deadline:
                        raise _FirstTickLost(
                            f"no /actuator/command for the first tick (t = "
                            f"{tick.stamp_ns * 1e-9:.3f} s) within "
                            f"{first_tick_timeout:g} s"
                        )
                missing = first_tick_missing(flight, tick.stamp_ns, captured)
                deadline = time.monotonic() + first_tick_timeout
                while missing and not captured[DROP_STATUS] and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.02)
                    check()
                    missing = first_tick_missing(flight, tick.stamp_ns, captured)
                if missing:
                    raise _FirstTickLost(missing)
                if not recorder_caught_up(first_tick_timeout):
                    raise _FirstTickLost(
                        "the recorder did not take every message of the first tick (t = "
                        f"{tick.stamp_ns * 1e-9:.3f} s): it matched the writers too late"
                    )
                if "barrier incomplete" in kids.log_text("controller"):
                    raise _FirstTickLost(
                        "the first tick ran on an incomplete barrier (some inputs of t = "
                        f"{tick.stamp_ns * 1e-9:.3f} s never reached the controller)"
                    )
            deadline = time.monotonic() + tick_timeout
            while tick.stamp_ns not in cmd_seen:
                executor.spin_once(timeout_sec=0.02)
                check()
                if time.monotonic() > deadline:
                    matched = {t: p.get_subscription_count() for t, p in pubs.items()}
                    tail = "\n".join(kids.log_text("controller").splitlines()[-5:])
                    raise _NodeFailed(
                        f"no /actuator/command for t = {tick.stamp_ns * 1e-9:.3f} s "
                        f"within {tick_timeout:g} s: the replayed controller is silent "
                        f"(subscribers matched per replayed topic {matched}); "
                        f"controller log tail:\n{tail}"
                    )
        # the followers take / judge the last tick before anything is stopped
        error = pacer.wait(executor, flight.ticks[-1].stamp_ns, tick_timeout, final=True)
        if error:
            raise _NodeFailed(error)
        play_wall = time.monotonic() - t_play
        log(f"replay: {len(flight.ticks)} ticks played in {play_wall:.2f} s wall")
        pacing = pacer.report()
        if pacing:
            log(f"replay: {pacing}")
        # the arbiter is not in the loop: wait for its outputs of the last ticks
        # and for the estimate and status published after the last command
        want = {t: v[-1][0] for t, v in flight.outputs.items() if v and t != DROP_RELEASE}
        want_rel = len(flight.outputs.get(DROP_RELEASE, []))
        last_rx[0] = time.monotonic()
        while time.monotonic() - last_rx[0] < 3.0:
            done = all(
                captured[t] and max(s for s, _r in captured[t]) >= last for t, last in want.items()
            )
            if done and len(captured[DROP_RELEASE]) >= want_rel:
                break
            executor.spin_once(timeout_sec=0.05)
            check()
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        # nothing is stopped before the recorder has taken every message of the replay
        recorder_caught_up(tick_timeout)
        node_rc = {n: kids.stop(n, signal.SIGINT, 10.0) for n in ("controller", "arbiter")}
        node_rc["recorder"] = kids.stop("recorder", signal.SIGINT, 30.0)
        rec_ok = node_rc["recorder"] == 0 and (out / "bag" / "metadata.yaml").is_file()
        if not rec_ok:
            raise _NodeFailed(
                f"the replay's recorder did not close its bag (exit code "
                f"{node_rc['recorder']}); see {out / 'logs'}/recorder.log"
            )
        sent = sent_counts([node])  # the player's inputs; the nodes' outputs: their ledger
    finally:
        kids.stop_all()
        if node is not None:
            node.destroy_node()
        if rclpy is not None:
            rclpy.try_shutdown()
    return captured, play_wall, t_start, node_rc, sent


def run_replay(
    bag: Path,
    params_dir: Path,
    out: Path,
    overrides: dict[str, Any],
    domain: int | None = None,
    tick_timeout: float = 30.0,
    startup_timeout: float = 120.0,
    settle: float = 2.0,
    first_tick_timeout: float = 15.0,
    attempts: int = 3,
    log=print,
) -> dict[str, Any]:
    """Replay ``bag`` and return the report (also written to OUT/replay.json).

    Raises :class:`BadInput` for unusable input, :class:`_Interrupted` on SIGINT/SIGTERM.
    """
    wall0 = time.monotonic()
    bag = Path(bag)
    if not bag.exists():
        raise BadInput(f"no bag at {bag}")
    if not params_dir.is_dir():
        raise BadInput(
            f"no parameter directory {params_dir} (give --params-dir: the run's "
            "params/ written by balloon sil-config)"
        )
    if (out / "bag").exists():
        raise BadInput(f"{out / 'bag'} already exists: choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "logs").mkdir(exist_ok=True)
    except OSError as exc:
        raise BadInput(f"cannot write the replay directory {out}: {exc.strerror}") from None
    flat = prepare_params(params_dir, out, overrides)
    perfect = bool(flat.get("estimator.perfect_measurement", False))
    dt_plant = float(flat.get("dt_plant", 0.01))
    if not flat.get("lockstep", True):
        raise BadInput(
            f"{params_dir / 'controller.yaml'}: the flight ran in real time "
            "(lockstep: false): only lock-step flights replay exactly"
        )
    flight = load_flight(bag, dt_plant, perfect)
    lags = _follower_lags(params_dir)
    t_load = time.monotonic() - wall0
    log(
        f"replay: {bag}: {len(flight.ticks)} ticks ({flight.duration:.2f} s of sim time), "
        f"loaded in {t_load:.1f} s" + (f"; overrides {overrides}" if overrides else "")
    )
    for w in flight.warnings:
        log(f"replay: warning: {w}")

    lock = None
    if domain is None:
        domain, lock = _free_domain()
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_LOG_DIR"] = str(out / "logs" / "ros")
    env["PYTHONUNBUFFERED"] = "1"
    from balloon_common.ledger import LEDGER_ENV

    env[LEDGER_ENV] = str(out / "ledger")  # what the replayed nodes sent
    os.environ["ROS_DOMAIN_ID"] = str(domain)  # the player, in this process

    stop = {"sig": None}

    def on_signal(signum: int, _frame: Any) -> None:
        stop["sig"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    retried: list[str] = []
    try:
        for attempt in range(1, attempts + 1):
            try:
                kids = Children(out / "logs", env)
                captured, play_wall, t_start, node_rc, sent = _play_once(
                    flight,
                    out,
                    kids,
                    domain,
                    perfect,
                    stop,
                    wall0,
                    tick_timeout,
                    startup_timeout,
                    settle,
                    first_tick_timeout,
                    lags,
                    log,
                )
            except _FirstTickLost as exc:
                if attempt == attempts:
                    raise _NodeFailed(f"{exc} (in every one of {attempts} attempts)") from None
                retried.append(str(exc))
                log(f"replay: {exc}: start-up race (docs/faults.md D7), starting over")
                import shutil

                shutil.rmtree(out / "bag", ignore_errors=True)
                shutil.rmtree(out / "ledger", ignore_errors=True)
                for f in (out / "logs").glob("*.log"):
                    if ".attempt" not in f.name:
                        f.rename(f.with_name(f"{f.stem}.attempt{attempt}.log"))
                continue
            break
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if lock is not None:
            lock.close()

    # compare what the new flight software published with the original, as far as it goes
    ends = flight.recorded_until_ns()
    # the controller answers every tick: a recording whose commands stop before its last input
    # tick was cut short (recorder killed); each topic is compared as far as it was recorded
    cut = CMD in ends and ends[CMD] < flight.ticks[-1].stamp_ns
    if cut:
        flight.warnings.append(
            f"the original recording stops at t = {ends[CMD] * 1e-9:.3f} s, before its last "
            f"input tick (t = {flight.ticks[-1].stamp_ns * 1e-9:.3f} s): a cut-short flight; "
            "each output is compared as far as it was recorded "
            f"({', '.join(f'{t} {v * 1e-9:.3f} s' for t, v in ends.items())})"
        )
    report = compare_bags(flight.outputs, captured, flight.types, ends if cut else None)
    # the replay's bag must hold the same outputs
    _types, raws = _read_raw(out / "bag")
    bag_check = {}
    for topic in OUTPUT_TOPICS:
        in_bag = sorted(raws.get(topic, []))
        if in_bag != sorted(r for _s, r in captured[topic]):
            bag_check[topic] = f"{len(in_bag)} in the bag, {len(captured[topic])} published"
    if bag_check:
        flight.warnings.append(
            f"the replay's bag differs from what the nodes published (the "
            f"recorder matched late?): {bag_check}"
        )
    # every message played or published is in the replay's bag (balloon_tools.loss)
    for topic, n in read_ledger(out / "ledger").items():
        sent[topic] = sent.get(topic, 0) + n
    accounting = account(sent, {t: len(v) for t, v in raws.items()})
    accounting["missing_ledgers"] = missing_ledgers(out / "ledger", ["controller", "arbiter"])
    forced = [
        line.split("]: ", 1)[-1]
        for line in (out / "logs" / "controller.log").read_text(errors="replace").splitlines()
        if "barrier incomplete" in line
    ]
    if forced:
        flight.warnings.append(
            f"the replayed controller ran {len(forced)} tick(s) on an incomplete barrier "
            f"(inputs missing: not a faithful replay), first: {forced[0]}"
        )
    sim = flight.duration
    report.update(
        {
            "bag": str(bag),
            "replay_bag": str(out / "bag"),
            "params_dir": str(params_dir),
            "overrides": overrides,
            "ticks_played": len(flight.ticks),
            "sim_s": sim,
            "play_wall_s": play_wall,
            "speed": sim / play_wall if play_wall > 0 else None,
            "startup_wall_s": t_start,
            "total_wall_s": time.monotonic() - wall0,
            "node_exit_codes": node_rc,
            "warnings": flight.warnings,
            "perfect_measurement": perfect,
            "replay_bag_complete": not bag_check
            and accounting["complete"]
            and not accounting["missing_ledgers"],
            "bag_accounting": accounting,
            "bag_problems": accounting["missing_ledgers"]
            + loss_lines(accounting)
            + [f"{t}: {v}" for t, v in bag_check.items()],
            "restarts": retried,
        }
    )
    if any(rc not in (0, None) for n, rc in node_rc.items() if n != "recorder"):
        report["warnings"].append(f"node exit codes {node_rc}")
    (out / "replay.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    return report


def _cmd_replay(args: argparse.Namespace) -> int:
    bag = Path(args.bag).resolve() if Path(args.bag).exists() else Path(args.bag)
    if (bag / "bag").is_dir() and not (bag / "metadata.yaml").is_file():
        bag = bag / "bag"  # the run directory was given
    if not bag.exists():
        print(f"balloon replay: no bag at {args.bag}", file=sys.stderr)
        return EXIT_BAD_INPUT
    run_dir = bag.parent
    params_dir = Path(args.params_dir) if args.params_dir else run_dir / "params"
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out = Path(args.out) if args.out else run_dir / f"replay-{stamp}"
    log = (lambda s: print(s, file=sys.stderr)) if args.json else print
    try:
        overrides = _parse_set(args.set or [])
        report = run_replay(
            bag,
            params_dir.resolve(),
            out.resolve(),
            overrides,
            domain=args.domain_id,
            tick_timeout=args.tick_timeout,
            log=log,
        )
    except BadInput as exc:
        print(f"balloon replay: bad input: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (_Interrupted, KeyboardInterrupt):
        print(
            f"balloon replay: interrupted: every node stopped; partial replay in {out}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except _NodeFailed as exc:
        print(f"balloon replay: FAILED: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    if args.json:
        print(json.dumps(report, indent=2, default=str))
    print(summary_line(report), file=sys.stderr if args.json else sys.stdout)
    if not args.json:
        print(
            f"replay: {report['ticks_played']} ticks in {report['play_wall_s']:.2f} s wall "
            f"({report['speed']:.1f}x real time); report {out / 'replay.json'}, "
            f"bag {out / 'bag'}"
        )
    for line in report["bag_problems"]:
        print(f"balloon replay: INCOMPLETE BAG: {line}", file=sys.stderr)
    if report["identical"] and report["replay_bag_complete"]:
        return EXIT_OK
    return EXIT_DIVERGED


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replay",
        help="replay a SIL bag through fresh controller/arbiter nodes, compare the commands",
        description=__doc__.split("\n\n")[1],
        epilog="Writes OUT/bag, OUT/params, OUT/logs, OUT/replay.json. Exit codes: 0 identical, "
        "1 divergence (the first one printed), node failure or a bag that lost messages, "
        "2 bad input, 130 interrupted.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("bag", help="the recorded bag (a SIL run's DIR/bag)")
    p.add_argument("--params-dir", help="parameter files of the flight (default: BAG/../params)")
    p.add_argument("--out", help="replay directory (default: BAG/../replay-<UTC time>)")
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a flight-software parameter of the replay (repeatable), "
        "e.g. controller.accel_max=0.8: the replay then shows where it diverges",
    )
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: a free one)")
    p.add_argument(
        "--tick-timeout",
        type=float,
        default=30.0,
        help="wall seconds to wait for the controller's command of a tick",
    )
    p.add_argument("--json", action="store_true", help="print the JSON report on stdout")
    p.set_defaults(func=_cmd_replay)
