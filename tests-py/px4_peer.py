#!/usr/bin/env python3
"""A pymavlink stand-in for a PX4 autopilot, and a checker of what the bridge sends.

It listens on UDP (loopback only), prints ``PORT <n>`` on its first line, then:
  * publishes HEARTBEAT (1 Hz, PX4, ground rover, PX4 custom mode) and ODOMETRY
    (``--odometry-hz``) from ``--pose`` given in subtrack's world frame (converted ENU->NED
    here, independently of the Rust code);
  * follows PX4's offboard rules: DO_SET_MODE to OFFBOARD is accepted only after setpoints
    have streamed for ~1 s at > 2 Hz (else TEMPORARILY_REJECTED), arming likewise; as in
    PX4's mavlink_receiver.cpp, only a SET_POSITION_TARGET_LOCAL_NED with a usable
    position, velocity or acceleration counts (yaw or yaw rate alone is dropped; in
    BODY_NED one ignored velocity component drops the whole velocity);
    ``--refuse-mode`` answers every mode change with that MAV_RESULT instead;
  * decodes everything the bridge sends and records message types, rates, field values
    and signature verdicts.
It stops when stdin closes or after ``--seconds``, and prints one JSON summary line.
All traffic stays on 127.0.0.1 and is bounded by ``--seconds``.
"""
import argparse
import json
import math
import os
import select
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

OFFBOARD = 6 << 16


def usable(m):
    """True when PX4 (mavlink_receiver.cpp, v1.14+) takes this setpoint as offboard input."""
    mask = m.type_mask
    if m.coordinate_frame == mav.MAV_FRAME_LOCAL_NED:
        return any(not (mask & bit) for bit in (1, 2, 4, 8, 16, 32, 64, 128, 256))
    if m.coordinate_frame == mav.MAV_FRAME_BODY_NED:
        return not (mask & (8 | 16 | 32)) or not (mask & (64 | 128 | 256))
    return False
