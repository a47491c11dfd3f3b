"""The ROS 2 message types a mocap driver publishes, as cyclonedds IDL structs.

Type names follow ROS 2's DDS mapping (rosidl_generator_dds_idl, used by rmw_cyclonedds_cpp and
rmw_fastrtps_cpp): ``<pkg>::msg::dds_::<Type>_``; topics are the ROS name with the ``rt``
prefix (``/vrpn_mocap/cf1/pose`` -> ``rt/vrpn_mocap/cf1/pose``). The fields are those of the
ROS 2 Jazzy ``.msg`` definitions; the wire form is plain CDR (XCDR1), as ROS 2 sends it.
"""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, uint32


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


TYPES = {"ros2-posestamped": PoseStamped, "ros2-odometry": Odometry}
"""IDL struct of each ``mocap.format`` the ``ros2`` source accepts."""


def dds_topic(ros_topic: str) -> str:
    """The DDS topic of a ROS 2 topic name: ``/a/b`` -> ``rt/a/b`` (a relative name is taken
    as absolute; ROS 2 resolves it against the root namespace for a node in ``/``)."""
    name = ros_topic.strip()
    if name.startswith("rt/"):
        return name
    name = name.strip("/")
    if not name:
        raise ValueError("topic: empty ROS 2 topic name")
    return f"rt/{name}"
