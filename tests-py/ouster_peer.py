"""ouster-sdk as the independent peer of subtrack's Ouster decoder
(host-perception/tests/ouster_peer.rs, ouster_udp.rs), run with
.venv-ouster/bin/python (tests-py/ouster-requirements.txt).

  ouster_peer.py frames META PCAP OUT   decode PCAP with ouster-sdk's own pcap reader
                                        and FrameBatcher (as its StreamDigest does); write
                                        OUT.json (per frame: FieldDigest hashes) and
                                        OUT.<i>.<frame>.xyz (float64 h x w x 3, metres,
                                        staggered, ouster-sdk's XYZLut) for os_sensor
                                        and os_lidar, and OUT.<i>.range_destaggered (uint32
                                        h x w, ouster-sdk's destagger).
  ouster_peer.py meta VARIANT BASE OUT  write the metadata variant VARIANT of BASE (the shared
                                        crc_test.json) as OUT.meta.json
  ouster_peer.py send VARIANT BASE PORT OUT
                                        with OUT.meta.json,
                                        three frames of seeded random data, encode them with
                                        ouster-sdk's frame_to_packets and send them to
                                        127.0.0.1:PORT (VARIANT "faults": with one packet lost,
                                        one repeated, two swapped, one late, one truncated, one
                                        of a wrong init_id, one of the wrong profile); write
                                        the frames ouster-sdk's FrameBatcher makes of the clean
                                        packets as OUT.json and OUT.<i>.os_sensor.xyz.
  ouster_peer.py decode META PACKETS OUT
                                        decode PACKETS (lidar packets back to back, each of
                                        the metadata's packet size: subtrack's encoder,
                                        hil-tests/tests/ouster_serve.rs) with ouster-sdk's
                                        own packet accessors and FrameBatcher; write OUT.json
                                        (per packet: type, frame id, init_id, prod_sn, CRC as
                                        sent and as computed, validate() against META; per
                                        frame: frame id, measurement ids, timestamps, status)
                                        and per frame i OUT.<i>.<FIELD> (the field destaggered
                                        by ouster-sdk, in its own dtype) and OUT.<i>.xyz
                                        (float64 h x w x 3, os_sensor, destaggered).
"""
import json
import socket
import sys
import time

import numpy as np
from ouster.sdk import core, pcap
from ouster.sdk.core import LidarPacket, PacketFormat, SensorInfo
from ouster.sdk.util import frame_to_packets
from ouster.sdk.core._digest import FieldDigest
from ouster.sdk._bindings.client import FrameBatcher


def frames(info, path):
    """Frames as StreamDigest batches them: each one the batcher ends, then the rest."""
    src = pcap.PcapPacketSource(path, sensor_info=[info])
    batcher = FrameBatcher(info)
    frame = core.LidarFrame(info)
    pending = False
    for _, p in src:
        if not isinstance(p, LidarPacket):
            continue
        pending = True
        if batcher.batch(p, frame):
            yield frame
            frame = core.LidarFrame(info)
            pending = False
    if pending:
        yield frame


def cmd_frames(meta, path, out):
    text = open(meta).read()
    info = SensorInfo(text)
    lidar_info = SensorInfo(text)
    lidar_info.lidar_to_sensor_transform = np.eye(4)
    luts = {"os_sensor": core.XYZLut(info, use_extrinsics=False),
            "os_lidar": core.XYZLut(lidar_info, use_extrinsics=False)}
    result = []
    for i, f in enumerate(frames(info, path)):
        result.append(FieldDigest.from_frame(f).hashes)
        np.ascontiguousarray(core.destagger(info, f.field("RANGE")), dtype=np.uint32).tofile(
            f"{out}.{i}.range_destaggered")
        for name, lut in luts.items():
            xyz = np.ascontiguousarray(lut(f.field("RANGE")), dtype=np.float64)
            xyz.tofile(f"{out}.{i}.{name}.xyz")
    with open(out + ".json", "w") as fh:
        json.dump(result, fh)


