//! `ros2msg` schema texts (the message definition with its dependencies appended, as
//! `ros2 bag record` stores them), so logs subtrack writes open in Foxglove, `rosbags`
//! and `ros2 bag` like recorded ones.

/// Separator between a definition and each dependency, as rosbag2 writes it.
const SEP: &str =
    "================================================================================\n";

macro_rules! dep {
    ($name:literal, $body:expr) => {
        concat!(
            "================================================================================\n",
            "MSG: ",
            $name,
            "\n",
            $body
        )
    };
}

const TIME: &str = dep!("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: &str = dep!(
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n"
);

/// Schema name of `sensor_msgs/msg/PointCloud2`.
pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
/// Schema name of `event_camera_msgs/msg/EventPacket`.
pub const EVENT_PACKET: &str = "event_camera_msgs/msg/EventPacket";
/// Schema name of `nav_msgs/msg/Odometry`.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// Schema name of `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";

/// Schema name of `tf2_msgs/msg/TFMessage` (`/tf`, `/tf_static`).
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
/// Schema name of `nav_msgs/msg/Path`.
pub const PATH: &str = "nav_msgs/msg/Path";
/// Schema name of `visualization_msgs/msg/MarkerArray`.
pub const MARKER_ARRAY: &str = "visualization_msgs/msg/MarkerArray";
/// Schema name of `std_msgs/msg/String`.
pub const STRING: &str = "std_msgs/msg/String";
/// Schema name of `geometry_msgs/msg/Twist`.
pub const TWIST: &str = "geometry_msgs/msg/Twist";
/// `geometry_msgs/msg/TwistStamped`: a stamped command (the flight recorder's outputs).
pub const TWIST_STAMPED: &str = "geometry_msgs/msg/TwistStamped";
/// `std_msgs/msg/Float64`: the following distance.
pub const FLOAT64: &str = "std_msgs/msg/Float64";
/// `sensor_msgs/msg/Image`: the accumulated event frames.
pub const IMAGE: &str = "sensor_msgs/msg/Image";
/// `sensor_msgs/msg/CameraInfo`: the event camera's calibration, beside its frames.
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";

const VECTOR3: &str = dep!("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: &str = dep!(
    "geometry_msgs/Quaternion",
    "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
);

/// The `ros2msg` definition of a schema this crate writes, `None` for others.
pub fn definition(schema: &str) -> Option<String> {
    let pose = [
        dep!(
            "geometry_msgs/Pose",
            "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
        ),
        dep!("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
        dep!(
            "geometry_msgs/Quaternion",
            "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
        ),
    ]
    .concat();
    let text = match schema {
        POINT_CLOUD2 => [
            "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n",
            "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
            HEADER,
            TIME,
            dep!(
                "sensor_msgs/PointField",
                concat!(
                    "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n",
                    "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n",
                    "string name\nuint32 offset\nuint8 datatype\nuint32 count\n"
                )
            ),
        ]
        .concat(),
        EVENT_PACKET => [
            "std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\nuint64 time_base\n",
            "string encoding\nbool is_bigendian\nuint8[] events\n",
            HEADER,
            TIME,
        ]
        .concat(),
        ODOMETRY => [
            "std_msgs/Header header\nstring child_frame_id\n",
            "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            HEADER,
            TIME,
            dep!(
                "geometry_msgs/PoseWithCovariance",
                "geometry_msgs/Pose pose\nfloat64[36] covariance\n"
            ),
            &pose,
            dep!(
                "geometry_msgs/TwistWithCovariance",
                "geometry_msgs/Twist twist\nfloat64[36] covariance\n"
            ),
            dep!(
                "geometry_msgs/Twist",
                "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"
            ),
            dep!("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
        ]
        .concat(),
        POSE_STAMPED => [
            "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
            HEADER,
            TIME,
            &pose,
        ]
        .concat(),
        TF_MESSAGE => [
            "geometry_msgs/TransformStamped[] transforms\n",
            dep!(
                "geometry_msgs/TransformStamped",
                "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
            ),
            HEADER,
            TIME,
            dep!(
                "geometry_msgs/Transform",
                "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
            ),
            VECTOR3,
            QUATERNION,
        ]
        .concat(),
        PATH => [
            "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n",
            HEADER,
            TIME,
            dep!(
                "geometry_msgs/PoseStamped",
                "std_msgs/Header header\ngeometry_msgs/Pose pose\n"
            ),
            &pose,
        ]
        .concat(),
        STRING => "string data\n".to_owned(),
        FLOAT64 => "float64 data\n".to_owned(),
        MARKER_ARRAY => [
            "visualization_msgs/Marker[] markers\n",
            dep!(
                "visualization_msgs/Marker",
                concat!(
                    "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\n",
                    "int32 LINE_STRIP=4\nint32 LINE_LIST=5\nint32 CUBE_LIST=6\n",
                    "int32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\n",
                    "int32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\nint32 ARROW_STRIP=12\n",
                    "int32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n",
                    "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n",
                    "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\n",
                    "std_msgs/ColorRGBA color\nbuiltin_interfaces/Duration lifetime\n",
                    "bool frame_locked\ngeometry_msgs/Point[] points\n",
                    "std_msgs/ColorRGBA[] colors\nstring texture_resource\n",
                    "sensor_msgs/CompressedImage texture\n",
                    "visualization_msgs/UVCoordinate[] uv_coordinates\nstring text\n",
                    "string mesh_resource\nvisualization_msgs/MeshFile mesh_file\n",
                    "bool mesh_use_embedded_materials\n"
                )
            ),
            HEADER,
            TIME,
            &pose,
            VECTOR3,
            dep!(
                "std_msgs/ColorRGBA",
                "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n"
            ),
            dep!(
                "builtin_interfaces/Duration",
                "int32 sec\nuint32 nanosec\n"
            ),
            dep!(
                "sensor_msgs/CompressedImage",
                "std_msgs/Header header\nstring format\nuint8[] data\n"
            ),
            dep!("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
            dep!(
                "visualization_msgs/MeshFile",
                "string filename\nuint8[] data\n"
            ),
        ]
        .concat(),
        TWIST => [
            "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
            VECTOR3,
        ]
        .concat(),
        TWIST_STAMPED => [
            "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
            HEADER,
            TIME,
            dep!(
                "geometry_msgs/Twist",
                "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"
            ),
            VECTOR3,
        ]
        .concat(),
        IMAGE => [
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n",
            "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
            HEADER,
            TIME,
        ]
        .concat(),
        CAMERA_INFO => [
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n",
            "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n",
            "uint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
            HEADER,
            TIME,
            dep!(
                "sensor_msgs/RegionOfInterest",
                "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
            ),
        ]
        .concat(),
        _ => return None,
    };
    debug_assert!(schema == STRING || schema == FLOAT64 || text.contains(SEP));
    Some(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_has_its_dependencies() {
        for s in [
            POINT_CLOUD2,
            EVENT_PACKET,
            ODOMETRY,
            POSE_STAMPED,
            TF_MESSAGE,
            PATH,
        ] {
            let d = definition(s).unwrap_or_default();
            assert!(d.contains("MSG: std_msgs/Header"), "{s}");
            assert!(d.contains("MSG: builtin_interfaces/Time"), "{s}");
        }
        assert!(definition("foo/msg/Bar").is_none());
    }
}
