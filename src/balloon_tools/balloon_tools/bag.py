"""ROS-free helpers to write, repair and read the balloon graph's rosbag2 bags (rosbags 0.11).

* :func:`make_typestore` -- the Jazzy typestore plus our own ``balloon_msgs`` types, registered
  from the ``.msg`` files (single source of truth), found through the ament index
  (``share/balloon_msgs/msg``) or, failing that, in the source tree ``src/balloon_msgs/msg``.
* :func:`qos_to_rosbags` -- QoS of an endpoint (any object with rclpy's ``QoSProfile``
  attributes) to the :class:`rosbags.interfaces.Qos` that ``Writer.add_connection`` expects.
* :func:`reindex` -- repair an MCAP bag whose writer died (SIGKILL): keep every complete chunk,
  close the file with a valid footer and write the missing ``metadata.yaml``.
* :func:`read_bag` -- every topic of a bag as numpy time series (:class:`TopicSeries`),
  tolerant of truncated bags (it says what is missing in :attr:`BagData.problems`).

Times are in seconds (float64) of the bag's clock: sim time when the recorder ran with
``use_sim_time``, else system time.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BagData",
    "TopicSeries",
    "find_msg_dir",
    "is_incomplete",
    "make_typestore",
    "qos_to_rosbags",
    "read_bag",
    "reindex",
]

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_INFINITE_SEC = 2147483647
_INFINITE_NSEC = 4294967295
_STATS_FILE = "recorder_stats.json"


# --------------------------------------------------------------------------------------------
# typestore
# --------------------------------------------------------------------------------------------
def find_msg_dir(package: str = "balloon_msgs") -> Path | None:
    """Directory holding ``<package>``'s ``.msg`` files (installed share first, then source)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory(package)) / "msg"
        if path.is_dir():
            return path
    except Exception:
        pass
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        path = Path(prefix) / "share" / package / "msg"
        if prefix and path.is_dir():
            return path
    here = Path(__file__).resolve()
    for parent in here.parents:
        path = parent / "src" / package / "msg"
        if path.is_dir():
            return path
    return None


_TYPESTORE_CACHE: dict[str, Any] = {}


def make_typestore(extra_msg_dirs: tuple[Path, ...] = ()) -> Any:
    """Jazzy typestore with every ``balloon_msgs`` type registered from its ``.msg`` file."""
    key = ",".join(str(p) for p in extra_msg_dirs)
    if key in _TYPESTORE_CACHE:
        return _TYPESTORE_CACHE[key]
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    dirs = [d for d in (find_msg_dir("balloon_msgs"), *extra_msg_dirs) if d is not None]
    if not dirs:
        msg = "balloon_msgs .msg files not found (no ament index entry, no src/balloon_msgs/msg)"
        raise FileNotFoundError(msg)
    types: dict[str, Any] = {}
    for directory in dirs:
        package = directory.parent.name
        for path in sorted(directory.glob("*.msg")):
            if not path.exists():  # a dangling link: colcon --symlink-install keeps the links
                continue  # of .msg files removed from the source tree
            types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    store.register(types)
    _TYPESTORE_CACHE[key] = store
    return store


def register_msgtype(store: Any, msgtype: str) -> bool:
    """Register ``pkg/msg/Name`` from an installed ``.msg`` file if the store lacks it."""
    if msgtype in store.fielddefs:
        return True
    from rosbags.typesys import get_types_from_msg

    parts = msgtype.split("/")
    if len(parts) != 3:
        return False
    package, _, name = parts
    msg_dir = find_msg_dir(package)
    if msg_dir is None or not (msg_dir / f"{name}.msg").is_file():
        return False
    try:
        store.register(get_types_from_msg((msg_dir / f"{name}.msg").read_text(), msgtype))
    except Exception:
        return False
    return msgtype in store.fielddefs


