"""Messages of a fixed shape written straight to CDR bytes, without a message object.

Publishing a ROS message from Python costs its construction (one property setter per field),
rclpy's conversion to the C struct and the serialisation; for the many small fixed-layout
messages of the lock-stepped graph (``/plant/state``, ``/sensors/imu``, ... five per control
tick each) that is most of a node's work (docs/architecture.md, "Speed"). A :class:`CdrWriter`
packs the numeric fields of one message type and shape with one ``struct`` call into the
bytes that ``rclpy.serialization.serialize_message`` would produce, and
``Publisher.publish(bytes)`` sends them as they are (``publish_raw``): the readers, the
recorder and the bag see the same bytes.

The shape comes from a template message: its strings (``header.frame_id``) and the lengths of
its sequences are constants of the writer; every numeric leaf (basic types, fixed arrays,
nested messages, sequences of the fixed length) is a slot, in field order (:attr:`fields`).
Layout: plain CDR (XCDR1) as Fast DDS writes ROS 2 messages: the 4-byte encapsulation header,
then each primitive aligned to its size (8 at most) relative to the end of that header; a
string is its uint32 length (with the NUL), its bytes and the NUL; a sequence its uint32
length and its elements.

The writer is checked when it is built: a copy of the template filled with distinct values in
every slot is serialised by rclpy and by the writer, and the bytes must be equal
(:attr:`ok`; :meth:`check` for any message). A node uses the writer only when that holds and
otherwise publishes message objects, saying so (:func:`checked_writer`).
"""

from __future__ import annotations

import copy
import math
import os
import struct
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["CdrWriter", "WriterCache", "checked_writer", "header_stamp_ns"]


def header_stamp_ns(data: bytes) -> int:
    """The leading time stamp [ns] of a CDR message that starts with one (a std_msgs/Header, a
    rosgraph_msgs/Clock): after the 4-byte encapsulation, int32 sec and uint32 nanosec in the
    byte order the encapsulation names. The caller checks ``len(data) >= 12``."""
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


# rosidl basic type -> (struct code, size)
_BASIC = {
    "double": ("d", 8),
    "float": ("f", 4),
    "int64": ("q", 8),
    "uint64": ("Q", 8),
    "int32": ("i", 4),
    "uint32": ("I", 4),
    "int16": ("h", 2),
    "uint16": ("H", 2),
    "int8": ("b", 1),
    "uint8": ("B", 1),
    "octet": ("B", 1),
    "char": ("B", 1),
    "boolean": ("?", 1),
}


