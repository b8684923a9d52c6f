"""Checks MCAP files the way rosbag2's reader and ROS 2 tools would take them, with
code nobody in subtrack wrote (the `mcap` reader, rosbags' type stores).

For each file: is it a ROS 2 bag (profile `ros2`)? If so, rosbag2's reader
preconditions: every channel's offered_qos_profiles parses as rosbag2 parses it, one serialization format for every topic (`cdr`: rosbag2 refuses "Topics
with different rwm serialization format"), every channel with a schema, schema encoding
`ros2msg`, a `pkg/msg/Type` name. Then every message is decoded with rosbags' Humble and
Jazzy type stores and serialised again, and must give the same bytes (a payload recorded
off DDS may carry the RTPS padding to 4 bytes after them, up to 3 zeros: counted as
`dds_padded`). Types neither store
has (event_camera_msgs) are registered from the bag's own definition and reported.

Usage: bag_check.py FILE.mcap...  prints one JSON object per file; exit 1 when a bag
breaks a rule or a message does not decode.
"""

import json
import re
import sys

from mcap.reader import make_reader
from ruamel.yaml import YAML
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TYPE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/msg/[A-Za-z][A-Za-z0-9_]*$")
STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}


def record_frames(out, ts, type_name, topic, data):
    """Collects the header frames of each topic and the edges of /tf and /tf_static."""
    try:
        msg = ts.deserialize_cdr(data, type_name)
    except Exception:  # noqa: BLE001 - reported by the decode check
        return
    if type_name == "tf2_msgs/msg/TFMessage":
        for t in msg.transforms:
            e = out["tf_edges"].setdefault(topic, [])
            edge = f"{t.header.frame_id}>{t.child_frame_id}"
            if edge not in e:
                e.append(edge)
    elif type_name == "sensor_msgs/msg/Image":
        # An image a viewer can draw: the data is exactly step * height, step covers width.
        bpp = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(msg.encoding)
        i = out["images"].setdefault(topic, {"sizes": [], "encodings": [], "lit_max": 0})
        if (msg.width, msg.height) not in [tuple(x) for x in i["sizes"]]:
            i["sizes"].append([msg.width, msg.height])
        if msg.encoding not in i["encodings"]:
            i["encodings"].append(msg.encoding)
        if bpp is None or msg.step < msg.width * bpp or len(msg.data) != msg.step * msg.height:
            out["errors"].append(f"{topic}: image {msg.width}x{msg.height} {msg.encoding} step {msg.step}, {len(msg.data)} bytes")
        else:
            lit = int((msg.data.reshape(msg.height, msg.step)[:, : msg.width * bpp].reshape(-1, bpp).max(axis=1) > 0).sum())
            i["lit_max"] = max(i["lit_max"], lit)
    elif type_name == "sensor_msgs/msg/CameraInfo":
        out["camera_info"][topic] = {"size": [msg.width, msg.height], "k": [float(v) for v in msg.k], "model": msg.distortion_model}
    elif type_name == "sensor_msgs/msg/PointCloud2":
        steps = out["point_steps"].setdefault(topic, [])
        if msg.point_step not in steps:
            steps.append(msg.point_step)
    if hasattr(msg, "header"):
        f = out["frames"].setdefault(topic, [])
        if msg.header.frame_id not in f:
            f.append(msg.header.frame_id)


def compare_definitions(out, topic, schema, stores):
    """The bag's own ros2msg text (which Foxglove and ros2 bag decode with) must define
    every type the stores know exactly as they do: same fields, same types, same order."""
    try:
        own = get_types_from_msg(schema.data.decode(), schema.name)
    except Exception as e:  # noqa: BLE001 - any failure is the finding
        out["errors"].append(f"{topic}: definition of {schema.name} does not parse: {e}")
        return
    for name, ts in stores.items():
        for t, (_consts, fields) in own.items():
            if t in ts.fielddefs and ts.fielddefs[t][1] != fields:
                out["errors"].append(f"{topic}: {t} differs from rosbags' {name} definition")


# The keys rosbag2_storage's qos.cpp decodes from each profile of offered_qos_profiles.
QOS_KEYS = {
    "history", "depth", "reliability", "durability", "deadline", "lifespan",
    "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions",
}
# rmw's enums (rmw/types.h): the integers rosbag2's MCAP reader takes (it decodes the
# string as bag version 2, where these policies are integers, not names).
QOS_RANGES = {"history": range(0, 4), "reliability": range(0, 5), "durability": range(0, 5),
              "liveliness": range(0, 5)}