# --------------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------------
def _qos_time(duration: Any) -> Any:
    from rosbags.interfaces import QosTime

    nanoseconds = int(getattr(duration, "nanoseconds", duration or 0))
    if nanoseconds >= 2**62 or nanoseconds < 0:  # RMW_DURATION_INFINITE / unspecified
        return QosTime(_INFINITE_SEC, _INFINITE_NSEC)
    return QosTime(nanoseconds // 1_000_000_000, nanoseconds % 1_000_000_000)


def qos_to_rosbags(qos: Any) -> Any:
    """rclpy ``QoSProfile`` (as offered by a publisher) -> ``rosbags.interfaces.Qos``.

    The RMW enum values are the ones rosbags uses (RELIABLE = 1, TRANSIENT_LOCAL = 1, ...).
    Infinite durations become ``{sec: 2147483647, nsec: 4294967295}`` as in rosbag2.
    """
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
    )

    def _enum(cls: Any, value: Any) -> Any:
        try:
            return cls(int(value))
        except (ValueError, TypeError):
            return cls.UNKNOWN

    return Qos(
        history=_enum(QosHistory, qos.history),
        depth=int(qos.depth),
        reliability=_enum(QosReliability, qos.reliability),
        durability=_enum(QosDurability, qos.durability),
        deadline=_qos_time(qos.deadline),
        lifespan=_qos_time(qos.lifespan),
        liveliness=_enum(QosLiveliness, qos.liveliness),
        liveliness_lease_duration=_qos_time(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


# --------------------------------------------------------------------------------------------
# repair of a bag whose writer was killed
# --------------------------------------------------------------------------------------------
def _bag_info(
    storage: str, file_name: str, start: int, duration: int, total: int, topics: list
) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a repaired one-file bag (metadata.yaml, version 9)."""
    return {
        "version": 9,
        "storage_identifier": storage,
        "relative_file_paths": [file_name],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": topics,
        "compression_format": "",
        "compression_mode": "",
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": total,
            }
        ],
        "custom_data": {"balloon_reindexed": "true"},
        "ros_distro": "rosbags",
    }


def _mcap_file(bag: Path) -> Path | None:
    if bag.is_file() and bag.suffix == ".mcap":
        return bag
    files = sorted(bag.glob("*.mcap"))
    return files[0] if files else None


def _db3_file(bag: Path) -> Path | None:
    files = sorted(bag.glob("*.db3")) if bag.is_dir() else []
    return files[0] if files else None


def _reindex_sqlite(bag: Path, db: Path) -> dict[str, Any]:
    """metadata.yaml for a sqlite3 bag whose recorder died (data committed at each flush)."""
    import sqlite3

    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        rows = con.execute(
            "SELECT t.id, t.name, t.type, t.serialization_format, t.offered_qos_profiles, "
            "t.type_description_hash, COUNT(m.id), MIN(m.timestamp), MAX(m.timestamp) "
            "FROM topics t LEFT JOIN messages m ON m.topic_id = t.id GROUP BY t.id ORDER BY t.id"
        ).fetchall()
    finally:
        con.close()
    topics = []
    total, t0, t1 = 0, 2**63 - 1, 0
    counts = {}
    for _id, name, typ, fmt, qos, digest, n, lo, hi in rows:
        topics.append(
            {
                "topic_metadata": {
                    "name": name,
                    "type": typ,
                    "serialization_format": fmt,
                    "offered_qos_profiles": yaml.load(qos) if qos else [],
                    "type_description_hash": digest,
                },
                "message_count": int(n),
            }
        )
        counts[name] = int(n)
        total += int(n)
        if n:
            t0, t1 = min(t0, lo), max(t1, hi)
    start = t0 if total else 0
    duration = t1 - t0 if total else 0
    info = _bag_info("sqlite3", db.name, start, duration, total, topics)
    yaml.default_flow_style = False
    tmp = bag / "metadata.yaml.tmp"
    with tmp.open("w") as out:
        yaml.dump({"rosbag2_bagfile_information": info}, out)
    tmp.replace(bag / "metadata.yaml")
    return {
        "repaired": True,
        "path": str(bag),
        "messages": total,
        "chunks": None,
        "dropped_bytes": 0,
        "counts": counts,
    }


def is_incomplete(bag: str | Path) -> bool:
    """True when the bag lacks metadata.yaml or its MCAP file has no valid end magic."""
    bag = Path(bag)
    if not (bag / "metadata.yaml").exists():
        return True
    mcap = _mcap_file(bag)
    if mcap is None:
        return False
    with mcap.open("rb") as fh:
        size = fh.seek(0, 2)
        if size < 37:
            return True
        fh.seek(-8, 2)
        return fh.read(8) != _MCAP_MAGIC


@dataclass
class _Chunk:
    start: int  # file offset of the chunk record (its opcode byte)
    end: int  # file offset after the chunk record
    t0: int
    t1: int
    compression: str
    csize: int
    usize: int
    msgs: dict[int, list[tuple[int, int]]]  # channel -> [(log_time, offset in chunk)]
    index_offsets: dict[int, int] = field(default_factory=dict)  # channel -> file offset
    index_end: int = 0


@dataclass
class _Scan:
    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> name, enc, data
    channels: dict[int, tuple[int, str, str, bytes]] = field(default_factory=dict)
    chunks: list[_Chunk] = field(default_factory=list)


def _read_str(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode(), pos + 4 + n


def _scan_chunk(buf: memoryview, scan: _Scan) -> dict[int, list[tuple[int, int]]]:
    msgs: dict[int, list[tuple[int, int]]] = defaultdict(list)
    pos = 0
    size = len(buf)
    while pos + 9 <= size:
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        body = buf[pos + 9 : pos + 9 + length]
        if op == 0x03:
            (sid,) = struct.unpack_from("<H", body, 0)
            name, p = _read_str(body, 2)
            enc, p = _read_str(body, p)
            (n,) = struct.unpack_from("<I", body, p)
            scan.schemas[sid] = (name, enc, bytes(body[p + 4 : p + 4 + n]).decode())
        elif op == 0x04:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, p = _read_str(body, 4)
            enc, p = _read_str(body, p)
            (n,) = struct.unpack_from("<I", body, p)
            scan.channels[cid] = (sid, topic, enc, bytes(body[p + 4 : p + 4 + n]))
        elif op == 0x05:
            (cid,) = struct.unpack_from("<H", body, 0)
            (log_time,) = struct.unpack_from("<Q", body, 6)
            msgs[cid].append((log_time, pos))
        pos += 9 + length
    return msgs


def _scan_file(raw: memoryview, scan: _Scan) -> None:
    """Top-level records after the header: chunks and their message indexes, until the data
    ends, the file is cut or a DataEnd/Footer record starts the summary."""
    pos = 8
    size = len(raw)
    while pos + 9 <= size:
        op = raw[pos]
        (length,) = struct.unpack_from("<Q", raw, pos + 1)
        end = pos + 9 + length
        if end > size or op in (0x0F, 0x02):
            break
        body = raw[pos + 9 : end]
        if op == 0x06:
            t0, t1, usize, _crc = struct.unpack_from("<QQQI", body, 0)
            compression, p = _read_str(body, 28)
            (csize,) = struct.unpack_from("<Q", body, p)
            data = bytes(body[p + 8 : p + 8 + csize])
            if compression == "zstd":
                from backports import zstd

                data = zstd.decompress(data)
            elif compression:
                msg = f"unsupported chunk compression {compression!r}"
                raise ValueError(msg)
            msgs = _scan_chunk(memoryview(data)[:usize], scan)
            scan.chunks.append(_Chunk(pos, end, t0, t1, compression, csize, usize, msgs))
            scan.chunks[-1].index_end = end
        elif op == 0x07 and scan.chunks:
            (cid,) = struct.unpack_from("<H", body, 0)
            scan.chunks[-1].index_offsets[cid] = pos
            scan.chunks[-1].index_end = end
        pos = end


def _chunk_index(chunk: _Chunk) -> BytesIO:
    rec = BytesIO()
    rec.write(struct.pack("<QQQQ", chunk.t0, chunk.t1, chunk.start, chunk.end - chunk.start))
    rec.write(struct.pack("<I", len(chunk.index_offsets) * 10))
    for cid, offset in chunk.index_offsets.items():
        rec.write(struct.pack("<HQ", cid, offset))
    rec.write(struct.pack("<Q", chunk.index_end - chunk.end))
    comp = chunk.compression.encode()
    rec.write(struct.pack("<I", len(comp)) + comp)
    rec.write(struct.pack("<QQ", chunk.csize, chunk.usize))
    return rec


def reindex(bag: str | Path) -> dict[str, Any]:
    """Make an MCAP bag whose recorder was killed readable again, in place.

    rosbags writes MCAP as a header, then chunks (schemas and channels live in the first chunk),
    each followed by its message indexes, and at close a summary, a footer and
    ``metadata.yaml``. A SIGKILL leaves the chunks flushed so far and maybe part of one more.
    This keeps every complete chunk, drops the partial tail (message indexes are rewritten if
    they were cut), appends the summary (schemas, channels, chunk indexes, statistics) and the
    footer with rosbags' own MCAP writer, and writes ``metadata.yaml`` with the per-topic counts
    found. A complete bag is left alone. Returns a summary dict (``repaired``, ``messages``,
    ``chunks``, ``dropped_bytes``, per-topic ``counts``). A sqlite3 bag (committed at every
    recorder flush) only needs its ``metadata.yaml``, written from its tables.
    """
    from rosbags.rosbag2.metadata import dump_qos_v9
    from rosbags.rosbag2.storage_mcap import Channel, McapWriter, PendingChunk, Schema, get_qos
    from ruamel.yaml import YAML

    bag = Path(bag)
    if not is_incomplete(bag):
        return {"repaired": False, "path": str(bag)}
    mcap = _mcap_file(bag)
    if mcap is None:
        db = _db3_file(bag)
        if db is not None:
            return _reindex_sqlite(bag, db)
        msg = f"{bag}: no .mcap or .db3 file to reindex"
        raise FileNotFoundError(msg)
    raw = mcap.read_bytes()
    if raw[:8] != _MCAP_MAGIC or len(raw) < 9:
        msg = f"{mcap}: not an MCAP file (bad magic)"
        raise ValueError(msg)
    complete = raw[-8:] == _MCAP_MAGIC and len(raw) > 45
    if complete:  # only metadata.yaml is missing: read it back from the file
        from rosbags.rosbag2.storage_mcap import McapReader

        reader = McapReader(mcap)
        reader.open()
        counts = {c.topic: c.msgcount for c in reader.connections}
        scan_total = sum(counts.values())
        reader.close()
        _write_metadata_from_reader(bag, mcap)
        return {
            "repaired": True,
            "path": str(bag),
            "messages": scan_total,
            "chunks": None,
            "dropped_bytes": 0,
            "counts": counts,
        }
    (hlen,) = struct.unpack_from("<Q", raw, 9)
    header_end = 8 + 9 + hlen
    scan = _Scan()
    _scan_file(memoryview(raw), scan)
    good_end = header_end
    rewrite_last_index = False
    if scan.chunks:
        last = scan.chunks[-1]
        if set(last.index_offsets) != set(last.msgs):
            rewrite_last_index = True
            good_end = last.end
            last.index_offsets = {}
        else:
            good_end = last.index_end
    counts: dict[int, int] = defaultdict(int)
    t_start, t_end = 2**63 - 1, 0
    for chunk in scan.chunks:
        for cid, msgs in chunk.msgs.items():
            counts[cid] += len(msgs)
            t_start = min(t_start, chunk.t0)
            t_end = max(t_end, chunk.t1)
    total = int(sum(counts.values()))
    schemas = [Schema(sid, *v) for sid, v in sorted(scan.schemas.items())]
    channels = [
        Channel(cid, scan.schemas.get(sid, ("__schemaless__",))[0], topic, enc, meta)
        for cid, (sid, topic, enc, meta) in sorted(scan.channels.items())
    ]
    topics = []
    for cid, (sid, topic, enc, meta) in sorted(scan.channels.items()):
        msgtype = scan.schemas.get(sid, ("",))[0]
        topics.append(
            {
                "topic_metadata": {
                    "name": topic,
                    "type": msgtype,
                    "serialization_format": enc,
                    "offered_qos_profiles": dump_qos_v9(get_qos(meta)),
                    "type_description_hash": _rihs01(msgtype),
                },
                "message_count": int(counts.get(cid, 0)),
            }
        )
    start = t_start if total else 0
    duration = max(0, t_end - t_start) if total else 0
    info = _bag_info("mcap", mcap.name, start, duration, total, topics)
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    text = BytesIO()
    yaml.dump(info, text)

    with mcap.open("r+b") as fh:
        fh.truncate(good_end)
        fh.seek(good_end)
        if rewrite_last_index:
            last = scan.chunks[-1]
            for cid, msgs in last.msgs.items():
                last.index_offsets[cid] = fh.tell()
                body = struct.pack("<HI", cid, len(msgs) * 16) + b"".join(
                    struct.pack("<QQ", ts, off) for ts, off in msgs
                )
                fh.write(b"\x07" + struct.pack("<Q", len(body)) + body)
            last.index_end = fh.tell()
        # finish the file with rosbags' own writer (summary, statistics, footer)
        writer = McapWriter.__new__(McapWriter)
        writer.path = mcap
        writer.bio = fh
        writer.schemas = schemas
        writer.channels = channels
        writer.chunks = [_chunk_index(c) for c in scan.chunks]
        writer.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        writer.compression = ""
        writer.compressor = lambda x: x
        writer.message_start_time = t_start
        writer.message_end_time = t_end
        writer.channel_stats = {cid: int(counts.get(cid, 0)) for cid in scan.channels}
        writer.close(9, text.getvalue().decode().strip())  # closes fh
    tmp = bag / "metadata.yaml.tmp"
    with tmp.open("w") as out:
        yaml.dump({"rosbag2_bagfile_information": info}, out)
    tmp.replace(bag / "metadata.yaml")
    names = {cid: ch[1] for cid, ch in scan.channels.items()}
    return {
        "repaired": True,
        "path": str(bag),
        "messages": total,
        "chunks": len(scan.chunks),
        "dropped_bytes": len(raw) - good_end,
        "counts": {names[c]: int(n) for c, n in counts.items() if c in names},
    }


def _write_metadata_from_reader(bag: Path, mcap: Path) -> None:
    """metadata.yaml for a complete MCAP file (its rosbag2 metadata record holds it)."""
    from mcap.reader import make_reader

    with mcap.open("rb") as fh:
        for record in make_reader(fh).iter_metadata():
            if record.name == "rosbag2" and "serialized_metadata" in record.metadata:
                text = record.metadata["serialized_metadata"]
                lines = "\n".join("  " + line for line in text.splitlines())
                (bag / "metadata.yaml").write_text(f"rosbag2_bagfile_information:\n{lines}\n")
                return
    msg = f"{mcap}: complete MCAP file without rosbag2 metadata record"
    raise ValueError(msg)


def _rihs01(msgtype: str) -> str:
    try:
        store = make_typestore()
        if msgtype in store.fielddefs:
            return str(store.hash_rihs01(msgtype))
    except Exception:
        pass
    return ""


# --------------------------------------------------------------------------------------------
# reading into numpy
# --------------------------------------------------------------------------------------------
@dataclass
class TopicSeries:
    """One topic as columns. ``t`` = bag (receive) time [s]; fields flattened with dots.

    Numeric fields are float64/int64/bool arrays (fixed arrays become (N, k) arrays, e.g.
    ``delta``), nested messages are flattened (``omega_p.x``, ``header.stamp`` in seconds),
    strings and variable-length arrays are kept as Python lists.
    """

    topic: str
    msgtype: str
    t: np.ndarray
    fields: dict[str, Any]

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, name: str) -> Any:
        return self.fields[name]

    def __contains__(self, name: object) -> bool:
        return name in self.fields

    def get(self, name: str, default: Any = None) -> Any:
        return self.fields.get(name, default)


@dataclass
class BagData:
    """A whole bag: per-topic series, bag metadata, recorder stats and what is missing."""

    path: Path
    topics: dict[str, TopicSeries]
    start: float
    end: float
    problems: list[str]
    recorder_stats: dict[str, Any] | None
    qos: dict[str, list[dict[str, Any]]]
    counts: dict[str, int]  # messages per topic in the bag (as read)
    # recorder's receive_times.npz: topic -> (header stamp [ns sim], receive time [ns system])
    receive_times: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def __contains__(self, topic: object) -> bool:
        return topic in self.topics and len(self.topics[topic]) > 0

    def __getitem__(self, topic: str) -> TopicSeries:
        return self.topics[topic]


_FIELDS: dict[type, tuple[str, ...] | None] = {}


def _fields_of(cls: type) -> tuple[str, ...] | None:
    """Field names of a rosbags message class (None: not a message), cached per class."""
    try:
        return _FIELDS[cls]
    except KeyError:
        names = None
        if dataclasses.is_dataclass(cls):
            names = tuple(f.name for f in dataclasses.fields(cls) if f.name != "__msgtype__")
        _FIELDS[cls] = names
        return names


def _flatten(obj: Any, prefix: str, out: dict[str, list[Any]]) -> None:
    names = _fields_of(type(obj))
    if names is None:
        out.setdefault(prefix, []).append(obj)
    elif names == ("sec", "nanosec"):  # builtin_interfaces/Time or Duration -> seconds
        out.setdefault(prefix, []).append(obj.sec + obj.nanosec * 1e-9)
    else:
        for name in names:
            _flatten(getattr(obj, name), f"{prefix}.{name}" if prefix else name, out)


def _columns(rows: dict[str, list[Any]], n: int) -> dict[str, Any]:
    cols: dict[str, Any] = {}
    for name, values in rows.items():
        if len(values) != n:
            cols[name] = values
            continue
        first = values[0] if values else None
        if isinstance(first, np.ndarray):
            if first.dtype.kind in "biuf" and all(v.shape == first.shape for v in values):
                cols[name] = np.stack(values) if values else np.empty((0,))
            else:
                cols[name] = values
        elif isinstance(first, bool | np.bool_):
            cols[name] = np.asarray(values, dtype=bool)
        elif isinstance(first, int | float | np.integer | np.floating):
            cols[name] = np.asarray(values, dtype=np.float64 if isinstance(first, float) else None)
        else:
            cols[name] = values
    return cols


def _stamp_parser(store: Any, msgtype: str) -> Any:
    """Fast path: (stamp [s], seq or None) straight from the CDR bytes of a message whose first
    field is a ``std_msgs/Header`` (then optionally ``uint32 seq``), or of a ``Clock``."""
    fields = store.fielddefs.get(msgtype)
    if fields is None:
        return None
    names = fields[1]
    if msgtype == "rosgraph_msgs/msg/Clock":
        kind = "clock"
    elif names and names[0][1][0] == 2 and names[0][1][1] == "std_msgs/msg/Header":
        kind = "seq" if len(names) > 1 and names[1][0] == "seq" else "header"
    else:
        return None

    def parse(data: bytes) -> tuple[float, int | None]:
        fmt = "<" if data[1] == 1 else ">"
        sec, nsec = struct.unpack_from(fmt + "iI", data, 4)
        seq = None
        if kind == "seq":
            (n,) = struct.unpack_from(fmt + "I", data, 12)
            p = 16 + n
            p = 4 + ((p - 4 + 3) & ~3)
            (seq,) = struct.unpack_from(fmt + "I", data, p)
        return sec + nsec * 1e-9, seq

    return parse


def read_bag(
    bag: str | Path,
    topics: list[str] | None = None,
    *,
    stamps_only: tuple[str, ...] = (),
    repair: bool = False,
) -> BagData:
    """Read a bag of ours into :class:`BagData` (numpy series per topic).

    Tolerant: a bag without ``metadata.yaml`` or with a truncated MCAP file is read from a
    repaired copy of its index (``repair=True`` repairs it in place with :func:`reindex`;
    otherwise the repair is done on a temporary copy), a message that fails to decode is
    skipped and counted; every such event is listed in ``problems``. For the topics in
    ``stamps_only`` only ``header.stamp`` (``clock`` for /clock, as ``header.stamp``) and
    ``seq`` are read, straight from the CDR bytes (10x faster than decoding).
    """
    from rosbags.highlevel import AnyReader

    bag = Path(bag)
    problems: list[str] = []
    if not bag.exists():
        msg = f"bag not found: {bag}"
        raise FileNotFoundError(msg)
    read_path = bag
    tmpdir = None
    if (_mcap_file(bag) is not None or _db3_file(bag) is not None) and is_incomplete(bag):
        if repair:
            info = reindex(bag)
        else:
            import shutil
            import tempfile

            tmpdir = tempfile.TemporaryDirectory(prefix="balloon_bag_")
            read_path = Path(tmpdir.name) / bag.name
            read_path.mkdir()
            for item in bag.iterdir():
                if item.suffix in (".mcap", ".db3") or item.name.endswith((".db3-wal", "-shm")):
                    shutil.copyfile(item, read_path / item.name)
            info = reindex(read_path)
        problems.append(
            "bag was not closed (no metadata.yaml / no MCAP footer): recorder killed? "
            f"read the {info.get('messages', 0)} messages of its {info.get('chunks', 0)} "
            f"complete chunks, dropped a partial tail of {info.get('dropped_bytes', 0)} bytes"
        )
    store = make_typestore()
    stats = None
    stats_path = bag / _STATS_FILE
    if stats_path.is_file():
        try:
            stats = json.loads(stats_path.read_text())
        except ValueError as exc:
            problems.append(f"{stats_path.name} unreadable: {exc}")
    else:
        problems.append(f"no {_STATS_FILE} (recorder did not close the bag)")
    try:
        rows: dict[str, dict[str, list[Any]]] = {}
        times: dict[str, list[int]] = {}
        types: dict[str, str] = {}
        qos: dict[str, list[dict[str, Any]]] = {}
        bad: dict[str, int] = defaultdict(int)
        with AnyReader([read_path], default_typestore=store) as reader:
            from rosbags.rosbag2.metadata import dump_qos_v9

            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for c in conns:
                types[c.topic] = c.msgtype
                ext = c.ext
                if hasattr(ext, "offered_qos_profiles"):
                    qos[c.topic] = dump_qos_v9(list(ext.offered_qos_profiles))
            fast = {}
            for c in conns:
                if c.topic in stamps_only:
                    parser = _stamp_parser(store, c.msgtype)
                    if parser is not None:
                        fast[c.topic] = parser
            for conn, timestamp, data in reader.messages(connections=conns):
                topic = conn.topic
                parser = fast.get(topic)
                try:
                    if parser is not None:
                        stamp, seq = parser(data)
                        row = rows.setdefault(topic, {})
                        row.setdefault("header.stamp", []).append(stamp)
                        if seq is not None:
                            row.setdefault("seq", []).append(seq)
                    else:
                        _flatten(
                            reader.deserialize(data, conn.msgtype), "", rows.setdefault(topic, {})
                        )
                except Exception:
                    bad[topic] += 1
                    continue
                times.setdefault(topic, []).append(timestamp)
            start = reader.start_time * 1e-9 if reader.message_count else 0.0
            end = reader.end_time * 1e-9 if reader.message_count else 0.0
    finally:
        if tmpdir is not None:
            tmpdir.cleanup()
    for topic, n in bad.items():
        problems.append(f"{topic}: {n} messages could not be decoded")
    series: dict[str, TopicSeries] = {}
    for topic, msgtype in types.items():
        t = np.asarray(times.get(topic, []), dtype=np.int64) * 1e-9
        series[topic] = TopicSeries(topic, msgtype, t, _columns(rows.get(topic, {}), t.size))
    counts = {k: len(v) for k, v in series.items()}
    stamps = [v.t for v in series.values() if v.t.size]
    if stamps:  # exact first/last receive time (the reader's end time is exclusive)
        start = float(min(t.min() for t in stamps))
        end = float(max(t.max() for t in stamps))
    recv: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    recv_path = bag / "receive_times.npz"
    if recv_path.is_file():
        try:
            with np.load(recv_path) as npz:
                for i, topic in enumerate(npz["topics"]):
                    recv[str(topic)] = (npz[f"stamp{i}"], npz[f"recv{i}"])
        except (OSError, ValueError, KeyError) as exc:
            problems.append(f"receive_times.npz unreadable: {exc}")
    return BagData(bag, series, start, end, problems, stats, qos, counts, recv)


# --------------------------------------------------------------------------------------------
# writing (tests, benchmarks, tools)
# --------------------------------------------------------------------------------------------
def write_messages(
    path: str | Path,
    messages: list[tuple[str, str, int, Any]],
    *,
    storage: str = "mcap",
    recorder_counts: bool = True,
    time_source: str = "sim",
) -> None:
    """Write ``(topic, msgtype, timestamp_ns, message_object)`` to a new bag with rosbags.

    Messages are rosbags message objects (``make_typestore().types[msgtype](...)``). Also
    writes ``recorder_stats.json`` like the recorder when ``recorder_counts``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = make_typestore()
    path = Path(path)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    conns: dict[str, Any] = {}
    counts: dict[str, int] = defaultdict(int)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        for topic, msgtype, stamp, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], int(stamp), store.serialize_cdr(msg, msgtype))
            counts[topic] += 1
    if recorder_counts:
        stats = {
            "bag": str(path),
            "storage": storage,
            "time_source": time_source,
            "messages": sum(counts.values()),
            "counts": dict(sorted(counts.items())),
        }
        (path / _STATS_FILE).write_text(json.dumps(stats, indent=2) + "\n")


