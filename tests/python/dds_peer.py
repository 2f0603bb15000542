#!/usr/bin/env python3
"""An independent DDS peer of the nodes: Eclipse Cyclone DDS (PyPI `cyclonedds` 11.0.1).

Usage: dds_peer.py OUT.json [--agent cav1] [--ego cav1] [--clouds 31]
                   [--params-file nodes.yaml --override NODE:NAME:=VALUE ...]

Run by tests/tests/dds_peer.rs inside the private network namespace of
`v2xpnp_nodes::netns::isolate` (it refuses to run where /proc/self/net/dev lists any
interface but lo), with ROS_DOMAIN_ID as the nodes'. Cyclone DDS is told to use lo
only (CYCLONEDDS_URI below); nothing here addresses anything but loopback.

Every type is an IDL struct written here from the ROS 2 / Autoware 1.12 definitions
(DDS type names `pkg::msg::dds_::Type_`, topics `rt/<ros topic>`, XCDR1 data
representation as ROS 2's rmw_cyclonedds uses). No code of the project is used.

1. Publishes `/tf_static` (`<agent>/base_link -> <agent>/lidar`; reliable,
   transient local, keep last 1), then at 10 Hz of wall time `<agent>` odometry
   (`/<agent>/localization/odometry`, reliable keep last 10) and a synthetic
   PointCloud2 (`/<agent>/lidar/points`, x y z intensity float32, reliable keep last 5
   as the agent node's `points_qos: reliable` reader), stamps 1700000000.0 s + k * 0.1 s.
   It first waits until the agent's readers and the nodes' writers are matched, and
   after each step cloud (stamp on the 2 Hz grid) until the agent's AgentState for
   it arrives (flow control, so that the result does not depend on the machine's
   speed).
2. Receives `/v2x/agent_states` (v2xpnp_msgs/AgentState) and
   `/<ego>/perception/objects` (autoware_perception_msgs/PredictedObjects) and
   checks what it decodes: frame_id `map`, objects with a classification, a
   predicted path, positive dimensions, finite poses.
3. Receives `/diagnostics` (diagnostic_msgs/DiagnosticArray, both nodes' statuses)
   and both nodes' `~/debug/processing_time_ms` (tier4_debug_msgs/Float64Stamped),
   and at the end waits (at most 10 s) for a status of each node that counts every
   step; checks each status's level, name, hardware id and keys.
4. With --params-file, before the clouds: calls both nodes' ROS 2 parameter
   services as `ros2 param` over rmw_cyclonedds_cpp does (topics
   `rq/<node>/<service>Request` and `rr/<node>/<service>Reply`, types
   `rcl_interfaces::srv::dds_::<Srv>_Request_`/`_Response_`, each sample starting
   with the client's 64-bit id and the sequence number, the reply picked by both):
   list_parameters (all, depth 0), get_parameters of every listed name (each value
   and its type checked against the params file's `/**` and `/**/<node>` entries
   with the --override rules on top, read with ruamel.yaml), get_parameter_types,
   describe_parameters, then set_parameters and set_parameters_atomically of
   settable, read-only and wrongly typed parameters, each read back.
5. Receives `/rosout` (rcl_interfaces/msg/Log; reliable, transient local, keep last
   1000, as rcl's subscribers).

Writes OUT.json: {"cloud_stamps_ns": [...], "states": [{"stamp_ns", "agent_id",
"frame_id"}], "objects": [{"stamp_ns", "frame_id", "count", "labels", "path_lengths",
"problems"}], "diagnostics": [{"stamp_ns", "level", "name", "message",
"hardware_id", "values": {key: value}}], "processing_time": {"agent_node": [[stamp_ns,
ms]], "fusion_node": [...]}, "parameters": {"/<agent>/agent_node": {"names",
"prefixes", "values": {name: [type, value]}, "expected", "probe", "probe_types",
"descriptors": {name: {"type", "read_only", "description",
"additional_constraints"}}, "sets": [{"name", "value", "atomically_with", "results":
[{"successful", "reason"}], "before", "after"}]}, ...}, "rosout": [{"stamp_ns",
"level", "name", "msg", "file", "function", "line"}], "wall_ns", "problems":
[...]}. Exit 0 when it ran (the test judges the content),
2 on bad usage or outside a private namespace, 3 when the peers never matched.
"""


import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

# Cyclone DDS on loopback only (the namespace has nothing else; say so anyway).
os.environ["CYCLONEDDS_URI"] = (
    "<CycloneDDS><Domain id='any'><General><Interfaces>"
    "<NetworkInterface name='lo' multicast='true'/>"
    "</Interfaces></General></Domain></CycloneDDS>"
)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import (  # noqa: E402
    array,
    float32,
    float64,
    int32,
    int64,
    sequence,
    uint8,
    uint32,
    uint64,
)
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


