//! ROS 2 type hashes (REP-2011, "RIHS01"): SHA-256 over the canonical JSON of a type's
//! description — its fields, then every type it refers to, sorted by name — as
//! `rosidl_generator_type_description` writes it (Python `json.dumps` defaults:
//! `", "` and `": "` separators, no default values, no constants). `rmw_zenoh` puts the
//! hash in every data key and liveliness token, so a wrong hash means a ROS 2 node never
//! matches the bridge.
//!
//! The descriptions below are those of ROS 2 Jazzy's `.msg` files for the types the
//! bridge speaks; the tests pin the hashes Jazzy publishes.

use sha2::{Digest, Sha256};

/// A field's type as REP-2011's `type_description_interfaces/FieldType` numbers it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Field {
    Nested(&'static str),
    NestedSequence(&'static str),
    Primitive(u8),
    PrimitiveArray(u8, u32),
    PrimitiveSequence(u8),
}

const INT8: u8 = 2;
const UINT8: u8 = 3;
const INT32: u8 = 6;
const UINT32: u8 = 7;
const FLOAT32: u8 = 10;
const FLOAT64: u8 = 11;
const BOOL: u8 = 15;
const STRING: u8 = 17;
/// Added to a type id for a fixed array, an unbounded sequence.
const ARRAY: u8 = 48;
const SEQUENCE: u8 = 144;
const NESTED: u8 = 1;

use Field::{Nested, NestedSequence, Primitive, PrimitiveArray, PrimitiveSequence};

const TIME: &str = "builtin_interfaces/msg/Time";
const DURATION: &str = "builtin_interfaces/msg/Duration";
const HEADER: &str = "std_msgs/msg/Header";
const VECTOR3: &str = "geometry_msgs/msg/Vector3";
const POINT: &str = "geometry_msgs/msg/Point";
const QUATERNION: &str = "geometry_msgs/msg/Quaternion";
const POSE: &str = "geometry_msgs/msg/Pose";
const TWIST: &str = "geometry_msgs/msg/Twist";
const COLOR: &str = "std_msgs/msg/ColorRGBA";

/// Every type the bridge's messages are made of: name, fields in declaration order.
const TYPES: &[(&str, &[(&str, Field)])] = &[
    (
        TIME,
        &[("sec", Primitive(INT32)), ("nanosec", Primitive(UINT32))],
    ),
    (
        DURATION,
        &[("sec", Primitive(INT32)), ("nanosec", Primitive(UINT32))],
    ),
    (
        HEADER,
        &[("stamp", Nested(TIME)), ("frame_id", Primitive(STRING))],
    ),
    ("std_msgs/msg/String", &[("data", Primitive(STRING))]),
    (
        COLOR,
        &[
            ("r", Primitive(FLOAT32)),
            ("g", Primitive(FLOAT32)),
            ("b", Primitive(FLOAT32)),
            ("a", Primitive(FLOAT32)),
        ],
    ),
    (
        VECTOR3,
        &[
            ("x", Primitive(FLOAT64)),
            ("y", Primitive(FLOAT64)),
            ("z", Primitive(FLOAT64)),
        ],
    ),
    (
        POINT,
        &[
            ("x", Primitive(FLOAT64)),
            ("y", Primitive(FLOAT64)),
            ("z", Primitive(FLOAT64)),
        ],
    ),
    (
        QUATERNION,
        &[
            ("x", Primitive(FLOAT64)),
            ("y", Primitive(FLOAT64)),
            ("z", Primitive(FLOAT64)),
            ("w", Primitive(FLOAT64)),
        ],
    ),
    (
        POSE,
        &[
            ("position", Nested(POINT)),
            ("orientation", Nested(QUATERNION)),
        ],
    ),
    (
        TWIST,
        &[("linear", Nested(VECTOR3)), ("angular", Nested(VECTOR3))],
    ),
    (
        "geometry_msgs/msg/PoseStamped",
        &[("header", Nested(HEADER)), ("pose", Nested(POSE))],
    ),
    (
        "geometry_msgs/msg/PoseWithCovariance",
        &[
            ("pose", Nested(POSE)),
            ("covariance", PrimitiveArray(FLOAT64, 36)),
        ],
    ),
    (
        "geometry_msgs/msg/TwistWithCovariance",
        &[
            ("twist", Nested(TWIST)),
            ("covariance", PrimitiveArray(FLOAT64, 36)),
        ],
    ),
    (
        "nav_msgs/msg/Odometry",
        &[
            ("header", Nested(HEADER)),
            ("child_frame_id", Primitive(STRING)),
            ("pose", Nested("geometry_msgs/msg/PoseWithCovariance")),
            ("twist", Nested("geometry_msgs/msg/TwistWithCovariance")),
        ],
    ),
    (
        "nav_msgs/msg/Path",
        &[
            ("header", Nested(HEADER)),
            ("poses", NestedSequence("geometry_msgs/msg/PoseStamped")),
        ],
    ),
    (
        "nav_msgs/msg/MapMetaData",
        &[
            ("map_load_time", Nested(TIME)),
            ("resolution", Primitive(FLOAT32)),
            ("width", Primitive(UINT32)),
            ("height", Primitive(UINT32)),
            ("origin", Nested(POSE)),
        ],
    ),
    (
        "nav_msgs/msg/OccupancyGrid",
        &[
            ("header", Nested(HEADER)),
            ("info", Nested("nav_msgs/msg/MapMetaData")),
            ("data", PrimitiveSequence(INT8)),
        ],
    ),
    (
        "sensor_msgs/msg/Image",
        &[
            ("header", Nested(HEADER)),
            ("height", Primitive(UINT32)),
            ("width", Primitive(UINT32)),
            ("encoding", Primitive(STRING)),
            ("is_bigendian", Primitive(UINT8)),
            ("step", Primitive(UINT32)),
            ("data", PrimitiveSequence(UINT8)),
        ],
    ),
    (
        "sensor_msgs/msg/RegionOfInterest",
        &[
            ("x_offset", Primitive(UINT32)),
            ("y_offset", Primitive(UINT32)),
            ("height", Primitive(UINT32)),
            ("width", Primitive(UINT32)),
            ("do_rectify", Primitive(BOOL)),
        ],
    ),
    (
        "sensor_msgs/msg/CameraInfo",
        &[
            ("header", Nested(HEADER)),
            ("height", Primitive(UINT32)),
            ("width", Primitive(UINT32)),
            ("distortion_model", Primitive(STRING)),
            ("d", PrimitiveSequence(FLOAT64)),
            ("k", PrimitiveArray(FLOAT64, 9)),
            ("r", PrimitiveArray(FLOAT64, 9)),
            ("p", PrimitiveArray(FLOAT64, 12)),
            ("binning_x", Primitive(UINT32)),
            ("binning_y", Primitive(UINT32)),
            ("roi", Nested("sensor_msgs/msg/RegionOfInterest")),
        ],
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        &[
            ("header", Nested(HEADER)),
            ("format", Primitive(STRING)),
            ("data", PrimitiveSequence(UINT8)),
        ],
    ),
    (
        "visualization_msgs/msg/UVCoordinate",
        &[("u", Primitive(FLOAT32)), ("v", Primitive(FLOAT32))],
    ),
    (
        "visualization_msgs/msg/MeshFile",
        &[
            ("filename", Primitive(STRING)),
            ("data", PrimitiveSequence(UINT8)),
        ],
    ),
    (
        "visualization_msgs/msg/Marker",
        &[
            ("header", Nested(HEADER)),
            ("ns", Primitive(STRING)),
            ("id", Primitive(INT32)),
            ("type", Primitive(INT32)),
            ("action", Primitive(INT32)),
            ("pose", Nested(POSE)),
            ("scale", Nested(VECTOR3)),
            ("color", Nested(COLOR)),
            ("lifetime", Nested(DURATION)),
            ("frame_locked", Primitive(BOOL)),
            ("points", NestedSequence(POINT)),
            ("colors", NestedSequence(COLOR)),
            ("texture_resource", Primitive(STRING)),
            ("texture", Nested("sensor_msgs/msg/CompressedImage")),
            (
                "uv_coordinates",
                NestedSequence("visualization_msgs/msg/UVCoordinate"),
            ),
            ("text", Primitive(STRING)),
            ("mesh_resource", Primitive(STRING)),
            ("mesh_file", Nested("visualization_msgs/msg/MeshFile")),
            ("mesh_use_embedded_materials", Primitive(BOOL)),
        ],
    ),
    (
        "visualization_msgs/msg/MarkerArray",
        &[("markers", NestedSequence("visualization_msgs/msg/Marker"))],
    ),
];

fn fields(type_name: &str) -> Option<&'static [(&'static str, Field)]> {
    TYPES
        .iter()
        .find(|(name, _)| *name == type_name)
        .map(|(_, fields)| *fields)
}