def check_qos(out, topic, metadata):
    """The channel's offered_qos_profiles, as rosbag2's player would parse it."""
    text = metadata.get("offered_qos_profiles")
    if text is None:
        out["errors"].append(f"{topic}: no offered_qos_profiles (required by the ros2 profile)")
        return
    try:
        profiles = YAML(typ="safe").load(text)
    except Exception as e:  # noqa: BLE001 - any failure is the finding
        out["errors"].append(f"{topic}: offered_qos_profiles is not YAML: {e}")
        return
    if not isinstance(profiles, list) or not profiles:
        out["errors"].append(f"{topic}: offered_qos_profiles is not a list of profiles")
        return
    for p in profiles:
        if not isinstance(p, dict) or set(p) != QOS_KEYS:
            out["errors"].append(f"{topic}: QoS profile keys {sorted(p) if isinstance(p, dict) else p}")
            return
        for k, r in QOS_RANGES.items():
            if not isinstance(p[k], int) or isinstance(p[k], bool) or p[k] not in r:
                out["errors"].append(f"{topic}: QoS {k} = {p[k]!r} is not an rmw policy integer")
        for k in ("deadline", "lifespan", "liveliness_lease_duration"):
            d = p[k]
            if not isinstance(d, dict) or set(d) != {"sec", "nsec"} or not all(
                isinstance(v, int) and v >= 0 for v in d.values()
            ):
                out["errors"].append(f"{topic}: QoS {k} = {d!r} is not a duration")
        if not isinstance(p["depth"], int) or not isinstance(p["avoid_ros_namespace_conventions"], bool):
            out["errors"].append(f"{topic}: QoS depth or avoid_ros_namespace_conventions mistyped")
    out["qos"][topic] = {"reliability": profiles[0]["reliability"], "durability": profiles[0]["durability"]}


def check(path):
    out = {"file": path, "errors": [], "topics": {}, "registered": [], "frames": {}, "tf_edges": {}, "point_steps": {}, "qos": {}, "images": {}, "camera_info": {}}
    stores = {k: get_typestore(v) for k, v in STORES.items()}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        out["profile"] = header.profile
        out["bag"] = header.profile == "ros2"
        summary = reader.get_summary()
        channels = summary.channels.values()
        formats = sorted({c.message_encoding for c in channels})
        out["serialization_formats"] = formats
        if not out["bag"]:
            return out
        if formats != ["cdr"]:
            out["errors"].append(f"serialization formats {formats}, rosbag2 needs one: cdr")
        for c in channels:
            s = summary.schemas.get(c.schema_id)
            if s is None:
                out["errors"].append(f"{c.topic}: no schema (rosbag2 needs the topic type)")
                continue
            if s.encoding != "ros2msg" or not TYPE_NAME.match(s.name):
                out["errors"].append(f"{c.topic}: schema {s.name!r} encoding {s.encoding!r}")
            compare_definitions(out, c.topic, s, stores)
            check_qos(out, c.topic, c.metadata)
            for name, ts in stores.items():
                if s.name not in ts.fielddefs:
                    ts.register(get_types_from_msg(s.data.decode(), s.name))
                    if s.name not in out["registered"]:
                        out["registered"].append(s.name)
        f.seek(0)
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            t = out["topics"].setdefault(
                channel.topic, {"type": schema.name if schema else None, "count": 0}
            )
            t["count"] += 1
            if schema is None or channel.message_encoding != "cdr":
                continue
            record_frames(out, stores["jazzy"], schema.name, channel.topic, message.data)
            for name, ts in stores.items():
                try:
                    msg = ts.deserialize_cdr(message.data, schema.name)
                    again = ts.serialize_cdr(msg, schema.name)
                except Exception as e:  # noqa: BLE001 - any failure is the finding
                    err = f"{channel.topic} #{message.sequence} ({schema.name}, {name}): {e}"
                    if len(out["errors"]) < 20:
                        out["errors"].append(err)
                    continue
                again, data = bytes(again), bytes(message.data)
                # A payload recorded off DDS (`sensors listen`, `run`) keeps the RTPS
                # serialized payload's padding to a multiple of 4 bytes: up to 3 zero
                # bytes after the message, which a re-serialisation does not write.
                padded = (
                    len(data) % 4 == 0
                    and 0 < len(data) - len(again) <= 3
                    and data.startswith(again)
                    and not any(data[len(again):])
                )
                if padded:
                    out["dds_padded"] = out.get("dds_padded", 0) + 1
                elif again != data and len(out["errors"]) < 20:
                    out["errors"].append(
                        f"{channel.topic} #{message.sequence} ({schema.name}, {name}): "
                        "re-serialised bytes differ"
                    )
    return out


def main():
    bad = False
    for p in sys.argv[1:]:
        r = check(p)
        print(json.dumps(r))
        bad = bad or bool(r["errors"])
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