def dds(pkg: str, name: str) -> str:
    return f"{pkg}::msg::dds_::{name}_"


# --- builtin_interfaces, std_msgs, geometry_msgs ------------------------------------
@dataclass
class Time(IdlStruct, typename=dds("builtin_interfaces", "Time")):
    sec: int32
    nanosec: uint32


@dataclass
class Duration(IdlStruct, typename=dds("builtin_interfaces", "Duration")):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename=dds("std_msgs", "Header")):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename=dds("geometry_msgs", "Point")):
    x: float64
    y: float64
    z: float64


@dataclass
class Point32(IdlStruct, typename=dds("geometry_msgs", "Point32")):
    x: float32
    y: float32
    z: float32


@dataclass
class Vector3(IdlStruct, typename=dds("geometry_msgs", "Vector3")):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename=dds("geometry_msgs", "Quaternion")):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename=dds("geometry_msgs", "Pose")):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename=dds("geometry_msgs", "PoseWithCovariance")):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class Twist(IdlStruct, typename=dds("geometry_msgs", "Twist")):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename=dds("geometry_msgs", "TwistWithCovariance")):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Accel(IdlStruct, typename=dds("geometry_msgs", "Accel")):
    linear: Vector3
    angular: Vector3


@dataclass
class AccelWithCovariance(IdlStruct, typename=dds("geometry_msgs", "AccelWithCovariance")):
    accel: Accel
    covariance: array[float64, 36]


@dataclass
class Transform(IdlStruct, typename=dds("geometry_msgs", "Transform")):
    translation: Vector3
    rotation: Quaternion


@dataclass
class TransformStamped(IdlStruct, typename=dds("geometry_msgs", "TransformStamped")):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclass
class Polygon(IdlStruct, typename=dds("geometry_msgs", "Polygon")):
    points: sequence[Point32]


# --- sensor_msgs, nav_msgs, tf2_msgs -------------------------------------------------
@dataclass
class PointField(IdlStruct, typename=dds("sensor_msgs", "PointField")):
    name: str
    offset: uint32
    datatype: uint8
    count: uint32


@dataclass
class PointCloud2(IdlStruct, typename=dds("sensor_msgs", "PointCloud2")):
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
class Odometry(IdlStruct, typename=dds("nav_msgs", "Odometry")):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class TFMessage(IdlStruct, typename=dds("tf2_msgs", "TFMessage")):
    transforms: sequence[TransformStamped]


# --- unique_identifier_msgs, autoware_perception_msgs (1.12), v2xpnp_msgs ------------
@dataclass
class UUID(IdlStruct, typename=dds("unique_identifier_msgs", "UUID")):
    uuid: array[uint8, 16]


@dataclass
class ObjectClassification(
    IdlStruct, typename=dds("autoware_perception_msgs", "ObjectClassification")
):
    label: uint8
    probability: float32


@dataclass
class PredictedPath(IdlStruct, typename=dds("autoware_perception_msgs", "PredictedPath")):
    path: sequence[Pose]
    time_step: Duration
    confidence: float32


@dataclass
class PredictedObjectKinematics(
    IdlStruct, typename=dds("autoware_perception_msgs", "PredictedObjectKinematics")
):
    initial_pose_with_covariance: PoseWithCovariance
    initial_twist_with_covariance: TwistWithCovariance
    initial_acceleration_with_covariance: AccelWithCovariance
    predicted_paths: sequence[PredictedPath]


@dataclass
class Shape(IdlStruct, typename=dds("autoware_perception_msgs", "Shape")):
    type: uint8
    footprint: Polygon
    dimensions: Vector3


@dataclass
class PredictedObject(IdlStruct, typename=dds("autoware_perception_msgs", "PredictedObject")):
    object_id: UUID
    existence_probability: float32
    classification: sequence[ObjectClassification]
    kinematics: PredictedObjectKinematics
    shape: Shape


@dataclass
class PredictedObjects(IdlStruct, typename=dds("autoware_perception_msgs", "PredictedObjects")):
    header: Header
    objects: sequence[PredictedObject]


@dataclass
class AgentState(IdlStruct, typename=dds("v2xpnp_msgs", "AgentState")):
    header: Header
    agent_id: str
    agent_index: int32
    agent_type: uint8
    pose: Pose
    twist: Twist
    # Added with signed states (issue 14 item 3): the step counter and the
    # Ed25519 signature (empty: unsigned).
    sequence: uint32
    signature: sequence[uint8]


