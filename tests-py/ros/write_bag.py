#!/usr/bin/env python3
"""Writes a ROS 2 MCAP bag with `rosbags` (not subtrack's writer) holding the three
topics subtrack replays, for the `subtrack replay` interop test.

The scene: the robot stands still at the odometry origin; a person 3 m ahead and 0.2 m
to the left wears a vest with two retro-reflective bands (0.36 m wide, 10 cm tall, at
1.10-1.20 m and 1.35-1.45 m). An OS0-128 at 512 columns (ouster-ros layout, point_step
48) scans at 10 Hz; an IMX636 event camera sees the bands pulse (EVT 3.0, encoded here
independently of subtrack) each time the beams sweep over them.

The rig matches subtrack's default: LiDAR 0.55 m up on the base, axes forward; camera
8 cm below the LiDAR, fx = fy = 823, cx = 640, cy = 360, 1280x720.

Usage: write_bag.py OUT_DIR   (writes OUT_DIR/OUT_DIR-name_0.mcap and prints a JSON line
with the ground truth: the bands' centroid in the world frame and the message counts)
"""
import json
import math
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

EVENT_PACKET = """std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
"""

LIDAR_MOUNT = (0.0, 0.0, 0.55)
CAM_IN_LIDAR = (0.0, 0.0, -0.08)
FX, CX, CY, W, H = 823.0, 640.0, 360.0, 1280, 720
PERSON = (3.0, 0.2)  # world, the panel's centre
BANDS = [(1.10, 1.20), (1.35, 1.45)]
BAND_W = 0.36
T0_NS = 1_800_000_000 * 10**9
SCANS = 12
PERIOD_NS = 100_000_000
ROWS, COLS = 128, 512


def lidar_point(x, y, z):
    return (x - LIDAR_MOUNT[0], y - LIDAR_MOUNT[1], z - LIDAR_MOUNT[2])


def scan(ts, k):
    """One organised scan: the panel plane x = PERSON[0] (lidar frame) and nothing else."""
    dtype = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "t", "reflectivity", "ring", "ambient", "range"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<u2", "<u2", "<u4"],
            "offsets": [0, 4, 8, 16, 20, 24, 26, 28, 32],
            "itemsize": 48,
        }
    )
    pts = np.zeros((ROWS, COLS), dtype=dtype)
    px = PERSON[0] - LIDAR_MOUNT[0]
    for r in range(ROWS):
        el = math.radians(45.0 - 90.0 * (r + 0.5) / ROWS)
        for c in range(COLS):
            az = math.pi - 2 * math.pi * (c + 0.5) / COLS
            d = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
            if d[0] <= 0:
                continue
            s = px / d[0]
            y, z = s * d[1], s * d[2] + LIDAR_MOUNT[2]
            if abs(y - PERSON[1]) > 0.21 or not (0.85 <= z <= 1.65):
                continue
            band = abs(y - PERSON[1]) <= BAND_W / 2 and any(lo <= z <= hi for lo, hi in BANDS)
            mm = round(s * 1000)
            rm = mm / 1000.0
            pts[r, c] = (rm * d[0], rm * d[1], rm * d[2], 3000.0 if band else 200.0,
                         int((c + 0.5) / COLS * PERIOD_NS), 250 if band else 25, r, 20, mm)
    cls = ts.types["sensor_msgs/msg/PointCloud2"]
    field = ts.types["sensor_msgs/msg/PointField"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    t = T0_NS + k * PERIOD_NS
    fields = [field(name=n, offset=o, datatype=dt, count=1) for n, o, dt in [
        ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6),
        ("reflectivity", 24, 4), ("ring", 26, 4), ("ambient", 28, 4), ("range", 32, 6)]]
    return t, cls(
        header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="os_lidar"),
        height=ROWS, width=COLS, fields=fields, is_bigendian=False, point_step=48,
        row_step=48 * COLS, data=pts.tobytes() and np.frombuffer(pts.tobytes(), dtype=np.uint8),
        is_dense=False,
    )