def synthetic_flight(
    duration: float = 60.0,
    *,
    pitch_freq: float = 0.25,
    pitch_amp: float = 0.02,
    decay_tau: float = 20.0,
    release_at: float | None = 45.0,
    release_tilt: float = 0.003,
    release_rate: float = 0.0005,
    latency: float = 0.005,
    st_latency: float = 0.15,
    drop_seq: dict[str, list[int]] | None = None,
    est_bias: float = 0.001,
    est_sigma: float = 0.002,
) -> list[tuple[str, str, int, Any]]:
    """Messages of a fake flight with known signals (for tests and the analysis benchmark).

    Payload pitch ``theta_p = pitch_amp exp(-t/decay_tau) sin(2 pi pitch_freq t)`` [rad] at
    100 Hz, roll zero, capsule tilt = |theta_p|, tilt rate = |theta_p_dot|. Every message is
    received ``latency`` s after its stamp (star tracker: published ``st_latency`` after
    exposure). Commands carry ``source_stamp`` = the IMU sample of the same tick. The estimator
    reports ``theta_p`` with a constant error ``est_bias`` and 1-sigma ``est_sigma``.
    ``drop_seq`` = {topic: [seq, ...]} leaves those messages out (publisher seq gaps); the
    per-node SensorSync counters are keyed ``/sensors/sync#<node>``.
    Release: command and truth at ``release_at`` with the given true tilt/rate [rad, rad/s].
    """
    from balloon_common.requirement import TILT_MAX_DEG, TILT_RATE_MAX_DEG_S

    store = make_typestore()
    T = store.types
    drop_seq = drop_seq or {}
    msgs: list[tuple[str, str, int, Any]] = []
    seqs: dict[str, int] = defaultdict(int)

    def time_(t: float) -> Any:
        ns = round(t * 1e9)
        return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(t: float, frame: str = "payload") -> Any:
        return T["std_msgs/msg/Header"](stamp=time_(t), frame_id=frame)

    def add(topic: str, msgtype: str, t_recv: float, build: Any, counter: str = "") -> None:
        key = counter or topic
        seq = seqs[key]
        seqs[key] += 1
        if seq in drop_seq.get(key, ()):
            return
        msgs.append((topic, msgtype, round(t_recv * 1e9), build(seq)))

    vec = T["geometry_msgs/msg/Vector3"]
    quat = T["geometry_msgs/msg/Quaternion"]
    f64 = np.float64
    n = round(duration / 0.01)
    for k in range(n + 1):
        t = round(k * 0.01, 9)
        env = pitch_amp * math.exp(-t / decay_tau)
        w = 2 * math.pi * pitch_freq
        th = env * math.sin(w * t)
        thd = env * (w * math.cos(w * t) - math.sin(w * t) / decay_tau)
        d1 = 0.1 * math.sin(0.05 * 2 * math.pi * t)
        d1d = 0.1 * 0.05 * 2 * math.pi * math.cos(0.05 * 2 * math.pi * t)
        add(
            "/clock",
            "rosgraph_msgs/msg/Clock",
            t,
            lambda s, t=t: T["rosgraph_msgs/msg/Clock"](clock=time_(t)),
        )
        add(
            "/plant/state",
            "balloon_msgs/msg/PlantState",
            t + latency,
            lambda s, t=t, th=th, thd=thd, d1=d1, d1d=d1d: T["balloon_msgs/msg/PlantState"](
                header=header(t, "world"),
                seq=s,
                x_i=0.0,
                y_i=0.0,
                z_i=0.0,
                phi_b=0.0,
                theta_b=0.0,
                psi_b=0.0,
                phi_t=0.0,
                theta_t=0.0,
                phi_p=0.0,
                theta_p=th,
                psi_p=0.0,
                delta_1=d1,
                delta_2=0.0,
                x_i_dot=0.0,
                y_i_dot=0.0,
                z_i_dot=0.0,
                phi_b_dot=0.0,
                theta_b_dot=0.0,
                psi_b_dot=0.0,
                phi_t_dot=0.0,
                theta_t_dot=0.0,
                phi_p_dot=0.0,
                theta_p_dot=thd,
                psi_p_dot=0.0,
                delta_1_dot=d1d,
                delta_2_dot=0.0,
                damper_fitted=False,
                xi=np.zeros(2, f64),
                xi_dot=np.zeros(2, f64),
                orientation_p=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                omega_p=vec(x=0.0, y=thd, z=0.0),
                specific_force_imu=vec(x=0.0, y=0.0, z=9.8),
                tether_to_payload=np.zeros(2, f64),
                capsule_tilt=abs(th),
                capsule_tilt_rate=abs(thd),
                energy=0.0,
            ),
        )
        add(
            "/sensors/imu",
            "sensor_msgs/msg/Imu",
            t + latency,
            lambda s, t=t, thd=thd: T["sensor_msgs/msg/Imu"](
                header=header(t, "imu"),
                orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.full(9, -1.0),
                angular_velocity=vec(x=0.0, y=thd, z=0.0),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=vec(x=0.0, y=0.0, z=9.8),
                linear_acceleration_covariance=np.zeros(9),
            ),
        )
        if k % 5 == 0:  # control rate 20 Hz
            add(
                "/plant/actuator_state",
                "balloon_msgs/msg/ActuatorState",
                t + latency,
                lambda s, t=t, d1=d1, d1d=d1d: T["balloon_msgs/msg/ActuatorState"](
                    header=header(t),
                    seq=s,
                    delta=np.array([d1, 0.0]),
                    delta_dot=np.array([d1d, 0.0]),
                    u_applied=np.zeros(2),
                    at_position_limit=np.array([abs(d1) > 0.099, False]),
                    at_rate_limit=np.array([False, False]),
                ),
            )
            add(
                "/actuator/command",
                "balloon_msgs/msg/ActuatorCommand",
                t + 2 * latency,
                lambda s, t=t: T["balloon_msgs/msg/ActuatorCommand"](
                    header=header(t),
                    seq=s,
                    u=np.zeros(2),
                    delta_target=np.zeros(2),
                    mode=1,
                    source_stamp=time_(t),
                ),
            )
            add(
                "/estimator/state",
                "balloon_msgs/msg/EstimatorState",
                t + 2 * latency,
                lambda s, t=t, th=th, thd=thd: T["balloon_msgs/msg/EstimatorState"](
                    header=header(t),
                    seq=s,
                    names=["theta_p", "theta_p_dot"],
                    x=np.array([th + est_bias, thd]),
                    covariance=np.array([est_sigma**2, 0.0, 0.0, (est_sigma / 10) ** 2]),
                    capsule_tilt=abs(th) + est_bias,
                    capsule_tilt_sigma=est_sigma,
                    capsule_tilt_rate=abs(thd),
                    capsule_tilt_rate_sigma=est_sigma / 10,
                    perfect_measurement=False,
                    valid=True,
                    reason="",
                ),
            )
            tilt_deg = math.degrees(abs(th))
            rate_deg = math.degrees(abs(thd))
            released = release_at is not None and t >= release_at
            add(
                "/drop/status",
                "balloon_msgs/msg/DropStatus",
                t + 2 * latency,
                lambda s, t=t, th=th, thd=thd, a=tilt_deg, b=rate_deg, r=released: T[
                    "balloon_msgs/msg/DropStatus"
                ](
                    header=header(t),
                    seq=s,
                    tilt=abs(th),
                    tilt_limit=math.radians(TILT_MAX_DEG),
                    tilt_margin=0.0,
                    tilt_rate=abs(thd),
                    tilt_rate_limit=math.radians(TILT_RATE_MAX_DEG_S),
                    tilt_rate_margin=0.0,
                    k_sigma=3.0,
                    tilt_ok=a < 0.5,
                    tilt_rate_ok=b < 0.1,
                    inputs_ok=True,
                    time_in_window=0.0,
                    dwell_required=1.0,
                    next_window_eta=math.nan,
                    state=2 if r else (1 if (a < 0.5 and b < 0.1) else 0),
                    armed=True,
                    released=r,
                    reason="",
                ),
            )
            if "balloon_msgs/msg/SensorSync" in T:  # one barrier per sensor node and tick
                for node in ("imu", "encoder", "star_tracker"):
                    add(
                        "/sensors/sync",
                        "balloon_msgs/msg/SensorSync",
                        t + latency,
                        lambda s, t=t, node=node: T["balloon_msgs/msg/SensorSync"](
                            header=header(t),
                            seq=s,
                            node=node,
                            topics=[f"/sensors/{node}"],
                            published=np.array([s], dtype=np.uint32),
                        ),
                        counter=f"/sensors/sync#{node}",
                    )
        if k % 25 == 0:  # star tracker 4 Hz, published st_latency after exposure
            add(
                "/sensors/star_tracker",
                "balloon_msgs/msg/StarTracker",
                t + st_latency + latency,
                lambda s, t=t: T["balloon_msgs/msg/StarTracker"](
                    header=header(t, "star_tracker"),
                    seq=s,
                    publish_stamp=time_(t + st_latency),
                    orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.zeros(9),
                    valid=True,
                    status=0,
                ),
            )
        if release_at is not None and abs(t - release_at) < 0.005:
            add(
                "/drop/release",
                "balloon_msgs/msg/ReleaseCommand",
                t + 2 * latency,
                lambda s, t=t: T["balloon_msgs/msg/ReleaseCommand"](
                    header=header(t),
                    seq=s,
                    tilt=release_tilt,
                    tilt_rate=release_rate,
                    tilt_sigma=0.0,
                    tilt_rate_sigma=0.0,
                    reason="window held",
                ),
            )
            add(
                "/plant/release_truth",
                "balloon_msgs/msg/ReleaseTruth",
                t + 3 * latency,
                lambda s, t=t: T["balloon_msgs/msg/ReleaseTruth"](
                    header=header(t, "world"),
                    seq=s,
                    capsule_tilt=release_tilt,
                    capsule_tilt_rate=release_rate,
                    tilt_limit=math.radians(TILT_MAX_DEG),
                    tilt_rate_limit=math.radians(TILT_RATE_MAX_DEG_S),
                    requirement_met=bool(
                        math.degrees(release_tilt) < 0.5 and math.degrees(release_rate) < 0.1
                    ),
                    orientation_p=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                    omega_p=vec(x=0.0, y=0.0, z=0.0),
                    delta=np.zeros(2),
                ),
            )
    msgs.sort(key=lambda m: m[2])
    return msgs
