"""balloon_common.cdr: the direct CDR writers give rclpy's serialisation, field for field."""

from array import array

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, MagneticField

import balloon_msgs.msg as msgs
from balloon_common.cdr import CdrWriter, checked_writer, header_stamp_ns


def _templates():
    """Every message type the nodes publish through a writer, in the shapes they use."""
    ps = msgs.PlantState()
    ps.header.frame_id = "world"
    st = msgs.SensorTruth()
    st.header.frame_id = "world"
    st.orientation_p = array("d", [0.0] * 20)
    st.omega_p = array("d", [0.0] * 15)
    st.specific_force_imu = array("d", [0.0] * 15)
    st.tether_to_payload = array("d", [0.0] * 10)
    act = msgs.ActuatorState()
    act.header.frame_id = "payload"
    dist = msgs.DisturbanceTruth()
    dist.header.frame_id = "world"
    imu = Imu()
    imu.header.frame_id = "imu_link"
    mag = MagneticField()
    mag.header.frame_id = "imu_link"
    sync = msgs.SensorSync()
    sync.node = "sensors"
    sync.topics = ["/sensors/star_tracker", "/sensors/encoder", "/sensors/imu", "/sensors/mag"]
    sync.published = [0, 0, 0, 0]
    cmd = msgs.ActuatorCommand()
    cmd.header.frame_id = "payload"
    est = msgs.EstimatorState()
    est.header.frame_id = "payload"
    est.names = ["theta_b", "theta_b_dot", "theta_p"]
    est.x = [0.0] * 3
    est.covariance = [0.0] * 9
    est.reason = "star tracker stale 1.2 s"
    status = msgs.ControllerStatus()
    status.reason, status.gains_id, status.late_inputs = "nominal", "abc123", ["imu"]
    return [ps, st, act, dist, imu, mag, sync, cmd, est, status, Clock()]


def _fill(w: CdrWriter, rng: np.random.Generator) -> list:
    """Random values for every slot of a writer, of each slot's type."""
    out = []
    for typ in w._types:
        if typ == "boolean":
            out.append(bool(rng.integers(2)))
        elif typ in ("double",):
            out.append(float(rng.normal() * 10.0 ** int(rng.integers(-9, 9))))
        elif typ == "float":
            out.append(float(np.float32(rng.normal())))
        elif typ in ("uint8", "octet", "char"):
            out.append(int(rng.integers(0, 256)))
        elif typ == "int32":
            out.append(int(rng.integers(-(2**31), 2**31)))
        elif typ == "uint32":
            out.append(int(rng.integers(0, 2**32)))
        elif typ == "int64":
            out.append(int(rng.integers(-(2**62), 2**62)))
        else:
            out.append(int(rng.integers(0, 100)))
    return out


@pytest.mark.parametrize("template", _templates(), ids=lambda m: type(m).__name__)
def test_writer_bytes_decode_to_the_message_rclpy_would_send(template):
    w = CdrWriter(template)
    assert w.ok, w.reason
    rng = np.random.default_rng(3)
    for _ in range(20):
        values = _fill(w, rng)
        data = w.pack(values)
        msg = deserialize_message(data, type(template))
        # the decoded message holds exactly the values packed, strings from the template
        assert w.values_of(msg) == values
        assert w.same(data, serialize_message(msg))  # equal but for alignment gaps
        assert w.check(msg)
        if hasattr(template, "header"):
            assert msg.header.frame_id == template.header.frame_id


def test_non_finite_values_go_through_unchanged():
    w = CdrWriter(msgs.PlantState())
    values = w.values_of(msgs.PlantState())
    i = w.fields.index("capsule_tilt")
    values[i] = float("nan")
    values[i + 1] = float("inf")
    msg = deserialize_message(w.pack(values), msgs.PlantState)
    assert np.isnan(msg.capsule_tilt) and msg.capsule_tilt_rate == float("inf")


