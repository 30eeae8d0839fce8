"""rosbag2 recorder of the balloon graph (rclpy raw subscriptions -> rosbags Writer).

* Subscribes to every topic of ``balloon_common.topics.ALL_TOPICS`` (parameters ``include`` /
  ``exclude``) and, on graph discovery, to any new topic of the graph
  (``get_topic_names_and_types``). Discovery runs every ``discovery_period`` wall seconds while
  the graph changes and backs off (doubling) to ``discovery_period_max`` while it does not:
  its graph queries, every 0.5 s, made late control ticks of a real-time run every 0.5 s
  (docs/architecture.md, "Speed"). Subscriptions are ``raw=True``: the CDR bytes are written
  as received, never deserialised.
* QoS: a topic with publishers is subscribed with a profile compatible with all of them
  (RELIABLE if every publisher is, TRANSIENT_LOCAL if every publisher is, deep KEEP_LAST
  history); a topic of ALL_TOPICS without publisher yet is subscribed with the graph's contract
  (RELIABLE, TRANSIENT_LOCAL for the one-shot decisions and the flight software's outputs,
  ``LATCHED_TOPICS``) and re-subscribed if a publisher turns out incompatible. The publishers'
  offered profiles go into the bag (``offered_qos_profiles``).
* Time stamps: the receive time of each message. With ``use_sim_time`` it is the sim time of
  the newest /clock received before the message (mapping of DDS receive times), otherwise the
  system receive time; both are independent of the recorder's own processing lag.
* MCAP (default) or sqlite3; message definitions of every type embedded (from our .msg files).
  The open chunk is closed and flushed to disk every ``flush_period`` wall seconds, so a
  SIGKILL loses at most that much; ``balloon repair BAG`` repairs such a bag.
* SIGINT / SIGTERM: stop, drain what DDS already delivered, close the bag, write
  ``recorder_stats.json`` (per-topic counts) inside the bag directory, exit 0.
* ``receive_times.npz`` beside it: per topic with a header, the header stamp and the DDS
  receive time (system clock) of every message, so latencies finer than a /clock step can be
  measured from a sim-time bag (``balloon analyze`` uses it for the control latency).
* Progress: ``/recorder/progress`` (balloon_msgs/Progress: the newest /clock taken, the
  messages taken, written and queued) every ``progress_period`` of sim time, as /clock
  advances, and every ``PROGRESS_IDLE_PERIOD`` wall seconds while messages arrive and /clock
  stands still (the last tick's outputs, after the last /clock), then under the stamp of the
  last progress: the stamps advance by at least ``progress_period`` or not at all.
  A lock-stepped plant paces itself with it (its ``recorder_max_lag``), so that the
  recorder's transport queue and reader histories never overflow, whatever the scheduler
  does (docs/architecture.md, "Lock-step protocol").
* Refuses to overwrite an existing path (exit code 2).

Usage: ``recorder_node [-o BAG] [--storage mcap|sqlite3] [--ros-args -p use_sim_time:=true ...]``
(``-o`` overrides the ``output`` parameter).
"""

from __future__ import annotations

import argparse
import array
import bisect
import collections
import json
import signal
import sys
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

from balloon_common import topics
from balloon_common.cdr import header_stamp_ns

__all__ = ["Recorder", "main"]

EXIT_EXISTS = 2
EXIT_BAD_INPUT = 2  # the exit code of every node and tool for bad input
EXIT_WRITE = 4  # the bag cannot be written (a full disk, lost permission): the run stops


class BagWriteError(RuntimeError):
    """The writer thread failed; the recorder stops at once instead of dropping the flight."""


