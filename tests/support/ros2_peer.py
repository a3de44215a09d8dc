"""A ROS 2 peer on Eclipse Cyclone DDS, an independent DDS implementation, for tests/ros2.rs.

It speaks to `teletwin remote --ros2` with the ROS 2 names (topics under rt/, types
pkg::msg::dds_::Name_): reads /joint_states and the latched /robot_description, sends a command
of the wrong length and one with a NaN, then drives the arm to the targets given, and prints
what it saw as one JSON line.

    ros2_peer.py DOMAIN TARGET[,TARGET...]
"""

import json
import math
import sys
import time
from dataclasses import dataclass

import cyclonedds.idl.annotations as annotate
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32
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
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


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
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


@dataclass
@annotate.final
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
@annotate.final
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str
    size: uint32
    stride: uint32


@dataclass
@annotate.final
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
@annotate.final
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout
    data: sequence[float64]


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
