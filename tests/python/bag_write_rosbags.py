"""Writes a rosbag2 MCAP bag with rosbags (an independent writer) and prints what it
wrote as JSON on stdout, for tests/tests/bag_interop.rs to read back with
v2xpnp-rosbag and `v2xpnp bag info`.

    python bag_write_rosbags.py OUT_DIR MSG_DIR

OUT_DIR must not exist (rosbags creates it). MSG_DIR holds our v2xpnp_msgs .msg files;
AgentState is registered from it, the standard types come from rosbags' ROS 2 Jazzy
typestore. rosbags 0.11.9 writes version 9 metadata and names the file
OUT_DIR/<name>.mcap (not <name>_0.mcap as rosbag2 does).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

T0 = 1_700_000_000_000_000_000
STEP = 100_000_000  # 10 Hz
STEPS = 25


def plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if dataclasses.is_dataclass(value):
        return {
            f.name: plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            # rosbags adds __msgtype__, and constants of types it parsed from .msg text.
            if not f.name.startswith("__") and not f.name.isupper()
        }
    return value


def main() -> None:
    out_dir, msg_dir = Path(sys.argv[1]), Path(sys.argv[2])
    store = get_typestore(Stores.ROS2_JAZZY)
    text = (msg_dir / "AgentState.msg").read_text()
    store.register(get_types_from_msg(text, "v2xpnp_msgs/msg/AgentState"))

    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    Clock = store.types["rosgraph_msgs/msg/Clock"]
    TFMessage = store.types["tf2_msgs/msg/TFMessage"]
    TransformStamped = store.types["geometry_msgs/msg/TransformStamped"]
    Transform = store.types["geometry_msgs/msg/Transform"]
    Vector3 = store.types["geometry_msgs/msg/Vector3"]
    Quaternion = store.types["geometry_msgs/msg/Quaternion"]
    Point = store.types["geometry_msgs/msg/Point"]
    Pose = store.types["geometry_msgs/msg/Pose"]
    Twist = store.types["geometry_msgs/msg/Twist"]
    PoseWithCovariance = store.types["geometry_msgs/msg/PoseWithCovariance"]
    TwistWithCovariance = store.types["geometry_msgs/msg/TwistWithCovariance"]
    Odometry = store.types["nav_msgs/msg/Odometry"]
    PointCloud2 = store.types["sensor_msgs/msg/PointCloud2"]
    PointField = store.types["sensor_msgs/msg/PointField"]
    AgentState = store.types["v2xpnp_msgs/msg/AgentState"]

    infinite = QosTime(9223372036, 854775807)
    reliable = Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
                   infinite, infinite, QosLiveliness.AUTOMATIC, infinite, False)
    sensor = reliable._replace(depth=5, reliability=QosReliability.BEST_EFFORT)
    latched = reliable._replace(depth=1, durability=QosDurability.TRANSIENT_LOCAL)

    def stamp(t: int):
        return Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)

    def header(t: int, frame: str):
        return Header(stamp=stamp(t), frame_id=frame)

    def quat(z: float, w: float):
        return Quaternion(x=0.0, y=0.0, z=z, w=w)

    written: dict = {}

    def record(topic: str, msgtype: str, t: int, msg) -> None:
        entry = written.setdefault(topic, {"type": msgtype, "count": 0, "first": None, "last": None})
        entry["count"] += 1
        value = {"log_time": t, "msg": plain(msg)}
        if entry["first"] is None:
            entry["first"] = value
        entry["last"] = value

    with Writer(out_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {
            "/clock": writer.add_connection("/clock", "rosgraph_msgs/msg/Clock", typestore=store,
                                            offered_qos_profiles=[reliable]),
            "/tf_static": writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store,
                                                offered_qos_profiles=[latched]),
            "/rsu1/lidar/points": writer.add_connection("/rsu1/lidar/points", "sensor_msgs/msg/PointCloud2",
                                                        typestore=store, offered_qos_profiles=[sensor]),
            "/rsu1/localization/odometry": writer.add_connection(
                "/rsu1/localization/odometry", "nav_msgs/msg/Odometry", typestore=store),
            "/v2x/agent_states": writer.add_connection("/v2x/agent_states", "v2xpnp_msgs/msg/AgentState",
                                                       typestore=store, offered_qos_profiles=[reliable]),
        }

        def write(topic: str, t: int, msg) -> None:
            conn = conns[topic]
            writer.write(conn, t, store.serialize_cdr(msg, conn.msgtype))
            record(topic, conn.msgtype, t, msg)

        tf = TFMessage(transforms=[TransformStamped(
            header=header(T0, "map"), child_frame_id="rsu1/lidar",
            transform=Transform(translation=Vector3(x=10.0, y=-2.5, z=4.0), rotation=quat(0.0, 1.0)))])
        write("/tf_static", T0, tf)
        fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate(["x", "y", "z", "intensity"])]
        for i in range(STEPS):
            t = T0 + i * STEP
            write("/clock", t, Clock(clock=stamp(t)))
            points = 10 + i
            data = np.arange(points * 4, dtype=np.float32) * np.float32(0.25)
            cloud = PointCloud2(header=header(t, "rsu1/lidar"), height=1, width=points, fields=fields,
                                is_bigendian=False, point_step=16, row_step=16 * points,
                                data=data.view(np.uint8), is_dense=True)
            write("/rsu1/lidar/points", t + 1, cloud)
            if i % 5 == 0:
                cov = np.zeros(36, dtype=np.float64)
                cov[0] = 0.5 + i
                pose = Pose(position=Point(x=float(i), y=2.0, z=0.0), orientation=quat(0.5, 0.75))
                odom = Odometry(header=header(t, "map"), child_frame_id="rsu1/lidar",
                                pose=PoseWithCovariance(pose=pose, covariance=cov),
                                twist=TwistWithCovariance(
                                    twist=Twist(linear=Vector3(x=0.0, y=0.0, z=0.0),
                                                angular=Vector3(x=0.0, y=0.0, z=0.0)),
                                    covariance=np.zeros(36, dtype=np.float64)))
                write("/rsu1/localization/odometry", t + 2, odom)
            state = AgentState(header=header(t, "map"), agent_id="rsu1", agent_index=-1,
                               agent_type=AgentState.AGENT_RSU,
                               pose=Pose(position=Point(x=1.0, y=float(i), z=3.0), orientation=quat(0.0, 1.0)),
                               twist=Twist(linear=Vector3(x=0.0, y=0.0, z=0.0),
                                           angular=Vector3(x=0.0, y=0.0, z=0.125)),
                               sequence=i, signature=np.zeros(0, dtype=np.uint8))
            write("/v2x/agent_states", t + 3, state)

    json.dump({"path": str(out_dir), "topics": written}, sys.stdout)


if __name__ == "__main__":
    main()
