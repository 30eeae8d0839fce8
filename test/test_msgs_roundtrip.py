"""Every interface of the graph round-trips through CDR, and our .msg files (registered in a
rosbags typestore, as the recorder and the analysis do) decode rclpy's CDR to the same values
and encode CDR that rclpy decodes back to the same message (the bytes themselves may differ in
the alignment padding, which rclpy leaves uninitialised)."""

import importlib

import numpy as np
import pytest
import rclpy.serialization as rclpy_serialization
from conftest import ROOT
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from balloon_common.topics import ALL_TOPICS

MSG_DIR = ROOT / "src" / "balloon_msgs" / "msg"
# every .msg file (Progress is not in ALL_TOPICS: the recorder does not record it)
CUSTOM = sorted(f"balloon_msgs/msg/{p.stem}" for p in MSG_DIR.glob("*.msg"))
assert {t for t in ALL_TOPICS.values() if t.startswith("balloon_msgs/")} <= set(CUSTOM)


def _msg_class(msgtype):
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _fill(msg, rng):
    """Set every field of a ROS message to a non-default, reproducible value."""
    for field, typ in msg.get_fields_and_field_types().items():
        cur = getattr(msg, field)
        if typ in ("double", "float"):
            setattr(msg, field, float(rng.normal()))
        elif typ.startswith(("uint", "int")) and "[" not in typ and "sequence" not in typ:
            setattr(msg, field, int(rng.integers(1, 100)))
        elif typ == "boolean":
            setattr(msg, field, True)
        elif typ == "string":
            setattr(msg, field, f"text-{rng.integers(1000)}")
        elif typ.startswith("double[") or typ.startswith("float["):
            setattr(msg, field, rng.normal(size=len(cur)))
        elif typ.startswith(("int64[", "int32[")):
            setattr(msg, field, rng.integers(-50, 50, size=len(cur)))
        elif typ.startswith("boolean["):
            setattr(msg, field, [True] * len(cur))
        elif typ == "sequence<uint32>":
            setattr(msg, field, [1, 2, 3, 4])
        elif typ == "sequence<double>":
            setattr(msg, field, rng.normal(size=4).tolist())
        elif typ == "sequence<string>":
            setattr(msg, field, ["a", "bb", "ccc", "dddd"])
        elif hasattr(cur, "get_fields_and_field_types"):
            _fill(cur, rng)
        else:
            raise AssertionError(f"{type(msg).__name__}.{field}: unhandled type {typ}")
    return msg


def _equal(a, b):
    for field in a.get_fields_and_field_types():
        x, y = getattr(a, field), getattr(b, field)
        if hasattr(x, "get_fields_and_field_types"):
            _equal(x, y)
        else:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)


@pytest.mark.parametrize("msgtype", CUSTOM)
def test_roundtrip_and_rosbags_agrees(msgtype):
    cls = _msg_class(msgtype)
    msg = _fill(cls(), np.random.default_rng(7))
    raw = rclpy_serialization.serialize_message(msg)
    back = rclpy_serialization.deserialize_message(raw, cls)
    _equal(msg, back)

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in MSG_DIR.glob("*.msg"):
        types.update(get_types_from_msg(path.read_text(), f"balloon_msgs/msg/{path.stem}"))
    store.register(types)
    decoded = store.deserialize_cdr(bytes(raw), msgtype)
    again = store.serialize_cdr(decoded, msgtype).tobytes()
    assert len(again) == len(raw)
    _equal(msg, rclpy_serialization.deserialize_message(again, cls))
    assert decoded.header.frame_id == msg.header.frame_id
    assert decoded.seq == msg.seq