/// `{"type_id": …, "capacity": …, "string_capacity": 0, "nested_type_name": …}`.
fn field_type_json(field: Field) -> String {
    let (type_id, capacity, nested) = match field {
        Nested(name) => (NESTED, 0, name),
        NestedSequence(name) => (SEQUENCE + NESTED, 0, name),
        Primitive(id) => (id, 0, ""),
        PrimitiveArray(id, n) => (ARRAY + id, n, ""),
        PrimitiveSequence(id) => (SEQUENCE + id, 0, ""),
    };
    format!(
        "{{\"type_id\": {type_id}, \"capacity\": {capacity}, \"string_capacity\": 0, \
         \"nested_type_name\": \"{nested}\"}}"
    )
}

fn description_json(type_name: &str, fields: &[(&str, Field)]) -> String {
    let fields: Vec<String> = fields
        .iter()
        .map(|(name, field)| {
            format!(
                "{{\"name\": \"{name}\", \"type\": {}}}",
                field_type_json(*field)
            )
        })
        .collect();
    format!(
        "{{\"type_name\": \"{type_name}\", \"fields\": [{}]}}",
        fields.join(", ")
    )
}

/// Every type `type_name` refers to, directly or not (sorted, without itself).
fn referenced(type_name: &str) -> Option<Vec<&'static str>> {
    let mut found: Vec<&'static str> = Vec::new();
    let mut pending = vec![type_name.to_owned()];
    while let Some(name) = pending.pop() {
        for (_, field) in fields(&name)? {
            if let Nested(nested) | NestedSequence(nested) = field
                && !found.contains(nested)
            {
                found.push(nested);
                pending.push((*nested).to_owned());
            }
        }
    }
    found.retain(|n| *n != type_name);
    found.sort_unstable();
    Some(found)
}