# --- diagnostic_msgs, tier4_debug_msgs (Autoware) ----------------------------------
@dataclass
class KeyValue(IdlStruct, typename=dds("diagnostic_msgs", "KeyValue")):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename=dds("diagnostic_msgs", "DiagnosticStatus")):
    level: uint8  # ROS `byte`: OK 0, WARN 1, ERROR 2, STALE 3
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename=dds("diagnostic_msgs", "DiagnosticArray")):
    header: Header
    status: sequence[DiagnosticStatus]


@dataclass
class Float64Stamped(IdlStruct, typename=dds("tier4_debug_msgs", "Float64Stamped")):
    stamp: Time
    data: float64


# --- rcl_interfaces (ROS 2 Humble/Jazzy): /rosout and the parameter services -------
@dataclass
class Log(IdlStruct, typename=dds("rcl_interfaces", "Log")):
    stamp: Time
    level: uint8
    name: str
    msg: str
    file: str
    function: str
    line: uint32


@dataclass
class ParameterValue(IdlStruct, typename=dds("rcl_interfaces", "ParameterValue")):
    type: uint8
    bool_value: bool
    integer_value: int64
    double_value: float64
    string_value: str
    byte_array_value: sequence[uint8]
    bool_array_value: sequence[bool]
    integer_array_value: sequence[int64]
    double_array_value: sequence[float64]
    string_array_value: sequence[str]


@dataclass
class Parameter(IdlStruct, typename=dds("rcl_interfaces", "Parameter")):
    name: str
    value: ParameterValue


@dataclass
class SetParametersResult(IdlStruct, typename=dds("rcl_interfaces", "SetParametersResult")):
    successful: bool
    reason: str


@dataclass
class ListParametersResult(IdlStruct, typename=dds("rcl_interfaces", "ListParametersResult")):
    names: sequence[str]
    prefixes: sequence[str]


@dataclass
class FloatingPointRange(IdlStruct, typename=dds("rcl_interfaces", "FloatingPointRange")):
    from_value: float64
    to_value: float64
    step: float64


@dataclass
class IntegerRange(IdlStruct, typename=dds("rcl_interfaces", "IntegerRange")):
    from_value: int64
    to_value: int64
    step: int64


@dataclass
class ParameterDescriptor(IdlStruct, typename=dds("rcl_interfaces", "ParameterDescriptor")):
    name: str
    type: uint8
    description: str
    additional_constraints: str
    read_only: bool
    dynamic_typing: bool
    floating_point_range: sequence[FloatingPointRange, 1]
    integer_range: sequence[IntegerRange, 1]


def srv(name: str, part: str) -> str:
    return f"rcl_interfaces::srv::dds_::{name}_{part}_"


# rmw_cyclonedds_cpp's request/reply mapping: the sample starts with the client's
# 64-bit id and the request's sequence number (its cdds_request_header_t), echoed
# in the reply; then the request or response fields.
@dataclass
class ListParametersRequest(IdlStruct, typename=srv("ListParameters", "Request")):
    client_guid: uint64
    sequence_number: int64
    prefixes: sequence[str]
    depth: uint64


@dataclass
class ListParametersReply(IdlStruct, typename=srv("ListParameters", "Response")):
    client_guid: uint64
    sequence_number: int64
    result: ListParametersResult


@dataclass
class GetParametersRequest(IdlStruct, typename=srv("GetParameters", "Request")):
    client_guid: uint64
    sequence_number: int64
    names: sequence[str]


@dataclass
class GetParametersReply(IdlStruct, typename=srv("GetParameters", "Response")):
    client_guid: uint64
    sequence_number: int64
    values: sequence[ParameterValue]


@dataclass
class GetParameterTypesRequest(IdlStruct, typename=srv("GetParameterTypes", "Request")):
    client_guid: uint64
    sequence_number: int64
    names: sequence[str]


@dataclass
class GetParameterTypesReply(IdlStruct, typename=srv("GetParameterTypes", "Response")):
    client_guid: uint64
    sequence_number: int64
    types: sequence[uint8]


@dataclass
class DescribeParametersRequest(IdlStruct, typename=srv("DescribeParameters", "Request")):
    client_guid: uint64
    sequence_number: int64
    names: sequence[str]


@dataclass
class DescribeParametersReply(IdlStruct, typename=srv("DescribeParameters", "Response")):
    client_guid: uint64
    sequence_number: int64
    descriptors: sequence[ParameterDescriptor]


@dataclass
class SetParametersRequest(IdlStruct, typename=srv("SetParameters", "Request")):
    client_guid: uint64
    sequence_number: int64
    parameters: sequence[Parameter]


@dataclass
class SetParametersReply(IdlStruct, typename=srv("SetParameters", "Response")):
    client_guid: uint64
    sequence_number: int64
    results: sequence[SetParametersResult]