def band_pixels():
    """Pixels of the bands and the sweep fraction at which each is lit."""
    out = []
    for lo, hi in BANDS:
        for i in range(0, 181):
            yw = PERSON[1] - BAND_W / 2 + BAND_W * i / 180
            for j in range(0, 51):
                zw = lo + (hi - lo) * j / 50
                xl, yl, zl = lidar_point(PERSON[0], yw, zw)
                xc, yc, zc = xl - CAM_IN_LIDAR[0], yl - CAM_IN_LIDAR[1], zl - CAM_IN_LIDAR[2]
                u, v = CX - FX * yc / xc, CY - FX * zc / xc
                az = math.atan2(yl, xl)
                frac = ((math.pi - az) / (2 * math.pi)) % 1.0
                out.append((int(u), int(v), frac))
    seen, uniq = set(), []
    for u, v, f in out:
        if (u, v) not in seen:
            seen.add((u, v))
            uniq.append((u, v, f))
    return uniq


class Evt3:
    """A minimal EVT 3.0 writer: TIME_HIGH/TIME_LOW, ADDR_Y, ADDR_X words."""

    def __init__(self):
        self.high = None
        self.t = None
        self.y = None

    def event(self, out, t, x, y, p):
        if self.high != t >> 12:
            self.high = t >> 12
            out += (0x8000 | (self.high & 0xFFF)).to_bytes(2, "little")
            self.t = None
        if self.t != t:
            self.t = t
            out += (0x6000 | (t & 0xFFF)).to_bytes(2, "little")
        if self.y != y:
            self.y = y
            out += (0x0000 | y).to_bytes(2, "little")
        out += (0x2000 | (p << 11) | x).to_bytes(2, "little")


def main(out_dir):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(EVENT_PACKET, "event_camera_msgs/msg/EventPacket"))
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    stamp = lambda t: Time(sec=t // 10**9, nanosec=t % 10**9)
    msgs = []
    for k in range(SCANS):
        t, cloud = scan(ts, k)
        msgs.append((t + PERIOD_NS, "/ouster/points", "sensor_msgs/msg/PointCloud2", cloud))
    # Events: camera clock in us, starting at 0 at T0.
    events = []
    for k in range(SCANS):
        for u, v, f in band_pixels():
            t = k * 100_000 + int(round(f * 100_000))
            events.append((t, v, u, 1))
            events.append((t + 300, v, u, 0))
    events.sort()
    Pkt = ts.types["event_camera_msgs/msg/EventPacket"]
    enc = Evt3()
    seq = 0
    for p0 in range(0, SCANS * 100_000, 10_000):
        chunk = [e for e in events if p0 <= e[0] < p0 + 10_000]
        if not chunk:
            continue
        buf = bytearray()
        for t, y, x, p in chunk:
            enc.event(buf, t, x, y, p)
        first_ns = T0_NS + chunk[0][0] * 1000
        msgs.append((T0_NS + (p0 + 10_000) * 1000, "/event_camera/events", "event_camera_msgs/msg/EventPacket",
                     Pkt(header=Header(stamp=stamp(first_ns), frame_id="event_camera"), height=H, width=W,
                         seq=seq, time_base=0, encoding="evt3", is_bigendian=False,
                         events=np.frombuffer(bytes(buf), dtype=np.uint8))))
        seq += 1
    Odom = ts.types["nav_msgs/msg/Odometry"]
    g = ts.types
    for i in range(0, SCANS * 5 + 1):
        t = T0_NS + i * 20_000_000
        pose = g["geometry_msgs/msg/PoseWithCovariance"](
            pose=g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                             orientation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36))
        twist = g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                               angular=g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        msgs.append((t, "/odom", "nav_msgs/msg/Odometry",
                     Odom(header=Header(stamp=stamp(t), frame_id="odom"), child_frame_id="base_link", pose=pose, twist=twist)))
    # An unrelated topic the replay must ignore.
    Str = ts.types["std_msgs/msg/String"]
    msgs.append((T0_NS + 1, "/rosout_text", "std_msgs/msg/String", Str(data="hello")))
    msgs.sort(key=lambda m: (m[0], m[1]))
    out = Path(out_dir)
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for t, topic, typ, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t, ts.serialize_cdr(msg, typ))
    zc = sum((lo + hi) / 2 for lo, hi in BANDS) / len(BANDS)
    counts = {}
    for _, topic, _, _ in msgs:
        counts[topic] = counts.get(topic, 0) + 1
    print(json.dumps({"bands_world": [PERSON[0], PERSON[1], zc], "scans": SCANS, "counts": counts,
                      "mcap": [str(p) for p in sorted(out.glob("*.mcap"))]}))


if __name__ == "__main__":
    main(sys.argv[1])
