"""ouster-sdk as the independent peer of subtrack's Ouster decoder
(host-perception/tests/ouster_peer.rs).

  ouster_peer.py frames META PCAP OUT   decode PCAP with ouster-sdk's own pcap reader
                                        and FrameBatcher (as its StreamDigest does); write
                                        OUT.json (per frame: FieldDigest hashes) and
                                        OUT.<i>.<frame>.xyz (float64 h x w x 3, metres,
                                        staggered, ouster-sdk's XYZLut) for os_sensor
                                        and os_lidar.
"""
import json
import sys

import numpy as np
from ouster.sdk import core, pcap
from ouster.sdk.core import LidarPacket, SensorInfo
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
        for name, lut in luts.items():
            xyz = np.ascontiguousarray(lut(f.field("RANGE")), dtype=np.float64)
            xyz.tofile(f"{out}.{i}.{name}.xyz")
    with open(out + ".json", "w") as fh:
        json.dump(result, fh)


if __name__ == "__main__":
    if sys.argv[1] == "frames":
        cmd_frames(*sys.argv[2:5])
    else:
        sys.exit(f"unknown command {sys.argv[1]}")