@dataclass
class SetParametersAtomicallyRequest(
    IdlStruct, typename=srv("SetParametersAtomically", "Request")
):
    client_guid: uint64
    sequence_number: int64
    parameters: sequence[Parameter]


@dataclass
class SetParametersAtomicallyReply(
    IdlStruct, typename=srv("SetParametersAtomically", "Response")
):
    client_guid: uint64
    sequence_number: int64
    result: SetParametersResult


SERVICES = {
    "list_parameters": (ListParametersRequest, ListParametersReply),
    "get_parameters": (GetParametersRequest, GetParametersReply),
    "get_parameter_types": (GetParameterTypesRequest, GetParameterTypesReply),
    "describe_parameters": (DescribeParametersRequest, DescribeParametersReply),
    "set_parameters": (SetParametersRequest, SetParametersReply),
    "set_parameters_atomically": (SetParametersAtomicallyRequest, SetParametersAtomicallyReply),
}

# rcl_interfaces/msg/ParameterType
NOT_SET, BOOL, INTEGER, DOUBLE, STRING = 0, 1, 2, 3, 4


def parameter_value(v) -> ParameterValue:
    """A Python scalar as a ParameterValue (bool before int: bool is an int)."""
    fields = dict(type=NOT_SET, bool_value=False, integer_value=0, double_value=0.0,
                  string_value="", byte_array_value=[], bool_array_value=[],
                  integer_array_value=[], double_array_value=[], string_array_value=[])
    if isinstance(v, bool):
        fields.update(type=BOOL, bool_value=v)
    elif isinstance(v, int):
        fields.update(type=INTEGER, integer_value=v)
    elif isinstance(v, float):
        fields.update(type=DOUBLE, double_value=v)
    elif isinstance(v, str):
        fields.update(type=STRING, string_value=v)
    elif v is not None:
        raise TypeError(f"no parameter value for {v!r}")
    return ParameterValue(**fields)


def python_value(v: ParameterValue):
    """[type, value] of a ParameterValue (arrays as lists)."""
    return [int(v.type), {
        NOT_SET: None,
        BOOL: v.bool_value,
        INTEGER: v.integer_value,
        DOUBLE: v.double_value,
        STRING: v.string_value,
        5: list(v.byte_array_value),
        6: list(v.bool_array_value),
        7: list(v.integer_array_value),
        8: list(v.double_array_value),
        9: list(v.string_array_value),
    }.get(int(v.type))]


class ServiceClient:
    """A client of one ROS 2 service as rmw_cyclonedds_cpp makes it: a writer on
    `rq/<node>/<service>Request` and a reader on `rr/<node>/<service>Reply`, reliable keep last 10
    volatile, each request carrying this client's id and a new sequence number, the
    reply picked by both."""

    def __init__(self, dp: DomainParticipant, node: str, service: str, client_id: int):
        request, reply = SERVICES[service]
        self.what = f"{node}/{service}"
        self.request_type, self.reply_type = request, reply
        self.writer = DataWriter(dp, Topic(dp, f"rq{node}/{service}Request", request),
                                 qos=qos_reliable(10))
        self.reader = DataReader(dp, Topic(dp, f"rr{node}/{service}Reply", reply),
                                 qos=qos_reliable(10))
        self.client_id = client_id
        self.sequence = 0

    def matched(self) -> bool:
        return (len(self.writer.get_matched_subscriptions()) >= 1
                and len(self.reader.get_matched_publications()) >= 1)

    def call(self, timeout_s: float = 20.0, **fields):
        self.sequence += 1
        self.writer.write(self.request_type(client_guid=self.client_id,
                                            sequence_number=self.sequence, **fields))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for r in self.reader.take(N=10):
                if (isinstance(r, self.reply_type) and r.client_guid == self.client_id
                        and r.sequence_number == self.sequence):
                    return r
            time.sleep(0.01)
        raise TimeoutError(f"{self.what}: no reply to request {self.sequence}")


def expected_parameters(params_file: str, node: str, overrides: dict) -> dict:
    """What `--params-file params_file` and the `-p` overrides set for the node
    `node` (`/**` then `/**/<name>`; the files of this project use only those)."""
    from ruamel.yaml import YAML

    with open(params_file, encoding="utf-8") as f:
        doc = YAML(typ="safe").load(f)
    name = node.rsplit("/", 1)[1]
    want = {}
    for key in ("/**", f"/**/{name}"):
        want.update((doc.get(key) or {}).get("ros__parameters", {}))
    want.update(overrides)
    return want


