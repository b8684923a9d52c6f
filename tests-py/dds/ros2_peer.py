"""An independent ROS 2 peer over DDS: Eclipse Cyclone DDS (its Python binding).

The message types are declared here from the upstream ROS 2 definitions
(sensor_msgs/PointCloud2, event_camera_msgs/EventPacket, nav_msgs/Odometry,
geometry_msgs/Twist) under the DDS names every ROS 2 middleware uses
(`pkg::msg::dds_::T_`, topics `rt/...`), final extensibility, XCDR1 -- the way
rmw_cyclonedds_cpp sends them.

  publish   --count N --period-ms P : waits for a matched reader on each topic, then
            publishes N PointCloud2, EventPacket and Odometry messages (sensor-data QoS:
            best effort, volatile, keep last 5). Prints one JSON line per message sent:
            topic, index, the serialised bytes (hex) and the fields.
  subscribe --seconds S --expect N  : reads /cmd_vel (Twist, reliable, keep last 10) and
            /subtrack/odom (Odometry, best effort) until N of each came or S seconds
            passed; prints one JSON line per message received (bytes and fields).
            With --topics, only those of the two (tests/run_cmd_vel.rs: /cmd_vel).

Used by ros2-dds/tests/cyclone.rs, tests/sensors_listen.rs and tests/run_cmd_vel.rs.
"""

import argparse
import json
import struct
import sys
import time
from dataclasses import dataclass

import cyclonedds.idl.annotations as annotate
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.internal import InvalidSample
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
@annotate.final
class PointField(IdlStruct, typename="sensor_msgs::msg::dds_::PointField_"):
    name: str
    offset: uint32
    datatype: uint8
    count: uint32


@dataclass
@annotate.final
class PointCloud2(IdlStruct, typename="sensor_msgs::msg::dds_::PointCloud2_"):
    header: Header
    height: uint32
    width: uint32
    fields: sequence[PointField]
    is_bigendian: bool
    point_step: uint32
    row_step: uint32
    data: sequence[uint8]
    is_dense: bool


@dataclass
@annotate.final
class EventPacket(IdlStruct, typename="event_camera_msgs::msg::dds_::EventPacket_"):
    header: Header
    height: uint32
    width: uint32
    seq: uint64
    time_base: uint64
    encoding: str
    is_bigendian: bool
    events: sequence[uint8]


@dataclass
@annotate.final
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
@annotate.final
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
@annotate.final
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
@annotate.final
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
@annotate.final
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
@annotate.final
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
@annotate.final
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
@annotate.final
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


# ROS 2's sensor-data profile and default profile (rmw_qos_profile_sensor_data /
# rmw_qos_profile_default), XCDR1 like rmw_cyclonedds.
XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)
SENSOR_QOS = Qos(
    Policy.Reliability.BestEffort,
    Policy.Durability.Volatile,
    Policy.History.KeepLast(5),
    XCDR1,
)
RELIABLE_QOS = Qos(
    Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
    Policy.Durability.Volatile,
    Policy.History.KeepLast(10),
    XCDR1,
)

# ouster-ros's point layout (ouster_ros::Point), point_step 48.
OUSTER_FIELDS = [
    ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6),
    ("reflectivity", 24, 4), ("ring", 26, 4), ("ambient", 28, 4), ("range", 32, 6),
]