# name: (channels, columns, profile, column window or None)
VARIANTS = {
    "os0-128-rng19-1024": (128, 1024, "RNG19_RFL8_SIG16_NIR16", None),
    "os0-64-rng15-2048": (64, 2048, "RNG15_RFL8_NIR8", None),
    "os0-32-dual-512": (32, 512, "RNG19_RFL8_SIG16_NIR16_DUAL", None),
    "os0-128-legacy-1024": (128, 1024, "LEGACY", None),
    "os0-128-rng15-window": (128, 1024, "RNG15_RFL8_NIR8", [900, 99]),
    "faults": (128, 1024, "RNG19_RFL8_SIG16_NIR16", None),
}


def variant_json(base_path, h, w, profile, window):
    """A real OS0-128's metadata with h of its beams, w columns, a profile, a window."""
    m = json.load(open(base_path))
    step = 128 // h
    bi = m["beam_intrinsics"]
    bi["beam_altitude_angles"] = bi["beam_altitude_angles"][::step]
    bi["beam_azimuth_angles"] = bi["beam_azimuth_angles"][::step]
    df = m["lidar_data_format"]
    df["pixels_per_column"] = h
    df["pixel_shift_by_row"] = [s * w // 1024 for s in df["pixel_shift_by_row"][::step]]
    df["columns_per_frame"] = w
    df["column_window"] = window or [0, w - 1]
    df["udp_profile_lidar"] = profile
    m["config_params"]["udp_profile_lidar"] = profile
    m["config_params"]["lidar_mode"] = f"{w}x10"
    return json.dumps(m)


def window_columns(w, window):
    a, b = window
    return list(range(a, b + 1)) if a <= b else list(range(a, w)) + list(range(0, b + 1))


def random_frame(info, fid, rng, window):
    w, h = info.format.columns_per_frame, info.format.pixels_per_column
    f = core.LidarFrame(info)
    f.frame_id = fid
    cols = np.array(window_columns(w, window))
    legacy = str(info.format.udp_profile_lidar).endswith("LEGACY")
    f.measurement_id[cols] = cols
    f.status[cols] = 0xFFFFFFFF if legacy else 1
    f.timestamp[cols] = 10**12 + fid * 10**8 + cols * (10**8 // w)
    for name in f.fields:
        a = f.field(name)
        hi = {np.dtype("uint8"): 256, np.dtype("uint16"): 65536}.get(a.dtype, 2**20)
        a[:, cols] = rng.integers(0, hi, size=(h, len(cols))).astype(a.dtype)
        if name.startswith("RANGE"):
            a[:, cols[::7]] = 0  # some pixels without a return
    return f


def batch(info, packets):
    """ouster-sdk's own decoding of packets, as its StreamDigest batches them."""
    batcher = FrameBatcher(info)
    frame = core.LidarFrame(info)
    out, pending = [], False
    for p in packets:
        pending = True
        if batcher.batch(p, frame):
            out.append(frame)
            frame = core.LidarFrame(info)
            pending = False
    if pending:
        out.append(frame)
    return out


def faulty(packets, wrong_profile_packet):
    """The fault sequence: each fault once, in frames 0 and 1."""
    f0, f1, f2 = packets
    f0 = list(f0)
    f1 = list(f1)
    lost = f0.pop(5)                        # lost: frame 0 misses 16 columns
    f0.insert(3, bytes(f0[3]))             # duplicated
    f1[7], f1[8] = f1[8], f1[7]            # reordered
    bad_init = bytearray(f1[2])
    bad_init[4] ^= 0x5A                    # wrong init_id
    seq = f0 + f1[:2] + [bytes(f0[6])]     # late: a frame-0 packet after frame 1 began
    seq += [bytes(f1[2][:1000]), bytes(bad_init), wrong_profile_packet]
    seq += f1[2:] + list(f2)
    del lost
    return seq


def cmd_meta(variant, base, out):
    h, w, profile, window = VARIANTS[variant]
    open(out + ".meta.json", "w").write(variant_json(base, h, w, profile, window))


def cmd_send(variant, base, port, out):
    h, w, profile, window = VARIANTS[variant]
    text = open(out + ".meta.json").read()
    info = SensorInfo(text)
    rng = np.random.default_rng(12)
    window = window or [0, w - 1]
    frames_in = [random_frame(info, 10 + i, rng, window) for i in range(3)]
    packets = [[bytes(p.buf) for p in frame_to_packets(f, info)] for f in frames_in]
    clean = [p for fp in packets for p in fp]
    expected = batch(info, _packets(info, clean))
    if variant == "faults":
        other = SensorInfo(variant_json(base, h, w, "RNG15_RFL8_NIR8", None))
        wrong = bytes(frame_to_packets(random_frame(other, 11, rng, [0, w - 1]), other)[0].buf)
        seq = faulty(packets, wrong)
    else:
        seq = clean
    lut = core.XYZLut(info, use_extrinsics=False)
    result = []
    for i, f in enumerate(expected):
        result.append(FieldDigest.from_frame(f).hashes)
        np.ascontiguousarray(lut(f.field("RANGE")), dtype=np.float64).tofile(
            f"{out}.{i}.os_sensor.xyz")
    with open(out + ".json", "w") as fh:
        json.dump(result, fh)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for i, p in enumerate(seq):
        sock.sendto(p, ("127.0.0.1", int(port)))
        if i % 8 == 7:
            time.sleep(0.002)  # stay under the receive buffer on a busy machine
    print(json.dumps({"sent": len(seq)}))


def _packets(info, bufs):
    out = []
    pf = PacketFormat.from_info(info)
    for b in bufs:
        p = core.LidarPacket(pf)
        p.buf[:] = np.frombuffer(b, dtype=np.uint8)
        out.append(p)
    return out


def cmd_decode(meta, packets_path, out):
    info = SensorInfo(open(meta).read())
    pf = PacketFormat.from_info(info)
    data = open(packets_path, "rb").read()
    size = pf.lidar_packet_size
    if len(data) % size:
        sys.exit(f"{len(data)} bytes are not whole packets of {size}")
    packets = _packets(info, [data[i:i + size] for i in range(0, len(data), size)])
    headers = [{"packet_type": p.packet_type(), "frame_id": p.frame_id(),
                "init_id": p.init_id(), "prod_sn": p.prod_sn(), "crc": p.crc(),
                "calculated_crc": p.calculate_crc(),
                "validate": str(p.validate(info, pf))} for p in packets]
    lut = core.XYZLut(info, use_extrinsics=False)
    result = {"packets": headers, "frames": []}
    for i, f in enumerate(batch(info, packets)):
        result["frames"].append({"frame_id": int(f.frame_id),
                                 "measurement_id": f.measurement_id.tolist(),
                                 "timestamp": [int(t) for t in f.timestamp],
                                 "status": [int(s) for s in f.status],
                                 "fields": sorted(f.fields)})
        for name in f.fields:
            a = np.ascontiguousarray(core.destagger(info, f.field(name)))
            a.tofile(f"{out}.{i}.{name}")
        xyz = core.destagger(info, lut(f.field("RANGE")))
        np.ascontiguousarray(xyz, dtype=np.float64).tofile(f"{out}.{i}.xyz")
    with open(out + ".json", "w") as fh:
        json.dump(result, fh)


if __name__ == "__main__":
    if sys.argv[1] == "frames":
        cmd_frames(*sys.argv[2:5])
    elif sys.argv[1] == "meta":
        cmd_meta(*sys.argv[2:5])
    elif sys.argv[1] == "decode":
        cmd_decode(*sys.argv[2:5])
    elif sys.argv[1] == "send":
        cmd_send(*sys.argv[2:6])
    else:
        sys.exit(f"unknown command {sys.argv[1]}")