HOLD = (4 << 16) | (3 << 24)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--key", help="signing key, 64 hex digits")
    ap.add_argument("--require-signed", action="store_true")
    ap.add_argument("--refuse-mode", type=int, help="MAV_RESULT for every DO_SET_MODE")
    ap.add_argument("--odometry-hz", type=float, default=30.0)
    ap.add_argument("--pose", default="0,0,0", help="x,y,yaw in subtrack's world frame")
    ap.add_argument("--param", action="append", default=[],
                    help="NAME=VALUE: a REAL32 parameter answered to PARAM_REQUEST_READ by name")
    a = ap.parse_args()
    params = {k: float(v) for k, v in (p.split("=", 1) for p in a.param)}
    param_requests = []

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1, dialect="common")
    port = conn.port.getsockname()[1]
    print("PORT %d" % port, flush=True)
    if a.key:
        conn.setup_signing(bytes.fromhex(a.key), sign_outgoing=True, link_id=7,
                           allow_unsigned_callback=None if a.require_signed else (lambda m, i: True))
    wx, wy, wyaw = (float(v) for v in a.pose.split(","))
    # ENU-like world -> NED, written here independently of the Rust conversion.
    nx, ny, nyaw = wy, wx, math.pi / 2 - wyaw

    start = time.monotonic()
    mode, armed = HOLD, False
    stream_since, last_sp = None, None
    next_hb, next_odo = 0.0, 0.0
    counts, first, last = {}, {}, {}
    sources = {}
    heartbeat, setpoint_sample = None, None
    setpoints_in_offboard = []
    dropped_setpoints = 0
    commands, events = [], []
    signed = {"signed": 0, "unsigned": 0}
    bad = 0

    def now():
        return time.monotonic() - start

    def stream_valid(t):
        return stream_since is not None and last_sp is not None and t - last_sp <= 0.5 and t - stream_since >= 1.0

    while now() < a.seconds:
        r, _, _ = select.select([conn.port, sys.stdin], [], [], 0.005)
        if sys.stdin in r and not sys.stdin.readline():
            break
        t = now()
        while True:
            m = conn.recv_msg()
            if m is None:
                break
            name = m.get_type()
            if name == "BAD_DATA":
                bad += 1
                continue
            counts[name] = counts.get(name, 0) + 1
            first.setdefault(name, t)
            last[name] = t
            sources["%d/%d" % (m.get_srcSystem(), m.get_srcComponent())] = True
            signed["signed" if getattr(m, "_signed", False) else "unsigned"] += 1
            if name == "HEARTBEAT":
                heartbeat = m.to_dict()
            elif name == "SET_POSITION_TARGET_LOCAL_NED":
                if not usable(m):
                    dropped_setpoints += 1
                    continue
                if last_sp is None or t - last_sp > 0.5:
                    stream_since = t
                last_sp = t
                setpoint_sample = m.to_dict()
                if mode == OFFBOARD:
                    setpoints_in_offboard.append(t)
            elif name == "PARAM_REQUEST_READ":
                pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                param_requests.append({"t": t, "id": pid, "index": m.param_index,
                                       "target": [m.target_system, m.target_component]})
                if m.param_index == -1 and pid in params:
                    names = sorted(params)
                    conn.mav.param_value_send(pid.encode(), params[pid], mav.MAV_PARAM_TYPE_REAL32,
                                              len(names), names.index(pid))
            elif name == "COMMAND_LONG":
                commands.append({"t": t, "command": m.command, "param1": m.param1, "param2": m.param2,
                                 "param3": m.param3, "confirmation": m.confirmation,
                                 "target": [m.target_system, m.target_component]})
                result = mav.MAV_RESULT_UNSUPPORTED
                if m.command == mav.MAV_CMD_DO_SET_MODE:
                    if a.refuse_mode is not None:
                        result = a.refuse_mode
                    elif int(m.param1) & 1 and int(m.param2) == 6:
                        if stream_valid(t):
                            mode, result = OFFBOARD, mav.MAV_RESULT_ACCEPTED
                            events.append(["offboard", t])
                        else:
                            result = mav.MAV_RESULT_TEMPORARILY_REJECTED
                elif m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                    if m.param1 == 1.0 and stream_valid(t):
                        armed, result = True, mav.MAV_RESULT_ACCEPTED
                        events.append(["armed", t])
                    else:
                        result = mav.MAV_RESULT_TEMPORARILY_REJECTED
                conn.mav.command_ack_send(m.command, result)
        # PX4 offboard-loss failsafe (COM_OF_LOSS_T = 1 s).
        if mode == OFFBOARD and (last_sp is None or t - last_sp > 1.0):
            mode = HOLD
            events.append(["failsafe", t])
        if t >= next_hb and _has_peer(conn):
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            conn.mav.heartbeat_send(mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_PX4, base, mode,
                                    mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY)
            next_hb = t + 1.0
        if t >= next_odo and _has_peer(conn):
            q = [math.cos(nyaw / 2), 0.0, 0.0, math.sin(nyaw / 2)]
            conn.mav.odometry_send(int(t * 1e6), mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD,
                                   nx, ny, 0.0, q, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                   [float("nan")] + [0.0] * 20, [float("nan")] + [0.0] * 20)
            next_odo = t + 1.0 / a.odometry_hz

    def rate(name):
        n = counts.get(name, 0)
        span = last.get(name, 0) - first.get(name, 0)
        return (n - 1) / span if n > 1 and span > 0 else 0.0

    sp_rate = 0.0
    if len(setpoints_in_offboard) > 2:
        sp_rate = (len(setpoints_in_offboard) - 1) / (setpoints_in_offboard[-1] - setpoints_in_offboard[0])
    s = conn.mav.signing
    print(json.dumps({
        "counts": counts,
        "rates": {k: rate(k) for k in counts},
        "setpoint_rate_in_offboard": sp_rate,
        "sources": sorted(sources),
        "heartbeat": _clean(heartbeat),
        "setpoint": _clean(setpoint_sample),
        "dropped_setpoints": dropped_setpoints,
        "commands": commands,
        "events": events,
        "final": {"mode": mode, "armed": armed},
        "signed": signed,
        "signing": {"goodsig": s.goodsig_count, "badsig": s.badsig_count,
                    "unsigned": s.unsigned_count, "reject": s.reject_count},
        "bad_data": bad,
        "param_requests": param_requests,
    }), flush=True)


def _has_peer(conn):
    # mavutil's udpin keeps the set of clients it has heard from (older versions: last_address).
    return bool(getattr(conn, "clients", None)) or getattr(conn, "last_address", None) is not None


def _clean(d):
    if d is None:
        return None
    return {k: v for k, v in d.items() if k != "mavpackettype" and not isinstance(v, (bytes, bytearray))}


if __name__ == "__main__":
    main()
