"""A ROS 2 peer on Eclipse Cyclone DDS, an independent DDS implementation, for tests/ros2.rs.

It speaks to `teletwin remote --ros2` with the ROS 2 names (topics under rt/, types
pkg::msg::dds_::Name_): reads /joint_states, the object's pose, the camera's JPEG frames and
calibration, and the latched /robot_description, sends a command
of the wrong length and one with a NaN, then drives the arm to the targets given, and prints
what it saw as one JSON line.

    ros2_peer.py DOMAIN TARGET[,TARGET...]
"""

import json
import math
import sys
import time

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from ros2_types import (
    CameraInfo,
    CompressedImage,
    Float64MultiArray,
    JointState,
    MultiArrayLayout,
    PoseStamped,
    String,
)


def jpeg_size(data):
    """A JPEG's (width, height) from its start-of-frame marker, or None."""
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker, length = data[i + 1], int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2):
            return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(data[i + 5 : i + 7], "big")
        i += 2 + length
    return None


def main():
    domain = int(sys.argv[1])
    targets = [float(x) for x in sys.argv[2].split(",")]
    deadline = time.time() + float(sys.argv[3]) if len(sys.argv) > 3 else time.time() + 60
    dp = DomainParticipant(domain)
    sensor = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    latched = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
    )
    reliable = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10))
    states = DataReader(dp, Topic(dp, "rt/joint_states", JointState), qos=sensor)
    description = DataReader(dp, Topic(dp, "rt/robot_description", String), qos=latched)
    objects = DataReader(dp, Topic(dp, "rt/object_pose", PoseStamped), qos=sensor)
    images = DataReader(
        dp, Topic(dp, "rt/camera/image_raw/compressed", CompressedImage), qos=sensor
    )
    infos = DataReader(dp, Topic(dp, "rt/camera/camera_info", CameraInfo), qos=sensor)
    commands = DataWriter(
        dp, Topic(dp, "rt/forward_position_controller/commands", Float64MultiArray), qos=reliable
    )
    out = {"states": 0, "names": None, "description": None, "reached": False, "positions": None}

    def read_states():
        for s in states.take(N=100):
            out["states"] += 1
            out["names"] = list(s.name)
            out["positions"] = list(s.position)
            out["stamp"] = s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec

    while out["names"] is None and time.time() < deadline:
        read_states()
        time.sleep(0.02)
    out["object"] = None
    while out["object"] is None and time.time() < deadline:
        for o in objects.take(N=10):
            p, q = o.pose.position, o.pose.orientation
            out["object"] = {"frame": o.header.frame_id, "position": [p.x, p.y, p.z],
                             "norm": (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) ** 0.5}
        time.sleep(0.02)
    out["image"], out["info"] = None, None
    while (out["image"] is None or out["info"] is None) and time.time() < deadline:
        for m in images.take(N=10):
            data = bytes(m.data)
            out["image"] = {"format": m.format, "size": jpeg_size(data),
                            "ends": data[-2:] == b"\xff\xd9", "frame": m.header.frame_id}
        for m in infos.take(N=10):
            out["info"] = {"size": [m.width, m.height], "k": list(m.k), "frame": m.header.frame_id}
        time.sleep(0.02)
    while out["description"] is None and time.time() < deadline:
        for d in description.take(N=1):
            out["description"] = d.data
        time.sleep(0.02)
    # Wait until the remote's command reader is matched before sending.
    while commands.get_matched_subscriptions() == [] and time.time() < deadline:
        time.sleep(0.02)
    empty = MultiArrayLayout(dim=[], data_offset=0)
    commands.write(Float64MultiArray(layout=empty, data=targets + [0.0]))
    commands.write(Float64MultiArray(layout=empty, data=[math.nan] + targets[1:]))
    time.sleep(0.2)
    while time.time() < deadline:
        commands.write(Float64MultiArray(layout=empty, data=targets))
        time.sleep(0.05)
        read_states()
        q = out["positions"] or []
        if len(q) >= len(targets) and all(abs(a - b) < 0.02 for a, b in zip(q, targets)):
            out["reached"] = True
            break
    text = out["description"] or ""
    out["description"] = {"length": len(text), "robot": "<robot" in text, "head": text[:80]}
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
