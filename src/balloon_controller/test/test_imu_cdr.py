"""The controller's fixed-layout reader of sensor_msgs/Imu CDR against rclpy's serialisation."""

from __future__ import annotations

import struct

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu

from balloon_controller.controller_node import imu_gyro_fields, imu_gyro_from_cdr


def _msg(rng, frame_id: str) -> Imu:
    m = Imu()
    m.header.frame_id = frame_id
    m.header.stamp.sec = int(rng.integers(0, 2**31))
    m.header.stamp.nanosec = int(rng.integers(0, 10**9))
    m.orientation.w = 1.0
    m.orientation_covariance = [float(v) for v in rng.normal(size=9)]
    w = rng.normal(size=3)
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, w)
    m.angular_velocity_covariance = [float(v) for v in rng.normal(size=9)]
    m.linear_acceleration.z = 9.7
    m.linear_acceleration_covariance = [float(v) for v in rng.normal(size=9)]
    return m


def _expected(m: Imu):
    w = m.angular_velocity
    cov = tuple(float(v) for v in m.angular_velocity_covariance)
    expected = m.header.stamp.sec, m.header.stamp.nanosec, (w.x, w.y, w.z), cov
    assert imu_gyro_fields(m) == expected  # the node's general path reads the same fields
    return expected


@pytest.mark.parametrize("n", range(12))
def test_reader_equals_rclpy_for_every_frame_id_length(n):
    """Every padding case of the frame_id string (alignment of the float64 fields)."""
    m = _msg(np.random.default_rng(n), "p" * n)
    assert imu_gyro_from_cdr(serialize_message(m)) == _expected(m)


def test_big_endian_and_other_encapsulations():
    m = _msg(np.random.default_rng(99), "payload")
    le = serialize_message(m)
    assert le[:2] == b"\x00\x01"  # rmw_fastrtps: plain CDR, little endian
    # the same message in big-endian CDR, field by field
    fid = b"payload\x00"
    body = struct.pack(">iII", m.header.stamp.sec, m.header.stamp.nanosec, len(fid)) + fid
    body += b"\x00" * ((-len(body)) % 8)
    o = m.orientation
    floats = [o.x, o.y, o.z, o.w, *m.orientation_covariance]
    w = m.angular_velocity
    floats += [w.x, w.y, w.z, *m.angular_velocity_covariance]
    a = m.linear_acceleration
    floats += [a.x, a.y, a.z, *m.linear_acceleration_covariance]
    be = b"\x00\x00\x00\x00" + body + struct.pack(">37d", *floats)
    assert imu_gyro_from_cdr(be) == _expected(m)
    # XCDR2 (0x0007) or anything else: not read (the node deserialises such messages)
    assert imu_gyro_from_cdr(b"\x00\x07" + le[2:]) is None