def same_value(got: list, want) -> bool:
    t, v = got
    if isinstance(want, bool):
        return t == BOOL and v == want
    if isinstance(want, int):
        return t == INTEGER and v == want
    if isinstance(want, float):
        return t == DOUBLE and v == want
    return t == STRING and v == want


def check_parameters(dp: DomainParticipant, nodes: list[str], params_file: str,
                     overrides: dict, deadline: float) -> tuple[dict, list[str]]:
    """Lists, gets, describes and sets the parameters of each node through its
    services; returns what it saw and the problems."""
    problems: list[str] = []
    seen: dict = {}
    clients = {
        (node, service): ServiceClient(dp, node, service, 0x1D5_0000_0000 + 16 * i + j)
        for i, node in enumerate(nodes) for j, service in enumerate(SERVICES)
    }
    for (node, service), c in clients.items():
        if not wait_matched(f"{node}/{service}", lambda c=c: int(c.matched()), 1, deadline):
            problems.append(f"{node}/{service}: the service never matched")
            return seen, problems
    for node in nodes:
        call = lambda service, **f: clients[(node, service)].call(**f)  # noqa: E731
        name = node.rsplit("/", 1)[1]
        listed = call("list_parameters", prefixes=[], depth=0).result
        names = list(listed.names)
        got = call("get_parameters", names=names).values
        values = {n: python_value(v) for n, v in zip(names, got)}
        if len(got) != len(names):
            problems.append(f"{node}: {len(got)} values for {len(names)} names")
        want = expected_parameters(params_file, node, overrides.get(name, {}))
        mismatched = {k: [v, values.get(k)] for k, v in want.items()
                      if k not in values or not same_value(values[k], v)}
        if mismatched:
            problems.append(f"{node}: values differ from the params file and -p: "
                            f"{mismatched}")
        probe = names[:3] + ["no_such_parameter"]
        types = list(call("get_parameter_types", names=probe).types)
        described = {d.name: {"type": int(d.type), "read_only": bool(d.read_only),
                              "description": d.description,
                              "additional_constraints": d.additional_constraints}
                     for d in call("describe_parameters", names=names).descriptors}
        seen[node] = {
            "names": names,
            "prefixes": list(listed.prefixes),
            "values": values,
            "expected": {k: v for k, v in want.items()},
            "probe": probe,
            "probe_types": types,
            "descriptors": described,
            "sets": [],
        }

    def set_one(node: str, param: str, value, atomically_with=None) -> None:
        before = python_value(clients[(node, "get_parameters")].call(names=[param]).values[0])
        params = [Parameter(name=param, value=parameter_value(value))]
        if atomically_with is not None:
            params += [Parameter(name=n, value=parameter_value(v))
                       for n, v in atomically_with.items()]
            r = clients[(node, "set_parameters_atomically")].call(parameters=params).result
            results = [r]
        else:
            results = list(clients[(node, "set_parameters")].call(parameters=params).results)
        after = python_value(clients[(node, "get_parameters")].call(names=[param]).values[0])
        seen[node]["sets"].append({
            "name": param, "value": value, "atomically_with": atomically_with,
            "results": [{"successful": bool(r.successful), "reason": r.reason}
                        for r in results],
            "before": before, "after": after,
        })

    agent, fusion = nodes
    set_one(agent, "step_budget_ms", 750.0)           # settable: /diagnostics shows it
    set_one(agent, "step_hz", 4.0)                    # read-only
    set_one(agent, "intensity_max", "bright")         # settable, wrong type
    set_one(fusion, "comm_range_m", 42.5)             # settable
    set_one(fusion, "collaboration_mode", "v2v")      # read-only
    set_one(fusion, "max_delay_secs", 0.7, atomically_with={"agent_id": "cav9"})  # refused
    set_one(fusion, "step_budget_ms", 600.0, atomically_with={"track_gate_m": 3.0})
    return seen, problems


# Every node status carries these keys (the fusion node's also the peers').
STATUS_KEYS = ("steps", "step_time_last_ms", "step_time_mean_ms", "step_time_max_ms",
               "step_time_budget_ms", "inputs_silent", "drops_total")
FUSION_KEYS = ("peers_fused_last_step", "peers_fused", "peers_known", "peers_known_ids")


def check_status(s: DiagnosticStatus, agent: str) -> list[str]:
    problems = []
    keys = {v.key for v in s.values}
    node = s.name.split(":", 1)[0]
    if s.name not in ("agent_node: node_status", "fusion_node: node_status"):
        problems.append(f"status name {s.name!r}")
    if s.hardware_id != agent:
        problems.append(f"{s.name}: hardware_id {s.hardware_id!r}")
    if s.level not in (0, 1, 2):
        problems.append(f"{s.name}: level {s.level}")
    if (s.level == 0) != (s.message == "OK"):
        problems.append(f"{s.name}: level {s.level} with message {s.message!r}")
    want = STATUS_KEYS + (FUSION_KEYS if node == "fusion_node" else ())
    problems.extend(f"{s.name}: no key {k}" for k in want if k not in keys)
    return problems


