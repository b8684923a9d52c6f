#!/usr/bin/env python3
"""Independent ROS 2 CDR peer for subtrack's encoders and decoders, built on `rosbags`.

Modes:
  cdr IN.json OUT.json   For each message spec in IN.json ({"type", "msg", "cdr"}), build
                         the message with rosbags, serialise it (-> "cdr" in OUT.json), and
                         deserialise the Rust bytes, comparing every field with "msg"
                         (-> "decoded_equal", "mismatch").
  read-mcap FILE.mcap    Read a ROS 2 MCAP written by subtrack with rosbags' reader (it
                         parses the ros2msg schemas) and print one JSON line per message:
                         topic, type, log time and a digest of its fields.
  summary FILE.mcap      Read any MCAP with the `mcap` package's reader (CRCs checked) and
                         print {"topics": {topic: {schema, schema_encoding,
                         message_encoding, count}}, "json_ok": bool}.
"""
import hashlib
import json
import sys

import numpy as np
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


def typestore():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(EVENT_PACKET, "event_camera_msgs/msg/EventPacket"))
    return ts


def build(ts, typ, spec):
    """A rosbags message of type `typ` from a plain JSON value (hex strings for uint8[])."""
    cls = ts.types[typ]
    fields = ts.fielddefs[typ][1]
    kwargs = {}
    for name, desc in fields:
        v = spec[name]
        kind = desc[0]
        if kind == 2:  # nested message
            kwargs[name] = build(ts, desc[1], v)
        elif kind in (3, 4):  # array / sequence: desc = (kind, ((inner kind, inner), n))
            ikind, idesc = desc[1][0]
            if ikind == 2:
                kwargs[name] = [build(ts, idesc, x) for x in v]
            elif idesc[0] == "uint8":
                kwargs[name] = np.frombuffer(bytes.fromhex(v), dtype=np.uint8)
            else:
                kwargs[name] = np.array(v, dtype=np.float64)
        else:
            kwargs[name] = v
    return cls(**kwargs)


def plain(ts, typ, msg):
    """The message as plain JSON (the inverse of `build`)."""
    out = {}
    for name, desc in ts.fielddefs[typ][1]:
        v = getattr(msg, name)
        kind = desc[0]
        if kind == 2:
            out[name] = plain(ts, desc[1], v)
        elif kind in (3, 4):
            ikind, idesc = desc[1][0]
            if ikind == 2:
                out[name] = [plain(ts, idesc, x) for x in v]
            elif idesc[0] == "uint8":
                out[name] = bytes(np.asarray(v, dtype=np.uint8)).hex()
            else:
                out[name] = [float(x) for x in v]
        elif isinstance(v, (np.integer,)):
            out[name] = int(v)
        elif isinstance(v, (np.floating, float)):
            out[name] = float(v)
        else:
            out[name] = v
    return out


def cdr_mode(inp, outp):
    ts = typestore()
    specs = json.load(open(inp))
    results = []
    for s in specs:
        typ = s["type"]
        ours = build(ts, typ, s["msg"])
        raw = bytes(ts.serialize_cdr(ours, typ))
        theirs = ts.deserialize_cdr(bytes.fromhex(s["cdr"]), typ)
        got = plain(ts, typ, theirs)
        results.append(
            {
                "type": typ,
                "cdr": raw.hex(),
                "decoded_equal": got == s["msg"],
                "mismatch": None if got == s["msg"] else {"expected": s["msg"], "decoded": got},
            }
        )
    json.dump(results, open(outp, "w"), indent=1)


def digest(ts, typ, msg):
    p = plain(ts, typ, msg)
    return hashlib.sha256(json.dumps(p, sort_keys=True).encode()).hexdigest()[:16], p


def read_mcap_mode(path):
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    with AnyReader([Path(path)], default_typestore=typestore()) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            d, p = digest(reader.typestore, conn.msgtype, msg)
            line = {"topic": conn.topic, "type": conn.msgtype, "log_time": t, "digest": d}
            h = p.get("header")
            if h:
                line["stamp"] = [h["stamp"]["sec"], h["stamp"]["nanosec"]]
                line["frame_id"] = h["frame_id"]
            if conn.msgtype == "sensor_msgs/msg/PointCloud2":
                line["points"] = p["width"] * p["height"]
                line["fields"] = [f["name"] for f in p["fields"]]
            if conn.msgtype == "event_camera_msgs/msg/EventPacket":
                line["bytes"] = len(p["events"]) // 2
                line["encoding"] = p["encoding"]
            if conn.msgtype == "nav_msgs/msg/Odometry":
                line["position"] = [p["pose"]["pose"]["position"][k] for k in "xyz"]
            print(json.dumps(line))


def summary_mode(path):
    from mcap.reader import make_reader

    topics = {}
    json_ok = True
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            t = topics.setdefault(
                channel.topic,
                {
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                    "count": 0,
                },
            )
            t["count"] += 1
            if channel.message_encoding == "json":
                try:
                    json.loads(message.data)
                except ValueError:
                    json_ok = False
            if schema and schema.encoding == "jsonschema":
                json.loads(schema.data)
    print(json.dumps({"topics": topics, "json_ok": json_ok}))


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "cdr":
        cdr_mode(sys.argv[2], sys.argv[3])
    elif mode == "read-mcap":
        read_mcap_mode(sys.argv[2])
    elif mode == "summary":
        summary_mode(sys.argv[2])
    else:
        sys.exit(f"unknown mode {mode}")