def test_field_order_is_the_message_definition_order():
    w = CdrWriter(Imu())
    assert w.fields[:2] == ["header.stamp.sec", "header.stamp.nanosec"]
    assert w.fields[2:6] == [f"orientation.{c}" for c in "xyzw"]
    assert w.fields[-1] == "linear_acceleration_covariance[8]"
    assert len(w.fields) == 2 + 4 + 9 + 3 + 9 + 3 + 9


def test_a_layout_that_disagrees_with_rclpy_is_refused_with_a_warning(monkeypatch):
    """A wrong layout (here: uint32 seq written as uint64) never reaches a publisher: the
    self-check at construction refuses it and the node publishes message objects."""
    import balloon_common.cdr as cdr

    monkeypatch.setitem(cdr._BASIC, "uint32", ("Q", 8))
    said = []
    assert checked_writer(msgs.ActuatorState(), said.append) is None
    assert said and "refused" in said[0] and "ActuatorState" in said[0]
    monkeypatch.undo()
    assert checked_writer(msgs.ActuatorState(), said.append) is not None


def test_strings_and_sequence_lengths_are_the_templates():
    t = Clock(clock=Time(sec=3, nanosec=5))
    w = CdrWriter(t)
    assert w.fields == ["clock.sec", "clock.nanosec"]
    assert deserialize_message(w.pack((7, 9)), Clock).clock == Time(sec=7, nanosec=9)
    s = msgs.SensorSync()
    s.node, s.topics, s.published = "imu", ["/sensors/imu", "/sensors/mag"], [0, 0]
    ws = CdrWriter(s)
    assert ws.fields == [
        "header.stamp.sec",
        "header.stamp.nanosec",
        "seq",
        "published[0]",
        "published[1]",
    ]
    out = deserialize_message(ws.pack((1, 2, 3, 40, 50)), msgs.SensorSync)
    assert out.node == "imu" and list(out.topics) == ["/sensors/imu", "/sensors/mag"]
    assert list(out.published) == [40, 50] and out.seq == 3


def test_writers_can_be_switched_off_for_the_whole_graph(monkeypatch):
    said = []
    monkeypatch.setenv("BALLOON_CDR_WRITERS", "0")
    assert checked_writer(msgs.ActuatorState(), said.append) is None
    assert not said  # a choice, not a fault: no warning
    monkeypatch.setenv("BALLOON_CDR_WRITERS", "1")
    assert checked_writer(msgs.ActuatorState(), said.append) is not None


def test_writer_cache_builds_one_writer_per_shape_and_stays_bounded():
    from balloon_common.cdr import WriterCache

    made = []

    def make(reason):
        made.append(reason)
        s = msgs.ControllerStatus()
        s.reason = reason
        return s

    cache = WriterCache(make, print)
    w = cache.get(("nominal",))
    assert w is not None and cache.get(("nominal",)) is w and made == ["nominal"]
    out = deserialize_message(w.pack(w.values_of(msgs.ControllerStatus())), msgs.ControllerStatus)
    assert out.reason == "nominal"
    for i in range(WriterCache.LIMIT + 5):
        cache.get((f"stale {i} s",))
    assert len(cache._w) <= WriterCache.LIMIT


def test_header_stamp_ns_reads_the_leading_stamp_in_either_byte_order():
    """The stamp of a Header-first message and of a Clock, from rclpy's CDR (little endian), and
    from a big-endian encapsulation of the same fields."""
    m = msgs.ActuatorState()
    m.header.stamp = Time(sec=123, nanosec=456_789_000)
    assert header_stamp_ns(serialize_message(m)) == 123_456_789_000
    c = Clock(clock=Time(sec=-2, nanosec=5))
    assert header_stamp_ns(serialize_message(c)) == -2 * 1_000_000_000 + 5
    big = bytes([0, 0, 0, 0]) + (7).to_bytes(4, "big") + (9).to_bytes(4, "big")
    assert header_stamp_ns(big) == 7_000_000_009