# --- helpers ------------------------------------------------------------------------
T0_NS = 1_700_000_000 * 1_000_000_000
PERIOD_NS = 100_000_000
STEP_NS = 500_000_000
LIDAR_HEIGHT_M = 1.9
SPEED_MPS = 5.0

XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)


def qos_reliable(depth: int) -> Qos:
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=1_000_000_000),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        XCDR1,
    )


def qos_transient_local() -> Qos:
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=1_000_000_000),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
        XCDR1,
    )


def time_of(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def ns_of(t: Time) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def identity() -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def only_loopback() -> bool:
    with open("/proc/self/net/dev", encoding="ascii") as f:
        names = [line.split(":", 1)[0].strip() for line in f.readlines()[2:] if ":" in line]
    return names == ["lo"]


def synthetic_cloud(agent: str, stamp_ns: int, k: int) -> PointCloud2:
    """A ground disc and two box-shaped cars, in `<agent>/lidar` (x y z intensity)."""
    rng = np.random.default_rng(k)
    r = np.sqrt(rng.uniform(4.0, 40.0**2, 12_000))
    a = rng.uniform(-math.pi, math.pi, r.size)
    ground = np.stack([r * np.cos(a), r * np.sin(a), np.full(r.size, -LIDAR_HEIGHT_M)], 1)
    boxes = []
    for cx, cy in ((12.0, 0.0), (20.0, -4.0)):
        n = 1_500
        box = np.stack(
            [
                rng.uniform(cx - 2.0, cx + 2.0, n),
                rng.uniform(cy - 0.9, cy + 0.9, n),
                rng.uniform(-LIDAR_HEIGHT_M, -LIDAR_HEIGHT_M + 1.5, n),
            ],
            1,
        )
        boxes.append(box)
    xyz = np.concatenate([ground, *boxes]).astype(np.float32)
    pts = np.concatenate([xyz, rng.uniform(0, 1, (xyz.shape[0], 1)).astype(np.float32)], 1)
    data = pts.astype("<f4").tobytes()
    fields = [
        PointField(name=n, offset=4 * i, datatype=7, count=1)  # FLOAT32
        for i, n in enumerate(("x", "y", "z", "intensity"))
    ]
    return PointCloud2(
        header=Header(stamp=time_of(stamp_ns), frame_id=f"{agent}/lidar"),
        height=1,
        width=pts.shape[0],
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * pts.shape[0],
        data=data,
        is_dense=True,
    )


def odometry(agent: str, stamp_ns: int) -> Odometry:
    t = (stamp_ns - T0_NS) * 1e-9
    zeros = [0.0] * 36
    return Odometry(
        header=Header(stamp=time_of(stamp_ns), frame_id="map"),
        child_frame_id=f"{agent}/base_link",
        pose=PoseWithCovariance(
            pose=Pose(position=Point(x=100.0 + SPEED_MPS * t, y=50.0, z=0.0), orientation=identity()),
            covariance=zeros,
        ),
        twist=TwistWithCovariance(
            twist=Twist(linear=Vector3(x=SPEED_MPS, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.0)),
            covariance=zeros,
        ),
    )


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def check_objects(msg: PredictedObjects) -> list[str]:
    problems = []
    if msg.header.frame_id != "map":
        problems.append(f"frame_id {msg.header.frame_id!r}, not 'map'")
    for i, o in enumerate(msg.objects):
        where = f"object {i}"
        if len(o.object_id.uuid) != 16:
            problems.append(f"{where}: uuid of {len(o.object_id.uuid)} bytes")
        if not 0.0 < o.existence_probability <= 1.0:
            problems.append(f"{where}: existence_probability {o.existence_probability}")
        if not o.classification or not 0 <= o.classification[0].label <= 11:
            problems.append(f"{where}: classification {o.classification}")
        p = o.kinematics.initial_pose_with_covariance.pose
        if not finite(p.position.x, p.position.y, p.position.z, p.orientation.w):
            problems.append(f"{where}: non-finite pose")
        if not o.kinematics.predicted_paths or not o.kinematics.predicted_paths[0].path:
            problems.append(f"{where}: no predicted path")
        d = o.shape.dimensions
        if o.shape.type != 0 or not (d.x > 0 and d.y > 0 and d.z > 0):
            problems.append(f"{where}: shape type {o.shape.type} dimensions {d}")
    return problems


def wait_matched(what: str, count, want: int, deadline: float) -> bool:
    while count() < want:
        if time.monotonic() > deadline:
            print(f"dds_peer: {what}: {count()} of {want} matched", file=sys.stderr)
            return False
        time.sleep(0.05)
    return True


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--agent", default="cav1")
    ap.add_argument("--ego", default="cav1")
    ap.add_argument("--clouds", type=int, default=31)
    ap.add_argument("--params-file", help="the nodes' --params-file")
    ap.add_argument("--override", action="append", default=[],
                    help="NODE:NAME:=VALUE, a -p rule a node was started with")
    args = ap.parse_args()
    if not only_loopback():
        print("dds_peer: refusing to open a DDS participant: this network namespace has "
              "interfaces besides lo (run it through v2xpnp_nodes::netns::isolate)",
              file=sys.stderr)
        return 2
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0") or "0")
    agent, ego = args.agent, args.ego
    dp = DomainParticipant(domain)

    tf_topic = Topic(dp, "rt/tf_static", TFMessage)
    odom_topic = Topic(dp, f"rt/{agent}/localization/odometry", Odometry)
    cloud_topic = Topic(dp, f"rt/{agent}/lidar/points", PointCloud2)
    states_topic = Topic(dp, "rt/v2x/agent_states", AgentState)
    objects_topic = Topic(dp, f"rt/{ego}/perception/objects", PredictedObjects)

    tf_writer = DataWriter(dp, tf_topic, qos=qos_transient_local())
    odom_writer = DataWriter(dp, odom_topic, qos=qos_reliable(10))
    cloud_writer = DataWriter(dp, cloud_topic, qos=qos_reliable(5))
    states_reader = DataReader(dp, states_topic, qos=qos_reliable(100))
    objects_reader = DataReader(dp, objects_topic, qos=qos_reliable(100))
    diagnostics_reader = DataReader(
        dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=qos_reliable(100))
    time_readers = {
        node: DataReader(
            dp, Topic(dp, f"rt/{agent}/{node}/debug/processing_time_ms", Float64Stamped),
            qos=qos_reliable(100))
        for node in ("agent_node", "fusion_node")
    }
    # rcl's /rosout QoS: reliable, transient local, keep last 1000.
    rosout_reader = DataReader(
        dp, Topic(dp, "rt/rosout", Log),
        qos=Qos(Policy.Reliability.Reliable(max_blocking_time=1_000_000_000),
                Policy.Durability.TransientLocal, Policy.History.KeepLast(1000), XCDR1))

    tf_writer.write(
        TFMessage(
            transforms=[
                TransformStamped(
                    header=Header(stamp=time_of(T0_NS), frame_id=f"{agent}/base_link"),
                    child_frame_id=f"{agent}/lidar",
                    transform=Transform(
                        translation=Vector3(x=0.0, y=0.0, z=LIDAR_HEIGHT_M),
                        rotation=identity(),
                    ),
                )
            ]
        )
    )

    # Discovery: the agent's readers, the agent's state writer and the fusion node's
    # objects writer (the fusion node and the agent then match each other too).
    deadline = time.monotonic() + 60.0
    for what, count in [
        ("the agent's /tf_static reader", lambda: len(tf_writer.get_matched_subscriptions())),
        ("the agent's odometry reader", lambda: len(odom_writer.get_matched_subscriptions())),
        ("the agent's cloud reader", lambda: len(cloud_writer.get_matched_subscriptions())),
        ("the agent's state writer", lambda: len(states_reader.get_matched_publications())),
        ("the fusion node's objects writer", lambda: len(objects_reader.get_matched_publications())),
    ]:
        if not wait_matched(what, count, 1, deadline):
            return 3
    print("dds_peer: every endpoint matched", file=sys.stderr)
    # The parameter services of both nodes (before the clouds, so that the values
    # set here are in effect for every step).
    overrides: dict = {}
    for o in args.override:
        node, rule = o.split(":", 1)
        name, text = rule.split(":=", 1)
        from ruamel.yaml import YAML
        value = YAML(typ="safe").load(text) if text else ""
        overrides.setdefault(node, {})[name] = value
    parameters, parameter_problems = ({}, [])
    if args.params_file:
        parameters, parameter_problems = check_parameters(
            dp, [f"/{agent}/agent_node", f"/{ego}/fusion_node"], args.params_file, overrides,
            deadline)
        if parameter_problems and not parameters:
            print(f"dds_peer: {parameter_problems}", file=sys.stderr)
            return 3
    print("dds_peer: parameters listed, read and set", file=sys.stderr)
    # The nodes discover each other about when they discover us: give them a moment,
    # and the agent its /tf_static sample.
    time.sleep(1.5)

    states: list[dict] = []
    objects: list[dict] = []
    problems: list[str] = list(parameter_problems)
    diagnostics: list[dict] = []
    rosout: list[dict] = []
    processing_time: dict[str, list] = {node: [] for node in time_readers}

    def take_all() -> None:
        for s in states_reader.take(N=100):
            if isinstance(s, AgentState):
                states.append({
                    "stamp_ns": ns_of(s.header.stamp),
                    "agent_id": s.agent_id,
                    "frame_id": s.header.frame_id,
                })
        for m in objects_reader.take(N=100):
            if not isinstance(m, PredictedObjects):
                continue
            p = check_objects(m)
            problems.extend(f"objects at {ns_of(m.header.stamp)} ns: {q}" for q in p)
            objects.append({
                "stamp_ns": ns_of(m.header.stamp),
                "frame_id": m.header.frame_id,
                "count": len(m.objects),
                "labels": [o.classification[0].label for o in m.objects if o.classification],
                "path_lengths": [len(o.kinematics.predicted_paths[0].path)
                                 for o in m.objects if o.kinematics.predicted_paths],
                "problems": p,
            })
        for a in diagnostics_reader.take(N=100):
            if not isinstance(a, DiagnosticArray):
                continue
            for s in a.status:
                problems.extend(check_status(s, agent))
                diagnostics.append({
                    "stamp_ns": ns_of(a.header.stamp),
                    "level": int(s.level),
                    "name": s.name,
                    "message": s.message,
                    "hardware_id": s.hardware_id,
                    "values": {v.key: v.value for v in s.values},
                })
        for node, reader in time_readers.items():
            for t in reader.take(N=100):
                if isinstance(t, Float64Stamped):
                    processing_time[node].append([ns_of(t.stamp), float(t.data)])
        for line in rosout_reader.take(N=100):
            if isinstance(line, Log):
                rosout.append({"stamp_ns": ns_of(line.stamp), "level": int(line.level),
                               "name": line.name, "msg": line.msg, "file": line.file,
                               "function": line.function, "line": int(line.line)})

    stamps = []
    start = time.monotonic()
    for k in range(args.clouds):
        at = start + k * PERIOD_NS * 1e-9
        while time.monotonic() < at:
            take_all()
            time.sleep(min(0.01, max(0.0, at - time.monotonic())))
        stamp = T0_NS + k * PERIOD_NS
        odom_writer.write(odometry(agent, stamp))
        cloud_writer.write(synthetic_cloud(agent, stamp, k))
        stamps.append(stamp)
        if (stamp - T0_NS) % STEP_NS == 0 and k + 1 < args.clouds:
            # Flow control instead of timing: the next clouds wait until the agent
            # has stepped on this one (its AgentState), so that a slow machine does
            # not make the agent's keep-last-5 queue drop a step cloud.
            wait_until = time.monotonic() + 30.0
            while stamp not in {s["stamp_ns"] for s in states}:
                if time.monotonic() > wait_until:
                    problems.append(f"no AgentState for the step cloud at {stamp} ns")
                    break
                take_all()
                time.sleep(0.01)
            start = time.monotonic() - k * PERIOD_NS * 1e-9
    # One more odometry after the last cloud (the agent waits for one at or after a
    # step cloud's stamp, or for the next cloud), then the outputs of the last steps.
    odom_writer.write(odometry(agent, T0_NS + args.clouds * PERIOD_NS))
    steps = {s for s in stamps if (s - T0_NS) % STEP_NS == 0}
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        take_all()
        got = {o["stamp_ns"] for o in objects}
        if steps <= got and steps <= {s["stamp_ns"] for s in states}:
            break
        time.sleep(0.05)
    # A status of each node that has counted every step (they report once a second).
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        take_all()
        counted = {d["name"] for d in diagnostics
                   if d["values"].get("steps") == str(len(steps))}
        if len(counted) == 2:
            break
        time.sleep(0.05)
    else:
        problems.append(f"no status of both nodes counting {len(steps)} steps")
    time.sleep(0.5)
    take_all()
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump({
            "cloud_stamps_ns": stamps,
            "states": states,
            "objects": objects,
            "diagnostics": diagnostics,
            "processing_time": processing_time,
            "parameters": parameters,
            "rosout": rosout,
            "wall_ns": time.time_ns(),
            "problems": problems,
        }, f, indent=1)
    print(f"dds_peer: published {len(stamps)} clouds; received {len(states)} states, "
          f"{len(objects)} PredictedObjects ({sum(o['count'] for o in objects)} objects), "
          f"{len(diagnostics)} node statuses, {len(rosout)} /rosout lines",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