DECISION_TOPICS = ("/drop/release", "/plant/release_truth")
#: TRANSIENT_LOCAL by contract too (balloon_common.qos.OUTPUT_QOS): the flight software's outputs
LATCHED_TOPICS = (
    *DECISION_TOPICS,
    topics.ACTUATOR_COMMAND,
    topics.ESTIMATOR_STATE,
    topics.CONTROLLER_STATUS,
    topics.DROP_STATUS,
)
#: [s wall] /recorder/progress also goes out this often while messages arrive and /clock stands
PROGRESS_IDLE_PERIOD = 0.1
_NEVER = -(2**62)
#: flow control, not flight data: the recorder's own progress and the arbiter's
DEFAULT_EXCLUDE = [
    "/rosout",
    "/parameter_events",
    topics.RECORDER_PROGRESS,
    topics.ARBITER_PROGRESS,
]


def _ros_type(msgtype: str) -> str:
    """``pkg/msg/Name`` (graph) -> ``pkg/msg/Name``; also accept ``pkg/Name``."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


class _BagSink:
    """Writer thread: queued (topic, data, recv_ns) -> rosbags Writer, periodic chunk flush."""

    def __init__(self, path: Path, storage: str, flush_period: float, logger: Any) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        from balloon_tools.bag import make_typestore

        self.path = path
        self.store = make_typestore()
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        # opened, written and closed in the writer thread only (sqlite3 objects are bound to
        # the thread that made them)
        self.writer = Writer(path, version=9, storage_plugin=plugin)
        self.storage = storage
        self.flush_period = flush_period
        self.logger = logger
        self.queue: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self.connections: dict[str, Any] = {}
        self.pending_conns: dict[str, tuple[str, list[Any]]] = {}
        self.counts: dict[str, int] = collections.defaultdict(int)
        self.bytes = 0
        self.written = 0  # messages written (the sum of counts)
        self.clock_wall: list[int] = []  # DDS receive time [ns system] of each /clock
        self.clock_sim: list[int] = []  # its sim time [ns]
        self.sim_time = False
        self.clock_horizon = 0  # system time [ns] up to which every /clock is in the map
        self.recv_log: dict[str, Any] = {}  # topic -> (stamps, receive times) [ns]
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.failed = threading.Event()  # the writer thread hit an error (a full disk)
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._ready = threading.Event()
        self._closed = False
        self._thread.start()
        self._ready.wait()
        if self.errors:
            raise BagWriteError(self.errors[0])

    # called from the executor thread ----------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos_profiles: list[Any]) -> None:
        with self._lock:
            self.pending_conns[topic] = (msgtype, qos_profiles)

    def put(self, topic: str, data: bytes, recv_ns: int) -> None:
        self.queue.append((topic, data, recv_ns))

    def put_clock(self, recv_ns: int, sim_ns: int) -> None:
        self.clock_wall.append(recv_ns)
        self.clock_sim.append(sim_ns)

    # writer thread ----------------------------------------------------------------------
    def _connection(self, topic: str) -> Any:
        conn = self.connections.get(topic)
        if conn is not None:
            return conn
        with self._lock:
            msgtype, qos = self.pending_conns[topic]
        from balloon_tools.bag import register_msgtype

        if not register_msgtype(self.store, msgtype):
            self.errors.append(f"{topic}: type {msgtype} unknown, definition not embedded")
            conn = self.writer.add_connection(
                topic, msgtype, msgdef="", rihs01="unknown", offered_qos_profiles=qos
            )
        else:
            conn = self.writer.add_connection(
                topic, msgtype, typestore=self.store, offered_qos_profiles=qos
            )
        self.connections[topic] = conn
        return conn

    def _stamp(self, recv_ns: int) -> int:
        if not self.sim_time:
            return recv_ns
        i = bisect.bisect_right(self.clock_wall, recv_ns) - 1
        if i < 0:
            return self.clock_sim[0] if self.clock_sim else 0
        return self.clock_sim[i]

    def _drain(self, final: bool = False) -> int:
        """Write the queued messages. In sim time, a message waits until every /clock received
        before it has been mapped (``clock_horizon``), or 0.2 s, or the final drain."""
        n = 0
        queue = self.queue
        hold = self.sim_time and not final
        while queue:
            topic, data, recv_ns = queue[0]
            if hold and recv_ns > self.clock_horizon and time.time_ns() - recv_ns < 200_000_000:
                break
            queue.popleft()
            conn = self._connection(topic)
            self.writer.write(conn, self._stamp(recv_ns), data)
            log = self.recv_log.get(topic)
            if log is None:
                log = self.recv_log[topic] = self._new_log(conn.msgtype)
            if log and len(data) >= 12:
                log[0].append(header_stamp_ns(data))
                log[1].append(recv_ns)
            self.counts[topic] += 1
            self.bytes += len(data)
            self.written += 1
            n += 1
        # keep the clock map short: entries older than the oldest queued message are unused
        if len(self.clock_wall) > 20000:
            del self.clock_wall[:10000]
            del self.clock_sim[:10000]
        return n

    def _new_log(self, msgtype: str) -> tuple[array.array, array.array] | tuple[()]:
        """(header stamps, system receive times) [ns] for types starting with a Header."""
        fields = self.store.fielddefs.get(msgtype)
        first = fields[1][0][1] if fields and fields[1] else None
        if msgtype == "rosgraph_msgs/msg/Clock" or first == (2, "std_msgs/msg/Header"):
            return (array.array("q"), array.array("q"))
        return ()

    def save_receive_times(self, path: Path) -> None:
        """``receive_times.npz``: per topic (index i in ``topics``) ``stamp{i}`` = header stamp
        [ns sim] and ``recv{i}`` = DDS receive time [ns system] of every message recorded."""
        import numpy as np

        logs = {k: v for k, v in sorted(self.recv_log.items()) if v}
        arrays: dict[str, Any] = {"topics": np.array(list(logs), dtype=str)}
        for i, (stamps, recvs) in enumerate(logs.values()):
            arrays[f"stamp{i}"] = np.frombuffer(stamps, dtype=np.int64)
            arrays[f"recv{i}"] = np.frombuffer(recvs, dtype=np.int64)
        np.savez(path, **arrays)

    def flush(self) -> None:
        storage = self.writer.storage
        if self.storage == "mcap" and storage is not None:
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        elif storage is not None and hasattr(storage, "conn"):
            storage.conn.commit()

    def _run(self) -> None:
        try:
            self.writer.open()
        except Exception as exc:
            why = f"{exc.strerror} (errno {exc.errno})" if isinstance(exc, OSError) else repr(exc)
            self.errors.append(f"cannot open the bag {self.path}: {why}")
            self._ready.set()
            return
        self._ready.set()
        last_flush = time.monotonic()
        try:
            while not self._stop.is_set():
                self._wake.wait(0.02)
                self._wake.clear()
                self._drain()
                if time.monotonic() - last_flush >= self.flush_period:
                    self.flush()
                    last_flush = time.monotonic()
            self._drain(final=True)
            self.writer.close()
            self._closed = True
        except Exception as exc:
            why = f"{exc.strerror} (errno {exc.errno})" if isinstance(exc, OSError) else repr(exc)
            self.errors.append(f"cannot write the bag {self.path}: {why}")
            self.logger.error(self.errors[-1])
            self.failed.set()  # the executor thread stops the recorder: no silent loss

    def close(self) -> dict[str, Any]:
        """Stop the writer thread after it wrote everything queued and closed the bag."""
        self._stop.set()
        self._wake.set()
        self._thread.join()
        if not self._closed:
            msg = f"bag {self.path} not closed properly: {'; '.join(self.errors)}"
            raise RuntimeError(msg)
        return {
            "bag": str(self.path),
            "storage": self.storage,
            "time_source": "sim" if self.sim_time else "system",
            "messages": int(sum(self.counts.values())),
            "bytes": int(self.bytes),
            "counts": dict(sorted(self.counts.items())),
            "errors": self.errors,
        }


class Recorder:
    """The node's logic, kept in a class that owns an rclpy ``Node`` (see module docstring)."""

    def __init__(self, node: Any, output: str | None, storage: str | None) -> None:
        from rcl_interfaces.msg import ParameterDescriptor

        self.node = node
        log = node.get_logger()
        self.log = log

        def declare(name: str, default: Any, text: str) -> Any:
            return node.declare_parameter(
                name, default, ParameterDescriptor(description=text)
            ).value

        stamp = time.strftime("%Y%m%d_%H%M%S")
        out = declare("output", f"bag_{stamp}", "bag directory to create (must not exist)")
        sto = declare("storage", "mcap", "storage plugin: mcap or sqlite3")
        self.include = list(declare("include", [""], "topics to record; empty = all"))
        self.exclude = list(declare("exclude", DEFAULT_EXCLUDE, "topics never recorded"))
        self.include = [t for t in self.include if t]
        self.discover = bool(declare("discover", True, "also record topics found at runtime"))
        period = float(declare("discovery_period", 0.5, "graph discovery period [s, wall]"))
        period_max = float(
            declare("discovery_period_max", 8.0, "discovery period while the graph is unchanged")
        )
        if not 0.01 <= period <= period_max <= 3600.0:
            raise ValueError(
                f"discovery_period = {period!r}, discovery_period_max = {period_max!r}: need "
                "0.01 <= discovery_period <= discovery_period_max <= 3600 s"
            )
        self._max_skip = max(1, int(period_max / period))  # in discovery_period units
        self._skip = self._wait = 1
        self._pub_sig: dict[str, tuple] = {}
        flush = float(declare("flush_period", 1.0, "MCAP chunk flush period [s, wall]"))
        self.depth = int(declare("depth", 1000, "subscription history depth [messages]"))
        self.batch = int(declare("batch", 200, "max messages taken per callback [messages]"))
        self.progress_period = float(
            declare("progress_period", 0.05, "/recorder/progress period [s, sim]; 0 = none")
        )
        if not 0.0 <= self.progress_period <= 3600.0:
            raise ValueError(
                f"progress_period = {self.progress_period!r} s out of range: valid [0.0, 3600.0] s"
            )
        from balloon_common.node_util import refuse_unknown_parameters

        refuse_unknown_parameters(node)  # a misspelt name would record with the default
        self.output = Path(output or out)
        self.storage = (storage or sto).lower()
        if self.storage not in ("mcap", "sqlite3"):
            msg = f"storage must be 'mcap' or 'sqlite3', not {self.storage!r}"
            raise ValueError(msg)
        if self.output.exists():
            raise FileExistsError(self.output)
        self.sim_time = bool(node.get_parameter("use_sim_time").value)
        # the recorder maps receive times to sim time with its own raw /clock subscription; the
        # one rclpy makes for use_sim_time would be a second delivery of every /clock
        from balloon_common.node_util import drop_sim_clock

        drop_sim_clock(node)
        self.sink = _BagSink(self.output, self.storage, flush, log)
        self.sink.sim_time = self.sim_time
        self.subs: dict[str, Any] = {}
        self.sub_qos: dict[str, tuple[int, int]] = {}  # topic -> (reliability, durability)
        self.types: dict[str, str] = {}
        self.last_rx = time.monotonic()
        self._seen: set[str] = set()
        self._progress_pub = None
        self._progress_seq = 0
        self._progress_ns = _NEVER  # sim stamp of the last /recorder/progress
        self._progress_received = 0  # its message count
        self._clock_rx = time.monotonic()  # [s wall] when the newest /clock arrived
        # (its stamp is the newest /clock: none when /clock is not recorded)
        if self.progress_period > 0.0 and self._wanted(topics.CLOCK):
            from balloon_common.qos import FOLLOWER_QOS
            from balloon_msgs.msg import Progress

            self._progress_msg = Progress()
            self._progress_pub = node.create_publisher(
                Progress, topics.RECORDER_PROGRESS, FOLLOWER_QOS
            )

        from balloon_common.topics import ALL_TOPICS

        for topic, msgtype in ALL_TOPICS.items():
            if self._wanted(topic):
                self._subscribe(topic, msgtype)
        from rclpy.clock import Clock, ClockType

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timer = node.create_timer(period, self._on_discovery_timer, clock=self._steady)
        if self._progress_pub is not None:
            # what arrives after the newest /clock (the last tick's outputs) is counted too:
            # a publisher that ends the run waits for the count (balloon replay)
            self._progress_timer = node.create_timer(
                PROGRESS_IDLE_PERIOD, self._on_progress_timer, clock=self._steady
            )
        from balloon_common.node_util import RESTART_GRACE, PublisherGuard

        # the flight's clock and decisions: a second publisher is another flight in the domain
        # (its messages would be recorded as this flight's); the recorder does not know whether
        # the run resumes restarted nodes (real time): it allows for their predecessors
        self.guard = PublisherGuard(
            node,
            {topics.CLOCK: 1, topics.ACTUATOR_COMMAND: 1, topics.DROP_RELEASE: 1},
            grace=RESTART_GRACE,
        )
        self._discover()
        # "READY" is what scripts/sil.sh waits for in the node's log
        log.info(
            f"READY: recording to {self.output} ({self.storage}, "
            f"{'sim' if self.sim_time else 'system'} time), {len(self.subs)} topics"
        )

    def _wanted(self, topic: str) -> bool:
        if topic in self.exclude:
            return False
        return not self.include or topic in self.include

    def _publisher_qos(self, topic: str) -> list[Any]:
        try:
            return [i.qos_profile for i in self.node.get_publishers_info_by_topic(topic)]
        except Exception:
            return []

    def _subscribe(self, topic: str, msgtype: str) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from balloon_tools.bag import qos_to_rosbags

        pubs = self._publisher_qos(topic)
        if pubs:
            reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
            latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
        else:  # contract of balloon_common.qos
            reliable = True
            latched = topic in LATCHED_TOPICS
        key = (int(reliable), int(latched))
        if self.sub_qos.get(topic) == key:
            return
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        msg_class = self._msg_class(msgtype)
        if msg_class is None:
            self.log.warning(f"{topic}: type {msgtype} not importable, not recorded")
            self.sub_qos[topic] = key
            return
        old = self.subs.get(topic)
        is_clock = topic == "/clock"
        callback = partial(self._on_clock if is_clock else self._on_msg, topic)
        self.subs[topic] = self.node.create_subscription(msg_class, topic, callback, qos, raw=True)
        if old is not None:
            self.node.destroy_subscription(old)
            self.log.info(f"{topic}: re-subscribed with reliable={reliable} latched={latched}")
        self.sub_qos[topic] = key
        self.types[topic] = msgtype
        self.sink.add_topic(topic, msgtype, [qos_to_rosbags(p) for p in pubs])

    @staticmethod
    def _msg_class(msgtype: str) -> Any:
        import importlib

        parts = msgtype.split("/")
        if len(parts) != 3:
            return None
        try:
            return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
        except (AttributeError, ImportError):
            return None

    def _on_discovery_timer(self) -> None:
        """Discover now, or skip while backing off (interval doubles while nothing changes)."""
        self._wait -= 1
        if self._wait > 0:
            return
        changed = self._discover()
        self._skip = 1 if changed else min(2 * self._skip, self._max_skip)
        self._wait = self._skip

    def _discover(self) -> bool:
        """New topics and publisher QoS; True when anything changed since the last call."""
        from balloon_tools.bag import qos_to_rosbags

        known = dict(self.types)
        changed = False
        if self.discover:
            for topic, types in self.node.get_topic_names_and_types():
                if topic not in known and self._wanted(topic) and types:
                    self._subscribe(topic, _ros_type(types[0]))
                    changed = True
        for topic, msgtype in known.items():
            pubs = self._publisher_qos(topic)
            sig = tuple((int(p.reliability), int(p.durability), int(p.depth)) for p in pubs)
            if sig != self._pub_sig.get(topic):
                self._pub_sig[topic] = sig
                changed = True
            if pubs:
                # update offered profiles (written when the topic's first message arrives) and
                # re-subscribe if our request is incompatible with a publisher
                self.sink.add_topic(topic, msgtype, [qos_to_rosbags(p) for p in pubs])
                self._subscribe(topic, msgtype)
        return changed

    def _first(self, topic: str) -> None:
        """First message of a topic: make sure the offered QoS is known before it is written."""
        from balloon_tools.bag import qos_to_rosbags

        self._seen.add(topic)
        pubs = self._publisher_qos(topic)
        if pubs:
            self.sink.add_topic(topic, self.types[topic], [qos_to_rosbags(p) for p in pubs])

    def _take_more(self, topic: str) -> None:
        """Take what else the subscription holds, without a round trip through the executor.

        rclpy's executor rebuilds its wait set and wraps every callback in a task: one
        ``spin_once`` per message caps the recorder at a few thousand messages/s. Taking the
        backlog here (same thread, same handle the executor uses) keeps per-topic order and
        multiplies the throughput.
        """
        sub = self.subs.get(topic)
        if sub is None:
            return
        put = self.sink.put
        with sub.handle:
            for _ in range(self.batch):
                taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None:
                    break
                put(topic, taken[0], int(taken[1]["received_timestamp"]))

    def _on_msg(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        if topic not in self._seen:
            self._first(topic)
        self.sink.put(topic, data, int(info["received_timestamp"]))
        self._take_more(topic)
        self.last_rx = time.monotonic()

    def _clock_one(self, data: bytes, recv: int) -> None:
        # rosgraph_msgs/Clock CDR: 4-byte encapsulation header, int32 sec, uint32 nanosec
        if len(data) >= 12:
            self.sink.put_clock(recv, header_stamp_ns(data))
        self.sink.put("/clock", data, recv)

    def _on_clock(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        if topic not in self._seen:
            self._first(topic)
        self._clock_one(data, int(info["received_timestamp"]))
        sub = self.subs[topic]
        with sub.handle:
            while True:
                taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None:
                    break
                self._clock_one(taken[0], int(taken[1]["received_timestamp"]))
        # every /clock received before now is in the map: messages up to now can be stamped
        self.sink.clock_horizon = time.time_ns()
        self.last_rx = self._clock_rx = time.monotonic()
        if self._progress_pub is not None and self.sink.clock_sim:
            newest = self.sink.clock_sim[-1]
            # (a /clock of a 20 Hz plant may arrive 1 ns early: round to 1 us)
            if newest - self._progress_ns >= self.progress_period * 1e9 - 1000:
                self._publish_progress(newest)

    def _on_progress_timer(self) -> None:
        """While /clock stands still, the count of what arrived since (the last tick's
        outputs), under the stamp of the last progress: the stamps keep their period."""
        sink = self.sink
        if (
            sink.clock_sim
            and time.monotonic() - self._clock_rx >= PROGRESS_IDLE_PERIOD
            and sink.written + len(sink.queue) != self._progress_received
        ):
            stamp = self._progress_ns if self._progress_ns > _NEVER else sink.clock_sim[-1]
            self._publish_progress(stamp)

    def _publish_progress(self, sim_ns: int) -> None:
        """/recorder/progress: taken up to the /clock ``sim_ns`` (all that came before it)."""
        sink = self.sink
        backlog = len(sink.queue)
        written = sink.written
        m = self._progress_msg
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(sim_ns, 1_000_000_000)
        m.seq = self._progress_seq
        m.received, m.done, m.backlog = written + backlog, written, backlog
        self._progress_pub.publish(m)
        self._progress_received = m.received
        self._progress_seq += 1
        self._progress_ns = sim_ns

    def close(self) -> dict[str, Any]:
        stats = self.sink.close()
        try:
            self.sink.save_receive_times(self.output / "receive_times.npz")
        except Exception as exc:
            stats["errors"].append(f"receive_times.npz: {exc!r}")
        (self.output / "recorder_stats.json").write_text(json.dumps(stats, indent=2) + "\n")
        counts = ", ".join(f"{k}={v}" for k, v in stats["counts"].items())
        self.log.info(f"closed {self.output}: {stats['messages']} messages ({counts})")
        return stats


def _parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="recorder_node", description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", help="bag directory to create (must not exist)")
    parser.add_argument("--storage", choices=["mcap", "sqlite3"], help="storage plugin")
    parser.add_argument(
        "--drain-timeout", type=float, default=5.0, help="max time to drain at stop [s]"
    )
    parser.add_argument(
        "--drain-quiet",
        type=float,
        default=0.3,
        help="at stop, drain until nothing arrived for this long [s]",
    )
    return parser.parse_args(argv)


def main(args: list[str] | None = None) -> int:
    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    from balloon_common.supervise import die_with_supervisor

    die_with_supervisor()  # SIGINT when scripts/sil.sh dies, even by SIGKILL: the bag is closed
    argv = sys.argv if args is None else args
    opts = _parse_args(remove_ros_args(argv)[1:])
    stop = threading.Event()

    def _on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    from balloon_common.node_util import resolve_parameter_args

    argv, merged = resolve_parameter_args(argv)
    # Our own handlers: rclpy's would shut the context down before we drained it.
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl: unparsable --params-file, bad remap (RCL*Error)
        if not type(exc).__name__.startswith("RCL"):
            raise
        print(f"recorder_node: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        if merged is not None:
            merged.unlink()
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    import gc

    from balloon_common.node_util import EXIT_FOREIGN, ForeignPublisher, LeanExecutor

    node = rclpy.create_node("recorder")
    # LeanExecutor (balloon_common.node_util): rclpy's SingleThreadedExecutor rebuilt its wait
    # set of ~15 subscriptions and their QoS event handlers for every message; rclpy 7.1.6's
    # EventsExecutor fails on raw subscriptions whose callback takes the message info
    # ("SystemError: null argument to internal routine").
    executor = LeanExecutor()
    recorder = None
    code = 0
    try:
        try:
            recorder = Recorder(node, opts.output, opts.storage)
        except FileExistsError as exc:
            node.get_logger().error(f"bag {exc.args[0]} exists already: refusing to overwrite it")
            print(
                f"recorder_node: bag {exc.args[0]} exists already, not overwriting", file=sys.stderr
            )
            return EXIT_EXISTS
        except (ValueError, InvalidParameterTypeException) as exc:
            node.get_logger().error(str(exc))
            print(f"recorder_node: error: {str(exc).splitlines()[0]}", file=sys.stderr)
            return EXIT_BAD_INPUT
        executor.add_node(node)
        gc.freeze()  # start-up objects: out of the collector's scans
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
            if recorder.sink.failed.is_set():
                raise BagWriteError(recorder.sink.errors[-1])
        # drain: keep taking what DDS already holds until nothing arrived for --drain-quiet
        stopped = time.monotonic()
        deadline = stopped + opts.drain_timeout
        recorder.timer.cancel()
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - max(stopped, recorder.last_rx) > opts.drain_quiet:
                break
    except BagWriteError as exc:
        print(f"recorder_node: error: {exc}", file=sys.stderr)
        code = EXIT_WRITE
    except ForeignPublisher as exc:
        node.get_logger().error(str(exc))
        print(f"recorder_node: error: {exc}", file=sys.stderr)
        code = EXIT_FOREIGN
    except Exception as exc:
        node.get_logger().error(f"recorder failed: {exc!r}")
        code = 1
    finally:
        if recorder is not None:
            try:
                recorder.close()
            except Exception as exc:
                node.get_logger().error(f"closing the bag failed: {exc!r}")
                code = code or 1
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