class CdrWriter:
    """Serialise messages of ``type(template)`` with ``template``'s strings and sequence
    lengths (module docstring). ``pack(values)`` -> bytes, ``values`` the numeric slots in
    the order of :attr:`fields` (booleans as bool, integers as int, floats as float)."""

    def __init__(self, template: Any) -> None:
        self.msg_type = type(template)
        # ("s", code) value slot | ("c", bytes) constant | ("p", zero bytes) alignment padding
        self._parts: list[tuple[str, Any]] = []
        self.fields: list[str] = []
        self._types: list[str] = []
        self._off = 0  # offset from the CDR origin (after the encapsulation header)
        self._padding: list[tuple[int, int]] = []  # alignment gaps [begin, end) from the origin
        self._walk(template, "")
        # segments: runs of value slots (and zero padding, struct "x") packed by one Struct,
        # separated by the constant bytes of strings and sequence lengths
        self._segs: list[tuple[Any, int, int]] = []  # (Struct, first, end) | (bytes, 0, 0)
        fmt, first, vi = "<", 0, 0
        for kind, v in self._parts:
            if kind == "s":
                fmt += v
                vi += 1
            elif kind == "p":
                fmt += f"{len(v)}x"
            else:
                if fmt != "<":
                    self._segs.append((struct.Struct(fmt), first, vi))
                    fmt, first = "<", vi
                if self._segs and isinstance(self._segs[-1][0], bytes):
                    self._segs[-1] = (self._segs[-1][0] + v, 0, 0)
                else:
                    self._segs.append((v, 0, 0))
        if fmt != "<":
            self._segs.append((struct.Struct(fmt), first, vi))
        self._n_values = vi
        self._head = b"\x00\x01\x00\x00"
        self._tail = b""
        self.ok, self.reason = self._self_check(template)

    # -- layout ----------------------------------------------------------------------------
    def _pad(self, align: int) -> None:
        pad = -self._off % align
        if pad:
            self._parts.append(("p", b"\x00" * pad))
            self._padding.append((self._off, self._off + pad))
            self._off += pad

    def _slot(self, code: str, size: int, path: str, typ: str) -> None:
        self._pad(size)
        self._parts.append(("s", code))
        self._off += size
        self.fields.append(path)
        self._types.append(typ)

    def _const(self, data: bytes, align: int = 1) -> None:
        self._pad(align)
        self._parts.append(("c", data))
        self._off += len(data)

    def _walk(self, msg: Any, prefix: str) -> None:
        from rosidl_parser.definition import (
            AbstractGenericString,
            AbstractNestedType,
            AbstractSequence,
            Array,
            BasicType,
            NamespacedType,
        )

        for (name, _), slot in zip(
            msg.get_fields_and_field_types().items(), type(msg).SLOT_TYPES, strict=True
        ):
            path = prefix + name
            value = getattr(msg, name)
            if isinstance(slot, BasicType):
                code, size = _BASIC[slot.typename]
                self._slot(code, size, path, slot.typename)
            elif isinstance(slot, NamespacedType):
                self._walk(value, path + ".")
            elif isinstance(slot, AbstractGenericString):
                data = value.encode("utf-8") + b"\x00"
                self._const(struct.pack("<I", len(data)), 4)
                self._const(data)
            elif isinstance(slot, AbstractNestedType):
                elem = slot.value_type
                n = len(value)
                if isinstance(slot, AbstractSequence):
                    self._const(struct.pack("<I", n), 4)
                elif not isinstance(slot, Array):
                    raise TypeError(f"{path}: unsupported container {type(slot).__name__}")
                if isinstance(elem, BasicType):
                    code, size = _BASIC[elem.typename]
                    for i in range(n):
                        self._slot(code, size, f"{path}[{i}]", elem.typename)
                elif isinstance(elem, NamespacedType):
                    for i in range(n):
                        self._walk(value[i], f"{path}[{i}].")
                elif isinstance(elem, AbstractGenericString):
                    for i, s in enumerate(value):
                        data = s.encode("utf-8") + b"\x00"
                        self._const(struct.pack("<I", len(data)), 4)
                        self._const(data)
                        del i
                else:
                    raise TypeError(f"{path}: unsupported element type {type(elem).__name__}")
            else:
                raise TypeError(f"{path}: unsupported field type {type(slot).__name__}")

    # -- packing ---------------------------------------------------------------------------
    def pack(self, values: Sequence[Any]) -> bytes:
        """The CDR bytes of the message whose numeric slots are ``values`` (:attr:`fields`)."""
        if len(values) != self._n_values:
            raise ValueError(
                f"{self.msg_type.__name__}: {len(values)} values for {self._n_values} fields"
            )
        out = [self._head]
        for seg, a, b in self._segs:
            out.append(seg if seg.__class__ is bytes else seg.pack(*values[a:b]))
        out.append(self._tail)
        return b"".join(out)

    def values_of(self, msg: Any) -> list[Any]:
        """The slot values of a message object (what :meth:`pack` takes)."""
        out = []
        for path in self.fields:
            v: Any = msg
            for part in path.split("."):
                if part.endswith("]"):
                    name, idx = part[:-1].split("[")
                    v = getattr(v, name)[int(idx)]
                else:
                    v = getattr(v, part)
            out.append(v.item() if hasattr(v, "item") else v)
        return out

    def same(self, a: bytes, b: bytes) -> bool:
        """Two serialisations of this layout are equal but for the alignment gaps (the
        serialiser of the rmw leaves them unset: their content is arbitrary)."""
        if len(a) != len(b) or a[:4] != b[:4]:
            return False
        prev = 4
        for lo, hi in self._padding:
            if a[prev : 4 + lo] != b[prev : 4 + lo]:
                return False
            prev = 4 + hi
        return a[prev:] == b[prev:]

    def check(self, msg: Any) -> bool:
        """True when :meth:`pack` of ``msg``'s values gives rclpy's serialisation of it (but
        for the content of alignment gaps, :meth:`same`)."""
        from rclpy.serialization import serialize_message

        return self.same(self.pack(self.values_of(msg)), serialize_message(msg))

    def _self_check(self, template: Any) -> tuple[bool, str]:
        """Fill a copy of ``template`` with distinct values, compare with rclpy; adopt rclpy's
        encapsulation header and trailing padding when only those differ."""
        from rclpy.serialization import serialize_message

        msg = copy.deepcopy(template)
        values = []
        for i, typ in enumerate(self._types):
            if typ == "boolean":
                v: Any = i % 2 == 1
            elif typ in ("double", "float"):
                v = (i + 1) * (0.5 if typ == "float" else math.pi * 1e-3)
            else:
                v = (i * 37 + 11) % (100 if typ in ("int8", "uint8", "octet", "char") else 30000)
            values.append(v)
        try:
            _set_values(msg, self.fields, values)
            ref = serialize_message(msg)
        except Exception as exc:  # a type the walk mis-read: do not use the writer
            return False, f"reference serialisation failed: {exc}"
        values = self.values_of(msg)  # as the message holds them (float32 rounding)
        try:
            body = self.pack(values)[4:]
        except struct.error as exc:
            return False, f"pack failed: {exc}"
        head, rest = ref[:4], ref[4:]
        tail = rest[len(body) :]
        if len(tail) > 3:
            return False, "rclpy's serialisation is longer than the writer's layout"
        if tail:  # the serialiser pads to a multiple of 4: count it as a gap
            self._padding.append((len(body), len(body) + len(tail)))
        self._head, self._tail = head, b"\x00" * len(tail)
        if not self.same(self.pack(values), ref):
            return False, "the writer's bytes differ from rclpy's serialisation"
        return True, ""