/// The canonical JSON REP-2011 hashes; `None` for a type the bridge does not know.
pub fn canonical_json(type_name: &str) -> Option<String> {
    let main = description_json(type_name, fields(type_name)?);
    let references: Vec<String> = referenced(type_name)?
        .into_iter()
        .map(|name| fields(name).map(|f| description_json(name, f)))
        .collect::<Option<_>>()?;
    Some(format!(
        "{{\"type_description\": {main}, \"referenced_type_descriptions\": [{}]}}",
        references.join(", ")
    ))
}

/// `RIHS01_<sha256 hex>` of `type_name` (e.g. `geometry_msgs/msg/Twist`).
pub fn rihs01(type_name: &str) -> Option<String> {
    let digest = Sha256::digest(canonical_json(type_name)?.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    Some(format!("RIHS01_{hex}"))
}

/// The DDS type name rmw_zenoh uses in keys: `pkg/msg/Name` → `pkg::msg::dds_::Name_`.
pub fn dds_type_name(type_name: &str) -> String {
    match type_name.rsplit_once('/') {
        Some((package, name)) => format!("{}::dds_::{name}_", package.replace('/', "::")),
        None => type_name.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hashes ROS 2 Jazzy publishes for these types (`ros2 topic info -v` and the
    /// generated `share/<pkg>/msg/<Type>.json` files); rosbags 0.11.9's
    /// `Typestore.hash_rihs01` gives the same values.
    const JAZZY: &[(&str, &str)] = &[
        (
            "geometry_msgs/msg/Twist",
            "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
        ),
        (
            "std_msgs/msg/String",
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        ),
        (
            "sensor_msgs/msg/Image",
            "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
        ),
        (
            "sensor_msgs/msg/CameraInfo",
            "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
        ),
        (
            "nav_msgs/msg/Odometry",
            "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
        ),
        (
            "nav_msgs/msg/Path",
            "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
        ),
        (
            "nav_msgs/msg/OccupancyGrid",
            "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
        ),
        (
            "visualization_msgs/msg/MarkerArray",
            "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
        ),
        (
            "geometry_msgs/msg/Pose",
            "RIHS01_d501954e9476cea2996984e812054b68026ae0bfae789d9a10b23daf35cc90fa",
        ),
        (
            "builtin_interfaces/msg/Time",
            "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
        ),
        (
            "std_msgs/msg/Header",
            "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
        ),
    ];

    #[test]
    fn computed_hashes_equal_the_ones_ros2_jazzy_publishes() {
        for (type_name, expected) in JAZZY {
            assert_eq!(rihs01(type_name).as_deref(), Some(*expected), "{type_name}");
        }
        assert_eq!(rihs01("no_msgs/msg/Such"), None);
    }

    #[test]
    fn the_canonical_json_has_python_separators_and_sorted_references() {
        let json = canonical_json("geometry_msgs/msg/Twist").unwrap();
        assert!(json.starts_with(
            "{\"type_description\": {\"type_name\": \"geometry_msgs/msg/Twist\", \"fields\": \
             [{\"name\": \"linear\", \"type\": {\"type_id\": 1, \"capacity\": 0, \
             \"string_capacity\": 0, \"nested_type_name\": \"geometry_msgs/msg/Vector3\"}}"
        ));
        assert!(json.ends_with(
            "\"referenced_type_descriptions\": [{\"type_name\": \"geometry_msgs/msg/Vector3\", \
             \"fields\": [{\"name\": \"x\", \"type\": {\"type_id\": 11, \"capacity\": 0, \
             \"string_capacity\": 0, \"nested_type_name\": \"\"}}, {\"name\": \"y\", \"type\": \
             {\"type_id\": 11, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \
             \"\"}}, {\"name\": \"z\", \"type\": {\"type_id\": 11, \"capacity\": 0, \
             \"string_capacity\": 0, \"nested_type_name\": \"\"}}]}]}"
        ));
        let odometry = referenced("nav_msgs/msg/Odometry").unwrap();
        assert_eq!(
            odometry,
            [
                TIME,
                POINT,
                POSE,
                "geometry_msgs/msg/PoseWithCovariance",
                QUATERNION,
                TWIST,
                "geometry_msgs/msg/TwistWithCovariance",
                VECTOR3,
                HEADER
            ]
        );
    }

    #[test]
    fn dds_type_names_are_the_idl_mangling() {
        assert_eq!(
            dds_type_name("geometry_msgs/msg/Twist"),
            "geometry_msgs::msg::dds_::Twist_"
        );
        assert_eq!(
            dds_type_name("visualization_msgs/msg/MarkerArray"),
            "visualization_msgs::msg::dds_::MarkerArray_"
        );
    }
}