def stamp(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def pseudo_bytes(n, seed):
    """Deterministic bytes that are not all alike (a small LCG)."""
    out = bytearray(n)
    x = (seed * 2654435761 + 12345) & 0xFFFFFFFF
    for i in range(n):
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF
        out[i] = (x >> 16) & 0xFF
    return bytes(out)


def cloud(i, rows, cols):
    step = 48
    return PointCloud2(
        header=Header(stamp(1_700_000_000_000_000_000 + i * 100_000_000), "os_sensor"),
        height=rows, width=cols,
        fields=[PointField(n, o, d, 1) for n, o, d in OUSTER_FIELDS],
        is_bigendian=False, point_step=step, row_step=step * cols,
        data=list(pseudo_bytes(rows * cols * step, i)), is_dense=True)


def evt3(i, n):
    """n valid EVT 3.0 events (TIME_HIGH, then TIME_LOW, ADDR_Y, ADDR_X per event) on
    the 1280x720 sensor, as little-endian 16-bit words."""
    words = [(0x8 << 12) | (i & 0xFFF)]
    for k in range(n):
        y, x, pol = (i * 7 + k * 13) % 720, (i * 31 + k * 101) % 1280, k & 1
        words += [(0x6 << 12) | ((k * 3) & 0xFFF), y, (0x2 << 12) | (pol << 11) | x]
    return struct.pack("<%dH" % len(words), *words)


def events(i):
    return EventPacket(
        header=Header(stamp(1_700_000_000_000_000_000 + i * 4_000_000), "event_cam"),
        height=720, width=1280, seq=i, time_base=0, encoding="evt3",
        is_bigendian=False, events=list(evt3(i, 300 + 7 * i)))


def odometry(i):
    cov = [float(k) * 0.01 for k in range(36)]
    return Odometry(
        header=Header(stamp(1_700_000_000_000_000_000 + i * 20_000_000), "odom"),
        child_frame_id="base_link",
        pose=PoseWithCovariance(
            Pose(Point(0.1 * i, -0.05 * i, 0.0), Quaternion(0.0, 0.0, 0.0998334, 0.9950042)),
            cov),
        twist=TwistWithCovariance(Twist(Vector3(0.5, 0.0, 0.0), Vector3(0.0, 0.0, 0.2)), cov))


def bits(values):
    """Floats as their IEEE-754 bit patterns (exact through JSON)."""
    return [struct.unpack("<Q", struct.pack("<d", v))[0] for v in values]


def header_fields(h):
    return {"stamp_ns": h.stamp.sec * 1_000_000_000 + h.stamp.nanosec, "frame_id": h.frame_id}


def fields_of(msg):
    if isinstance(msg, PointCloud2):
        return {**header_fields(msg.header), "height": msg.height, "width": msg.width,
                "point_step": msg.point_step, "row_step": msg.row_step,
                "fields": [f.name for f in msg.fields], "data_len": len(msg.data)}
    if isinstance(msg, EventPacket):
        return {**header_fields(msg.header), "height": msg.height, "width": msg.width,
                "seq": msg.seq, "encoding": msg.encoding, "events_len": len(msg.events)}
    if isinstance(msg, Odometry):
        p = msg.pose.pose
        return {**header_fields(msg.header), "child_frame_id": msg.child_frame_id,
                "position": bits([p.position.x, p.position.y, p.position.z]),
                "orientation": bits([p.orientation.x, p.orientation.y, p.orientation.z,
                                     p.orientation.w]),
                "linear": bits([msg.twist.twist.linear.x, msg.twist.twist.linear.y,
                                msg.twist.twist.linear.z]),
                "angular": bits([msg.twist.twist.angular.x, msg.twist.twist.angular.y,
                                 msg.twist.twist.angular.z])}
    if isinstance(msg, Twist):
        return {"linear": bits([msg.linear.x, msg.linear.y, msg.linear.z]),
                "angular": bits([msg.angular.x, msg.angular.y, msg.angular.z])}
    raise TypeError(type(msg))


def emit(topic, index, msg, raw=None):
    data = raw if raw is not None else msg.serialize()
    print(json.dumps({"topic": topic, "index": index, "cdr": data.hex(), "fields": fields_of(msg)}),
          flush=True)


def wait_matched(writers, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if all(len(w.get_matched_subscriptions()) > 0 for w in writers.values()):
            return True
        time.sleep(0.05)
    missing = [t for t, w in writers.items() if not w.get_matched_subscriptions()]
    print(f"ros2_peer: no reader matched on {missing}", file=sys.stderr, flush=True)
    return False


def publish(args):
    dp = DomainParticipant(args.domain)
    makers = {
        "/ouster/points": (PointCloud2, lambda i: cloud(i, args.rows, args.cols)),
        "/event_camera/events": (EventPacket, events),
        "/odom": (Odometry, odometry),
    }
    if args.topics:
        makers = {t: m for t, m in makers.items() if t in args.topics.split(",")}
    writers = {t: DataWriter(dp, Topic(dp, "rt" + t, ty), qos=SENSOR_QOS)
               for t, (ty, _) in makers.items()}
    if args.wait_match:
        if not wait_matched(writers, 20.0):
            return 2
        # The reader's side of the match (it learning of our writers) may lag ours.
        time.sleep(0.5)
    for i in range(args.count):
        for t, (_, make) in makers.items():
            msg = make(i)
            writers[t].write(msg)
            emit(t, i, msg)
        time.sleep(args.period_ms / 1000.0)
    # Best effort has no acknowledgements: linger so the last samples leave the socket.
    time.sleep(args.linger_ms / 1000.0)
    return 0


def subscribe(args):
    dp = DomainParticipant(args.domain)
    readers = {
        "/cmd_vel": DataReader(dp, Topic(dp, "rt/cmd_vel", Twist), qos=RELIABLE_QOS),
        "/subtrack/odom": DataReader(dp, Topic(dp, "rt/subtrack/odom", Odometry), qos=SENSOR_QOS),
    }
    if args.topics:
        readers = {t: r for t, r in readers.items() if t in args.topics.split(",")}
    print(json.dumps({"ready": True}), flush=True)
    got = {t: 0 for t in readers}
    end = time.monotonic() + args.seconds
    while time.monotonic() < end and min(got.values()) < args.expect:
        for t, r in readers.items():
            for s in r.take(N=16):
                if isinstance(s, InvalidSample):
                    continue  # a writer went away (dispose/unregister): no data
                emit(t, got[t], s, raw=s.serialize())
                got[t] += 1
        time.sleep(0.005)
    return 0 if min(got.values()) >= args.expect else 3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["publish", "subscribe"])
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--period-ms", type=float, default=20.0)
    ap.add_argument("--linger-ms", type=float, default=500.0)
    ap.add_argument("--rows", type=int, default=32)
    ap.add_argument("--cols", type=int, default=256)
    ap.add_argument("--topics", default="", help="comma-separated subset of the ROS topics")
    ap.add_argument("--no-wait-match", dest="wait_match", action="store_false")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--expect", type=int, default=5)
    args = ap.parse_args()
    return publish(args) if args.mode == "publish" else subscribe(args)


if __name__ == "__main__":
    sys.exit(main())