def _set_values(msg: Any, fields: list[str], values: list[Any]) -> None:
    for path, v in zip(fields, values, strict=True):
        parts = path.split(".")
        obj = msg
        for part in parts[:-1]:
            if part.endswith("]"):
                name, idx = part[:-1].split("[")
                obj = getattr(obj, name)[int(idx)]
            else:
                obj = getattr(obj, part)
        last = parts[-1]
        if last.endswith("]"):
            name, idx = last[:-1].split("[")
            seq = getattr(obj, name)
            seq[int(idx)] = v
        else:
            setattr(obj, last, v)


def checked_writer(template: Any, warn: Callable[[str], None]) -> CdrWriter | None:
    """A :class:`CdrWriter` for ``template`` when its self-check passes, else None after
    ``warn`` (the node then publishes message objects: slower, the same data).

    ``BALLOON_CDR_WRITERS=0`` in the environment: None without a word (every node publishes
    message objects; to rule the writers out, and what the system test compares against)."""
    if os.environ.get("BALLOON_CDR_WRITERS", "1") == "0":
        return None
    try:
        w = CdrWriter(template)
    except (TypeError, KeyError) as exc:
        warn(f"{type(template).__name__}: no direct CDR writer ({exc}); publishing messages")
        return None
    if not w.ok:
        warn(
            f"{type(template).__name__}: direct CDR writer refused ({w.reason}); publishing "
            "messages"
        )
        return None
    return w


class WriterCache:
    """Checked writers of one message type, one per shape: ``make(*key)`` builds the template
    of shape ``key`` (its strings, a sequence length); each writer is built and self-checked
    on first use. ``get(key)`` -> the writer, or None (publish message objects)."""

    LIMIT = 64  # shapes kept (a status reason carries numbers: bounded, then rebuilt)

    def __init__(self, make: Callable[..., Any], warn: Callable[[str], None]) -> None:
        self._make, self._warn = make, warn
        self._w: dict[tuple, CdrWriter | None] = {}

    def get(self, key: tuple) -> CdrWriter | None:
        try:
            return self._w[key]
        except KeyError:
            if len(self._w) >= self.LIMIT:
                self._w.clear()
            w = self._w[key] = checked_writer(self._make(*key), self._warn)
            return w
