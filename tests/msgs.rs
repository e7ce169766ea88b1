//! Message layer tests: golden CDR bytes from rosbags, round trips, and a field-by-field check of
//! every Rust struct against its `.msg` definition.

use std::{f64::consts::FRAC_1_SQRT_2, fmt, path::Path};

use gaussloc::msgs::*;
use serde::{Serialize, ser};

// ---------------------------------------------------------------------------------------------
// Fixture instances; mirror of `instances()` in tests/python/make_cdr_fixtures.py.
// ---------------------------------------------------------------------------------------------

fn time() -> Time {
    Time::new(1_700_000_000, 123_456_789)
}

fn header(frame: &str) -> Header {
    Header::new(time(), frame)
}

fn pose() -> Pose {
    Pose {
        position: Point::new(1.0, 2.0, 3.0),
        orientation: Quaternion::new(0.0, 0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2),
    }
}

fn pose_with_covariance() -> PoseWithCovariance {
    PoseWithCovariance {
        pose: pose(),
        covariance: std::array::from_fn(|i| i as f64 * 0.25 - 4.0),
    }
}

fn color() -> ColorRGBA {
    ColorRGBA::new(0.25, 0.5, 0.75, 1.0)
}

fn marker(id: i32, action: i32) -> Marker {
    Marker {
        header: header("world"),
        ns: "gaussloc".into(),
        id,
        r#type: Marker::SPHERE,
        action,
        pose: pose(),
        scale: Vector3::new(2.0, 1.0, 0.5),
        color: ColorRGBA::new(0.0, 1.0, 0.0, 0.5),
        lifetime: Duration::new(1, 500_000_000),
        frame_locked: true,
        points: vec![Point::new(1.0, 2.0, 3.0), Point::new(-1.0, -2.0, -3.0)],
        colors: vec![color()],
        texture_resource: String::new(),
        texture: CompressedImage {
            header: header("tex"),
            format: "jpeg".into(),
            data: vec![0xff, 0xd8, 0xff],
        },
        uv_coordinates: vec![UVCoordinate { u: 0.25, v: 0.75 }],
        text: "target".into(),
        mesh_resource: "package://gaussloc/mesh.stl".into(),
        mesh_file: MeshFile {
            filename: "m.stl".into(),
            data: b"abc".to_vec(),
        },
        mesh_use_embedded_materials: true,
    }
}

fn image() -> Image {
    Image {
        header: header("cam"),
        height: 3,
        width: 5,
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: 5,
        data: (0..15u32).map(|i| ((i * 17) % 256) as u8).collect(),
    }
}

fn compressed_image() -> CompressedImage {
    CompressedImage {
        header: header("cam"),
        format: "png".into(),
        data: b"\x89PNG\r\n\x1a\n\x00\x01\x02".to_vec(),
    }
}

fn camera_info() -> CameraInfo {
    CameraInfo {
        header: header("cam"),
        height: 480,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![-0.25, 0.125, 0.001, -0.002, 0.0],
        k: [500.0, 0.0, 319.5, 0.0, 501.0, 239.5, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            500.0, 0.0, 319.5, 0.0, 0.0, 501.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 1,
        binning_y: 2,
        roi: RegionOfInterest {
            x_offset: 10,
            y_offset: 20,
            height: 100,
            width: 200,
            do_rectify: true,
        },
    }
}

fn roi() -> RegionOfInterest {
    RegionOfInterest {
        x_offset: 1,
        y_offset: 2,
        height: 3,
        width: 4,
        do_rectify: true,
    }
}

fn ellipse() -> GaussianEllipse {
    GaussianEllipse {
        header: header("cam"),
        mean: [320.25, 240.5],
        covariance: [16.0, 2.0, 2.0, 9.0],
        semi_major: 4.2,
        semi_minor: 2.9,
        angle: 0.3,
        confidence: 0.95,
        truncated: true,
        image_width: 640,
        image_height: 480,
    }
}

fn ellipsoid() -> EllipsoidEstimate {
    EllipsoidEstimate {
        header: header("world"),
        pose: pose(),
        semi_axes: Vector3::new(1.5, 1.0, 0.5),
        num_views: 4,
        position_covariance: [0.01, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.03],
        orientation_covariance: [0.0025, 0.0005, 0.0, 0.0005, 0.004, 0.0, 0.0, 0.0, 0.25],
        residual: 0.75,
        baseline_angle: 0.5,
    }
}

fn diagnostic_status() -> DiagnosticStatus {
    DiagnosticStatus {
        level: DiagnosticStatus::WARN,
        name: "gaussloc: pipeline".into(),
        message: "2 of 10 frames failed".into(),
        hardware_id: "cam".into(),
        values: vec![
            KeyValue::new("frames failed", "2"),
            KeyValue::new("model", "models/gaussloc.onnx"),
        ],
    }
}

fn diagnostic_array() -> DiagnosticArray {
    DiagnosticArray {
        header: header(""),
        status: vec![
            diagnostic_status(),
            DiagnosticStatus {
                level: DiagnosticStatus::OK,
                name: "gaussloc: ellipsoid".into(),
                values: vec![KeyValue::new("views in window", "")],
                ..Default::default()
            },
        ],
    }
}

fn inactive() -> State {
    State {
        id: 2,
        label: "inactive".into(),
    }
}

fn activating() -> State {
    State {
        id: 13,
        label: "activating".into(),
    }
}

fn activate() -> Transition {
    Transition {
        id: 3,
        label: "activate".into(),
    }
}

fn transform() -> Transform {
    Transform {
        translation: Vector3::new(0.5, -1.25, 10.0),
        rotation: Quaternion::new(0.5, -0.5, 0.5, 0.5),
    }
}

fn transform_stamped() -> TransformStamped {
    TransformStamped {
        header: header("target"),
        child_frame_id: "camera_optical".into(),
        transform: transform(),
    }
}

/// Runs `$check::<T>(instance)` for one instance of every message type.
macro_rules! for_every_type {
    ($check:ident) => {{
        $check(&time());
        $check(&Duration::new(-2, 500_000_000));
        $check(&header("camera_optical"));
        $check(&color());
        $check(&image());
        $check(&compressed_image());
        $check(&camera_info());
        $check(&roi());
        $check(&Point::new(1.5, -2.25, 3.0e8));
        $check(&Quaternion::new(0.5, -0.5, 0.5, 0.5));
        $check(&pose());
        $check(&PoseStamped {
            header: header("world"),
            pose: pose(),
        });
        $check(&pose_with_covariance());
        $check(&PoseWithCovarianceStamped {
            header: header("world"),
            pose: pose_with_covariance(),
        });
        $check(&Vector3::new(0.1, 0.2, 0.3));
        $check(&UVCoordinate { u: 0.25, v: 0.75 });
        $check(&MeshFile {
            filename: "target.stl".into(),
            data: b"solid x\n".to_vec(),
        });
        $check(&marker(7, Marker::ADD));
        $check(&MarkerArray {
            markers: vec![marker(7, Marker::ADD), marker(8, Marker::DELETE)],
        });
        $check(&ellipse());
        $check(&ellipsoid());
        $check(&KeyValue::new("frames failed", "2"));
        $check(&diagnostic_status());
        $check(&diagnostic_array());
        $check(&inactive());
        $check(&activate());
        $check(&TransitionDescription {
            transition: activate(),
            start_state: inactive(),
            goal_state: activating(),
        });
        $check(&BondStatus {
            header: header(""),
            id: "gaussloc".into(),
            instance_id: "0b5c2f4e-9d3a-4c1e-8f7a-2d6b1e9c4a70".into(),
            active: true,
            heartbeat_timeout: 4.0,
            heartbeat_period: 0.1,
        });
        $check(&transform());
        $check(&transform_stamped());
        $check(&TFMessage {
            transforms: vec![
                transform_stamped(),
                TransformStamped {
                    header: header("chaser"),
                    child_frame_id: "camera".into(),
                    transform: Transform {
                        translation: Vector3::new(0.1, 0.2, 0.3),
                        rotation: Quaternion::IDENTITY,
                    },
                },
            ],
        });
        $check(&ImageMarker {
            header: header("camera_optical"),
            ns: "gaussloc".into(),
            id: 3,
            r#type: ImageMarker::POLYGON,
            action: ImageMarker::ADD,
            position: Point::new(240.5, 150.5, 0.0),
            scale: 2.0,
            outline_color: ColorRGBA::new(1.0, 0.25, 0.25, 1.0),
            filled: 1,
            fill_color: ColorRGBA::new(1.0, 0.25, 0.25, 0.125),
            lifetime: Duration::new(0, 250_000_000),
            points: vec![
                Point::new(260.5, 150.5, 0.0),
                Point::new(240.5, 162.5, 0.0),
                Point::new(220.5, 150.5, 0.0),
            ],
            outline_colors: vec![color()],
        });
        let point2d = Point2D {
            x: 240.5,
            y: -150.25,
        };
        let pose2d = Pose2D {
            position: point2d,
            theta: 0.5,
        };
        let bbox = BoundingBox2D {
            center: pose2d,
            size_x: 40.0,
            size_y: 12.5,
        };
        let hypothesis = ObjectHypothesis {
            class_id: "target".into(),
            score: 0.875,
        };
        let hypothesis_with_pose = ObjectHypothesisWithPose {
            hypothesis: hypothesis.clone(),
            pose: pose_with_covariance(),
        };
        let detection = Detection2D {
            header: header("camera_optical"),
            results: vec![hypothesis_with_pose.clone(), hypothesis_with_pose.clone()],
            bbox,
            id: "7".into(),
        };
        $check(&point2d);
        $check(&pose2d);
        $check(&bbox);
        $check(&hypothesis);
        $check(&hypothesis_with_pose);
        $check(&detection);
        $check(&Detection2DArray {
            header: header("camera_optical"),
            detections: vec![
                detection.clone(),
                Detection2D {
                    header: header(""),
                    results: vec![hypothesis_with_pose],
                    bbox,
                    id: String::new(),
                },
            ],
        });
        $check(&TransitionEvent {
            timestamp: 1_765_432_100_123_456_789,
            transition: activate(),
            start_state: inactive(),
            goal_state: activating(),
        });
    }};
}

fn fixture_path(type_name: &str) -> std::path::PathBuf {
    let mut parts = type_name.split('/');
    let pkg = parts.next().unwrap();
    let name = parts.nth(1).unwrap();
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/cdr")
        .join(format!("{pkg}__{name}.cdr"))
}

// ---------------------------------------------------------------------------------------------
// Golden bytes and round trips
// ---------------------------------------------------------------------------------------------

fn check_golden<T: RosMessage + fmt::Debug + PartialEq>(msg: &T) {
    let path = fixture_path(T::TYPE_NAME);
    let golden = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e}; run tests/python/make_cdr_fixtures.py",
            path.display()
        )
    });
    let ours = encode(msg);
    assert_eq!(
        ours,
        golden,
        "{}: Rust CDR differs from rosbags' ({})",
        T::TYPE_NAME,
        path.display()
    );
    assert_eq!(&decode::<T>(&golden).unwrap(), msg, "{}", T::TYPE_NAME);
}

#[test]
fn encoding_matches_rosbags_golden_bytes() {
    for_every_type!(check_golden);
}

#[test]
fn every_fixture_is_checked() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cdr");
    let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    on_disk.sort();
    let mut expected: Vec<String> = all_descriptors()
        .iter()
        .map(|d| format!("{}__{}.cdr", d.package(), d.name()))
        .collect();
    expected.sort();
    assert_eq!(on_disk, expected);
}

fn check_round_trip<T: RosMessage + fmt::Debug + PartialEq>(msg: &T) {
    let bytes = encode(msg);
    assert_eq!(&bytes[..4], &CDR_LE_HEADER);
    assert_eq!(&decode::<T>(&bytes).unwrap(), msg, "{} LE", T::TYPE_NAME);
    let be = encode_big_endian(msg).unwrap();
    assert_eq!(&decode::<T>(&be).unwrap(), msg, "{} BE", T::TYPE_NAME);
    // Default instances round-trip too.
    let bytes = try_encode(msg).unwrap();
    assert_eq!(bytes, encode(msg));
    // Every strict prefix of the body fails cleanly (no panic).
    for cut in 0..bytes.len() {
        let _ = decode::<T>(&bytes[..cut]);
    }
}

#[test]
fn every_type_round_trips_little_and_big_endian() {
    for_every_type!(check_round_trip);
}

#[test]
fn default_instances_round_trip() {
    fn check<T: RosMessage + fmt::Debug + PartialEq + Default>(_: &T) {
        let d = T::default();
        assert_eq!(decode::<T>(&encode(&d)).unwrap(), d, "{}", T::TYPE_NAME);
    }
    for_every_type!(check);
}

#[test]
fn known_layouts_from_the_reference() {
    // Image with stamp (1, 2), frame "cam", 2x3 mono8.
    let img = Image {
        header: Header::new(Time::new(1, 2), "cam"),
        height: 2,
        width: 3,
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: 3,
        data: vec![1, 2, 3, 4, 5, 6],
    };
    let b = encode(&img);
    assert_eq!(b[4 + 34], 0, "is_bigendian at body offset 34");
    assert_eq!(&b[4 + 36..4 + 40], &3u32.to_le_bytes(), "step aligned to 4");
    assert_eq!(&b[4 + 40..4 + 44], &6u32.to_le_bytes());
    assert_eq!(&b[4 + 44..], &[1, 2, 3, 4, 5, 6]);
    let info = CameraInfo::pinhole(
        Header::new(Time::new(1, 2), "cam"),
        640,
        480,
        1.0,
        1.0,
        1.0,
        1.0,
    );
    assert_eq!(encode(&info).len(), 357);
    let pose = PoseStamped {
        header: Header::new(Time::new(1, 2), "cam"),
        ..Default::default()
    };
    assert_eq!(encode(&pose).len(), 76);
    // float64[36] is a fixed array: 36 doubles, no count (serde derives stop at 32).
    let with_cov = PoseWithCovarianceStamped {
        header: pose.header.clone(),
        ..Default::default()
    };
    assert_eq!(encode(&with_cov).len(), 364);
    assert_eq!(Marker::SPHERE, 2);
    assert_eq!(Marker::ADD, 0);
    assert_eq!(Marker::DELETEALL, 3);
    assert_eq!(Marker::ARROW_STRIP, 12);
    assert_eq!(
        (
            ImageMarker::CIRCLE,
            ImageMarker::POLYGON,
            ImageMarker::POINTS
        ),
        (0, 3, 4)
    );
    assert_eq!((ImageMarker::ADD, ImageMarker::REMOVE), (0, 1));
}

#[test]
fn garbage_never_panics() {
    // A deterministic pseudo-random byte soup behind a valid header.
    let mut state = 0x1234_5678_u32;
    for len in 0..300 {
        let mut bytes = vec![0, 1, 0, 0];
        for _ in 0..len {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            bytes.push((state >> 24) as u8);
        }
        let _ = decode::<Marker>(&bytes);
        let _ = decode::<ImageMarker>(&bytes);
        let _ = decode::<Detection2DArray>(&bytes);
        let _ = decode::<MarkerArray>(&bytes);
        let _ = decode::<CameraInfo>(&bytes);
        let _ = decode::<Image>(&bytes);
        let _ = decode::<GaussianEllipse>(&bytes);
        let _ = decode::<PoseWithCovarianceStamped>(&bytes);
    }
    // A sequence length far beyond the input is an error, not an allocation.
    let mut bytes = vec![0, 1, 0, 0];
    bytes.extend_from_slice(&u32::MAX.to_le_bytes());
    assert!(decode::<MarkerArray>(&bytes).is_err());
}

#[test]
fn gaussloc_definitions_are_the_msg_files() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (desc, file) in [
        (GaussianEllipse::DESCRIPTOR, "msg/msg/GaussianEllipse.msg"),
        (
            EllipsoidEstimate::DESCRIPTOR,
            "msg/msg/EllipsoidEstimate.msg",
        ),
    ] {
        let text = std::fs::read_to_string(root.join(file)).unwrap();
        assert_eq!(desc.text, text, "{file}");
    }
    let def = GaussianEllipse::definition();
    assert!(def.starts_with(GaussianEllipse::DESCRIPTOR.text.trim_end()));
    assert!(def.contains(
        "\n================================================================================\nMSG: std_msgs/msg/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    ));
    assert!(def.ends_with("MSG: builtin_interfaces/msg/Time\nint32 sec\nuint32 nanosec\n"));
    let package = std::fs::read_to_string(root.join("msg/package.xml")).unwrap();
    for needle in [
        "<package format=\"3\">",
        "<name>gaussloc_msgs</name>",
        "<buildtool_depend>ament_cmake</buildtool_depend>",
        "<buildtool_depend>rosidl_default_generators</buildtool_depend>",
        "<depend>std_msgs</depend>",
        "<depend>geometry_msgs</depend>",
        "<exec_depend>rosidl_default_runtime</exec_depend>",
        "<member_of_group>rosidl_interface_packages</member_of_group>",
    ] {
        assert!(package.contains(needle), "package.xml lacks {needle}");
    }
    let cmake = std::fs::read_to_string(root.join("msg/CMakeLists.txt")).unwrap();
    assert!(cmake.contains("DEPENDENCIES std_msgs geometry_msgs"));
    assert!(cmake.contains("\"msg/GaussianEllipse.msg\""));
    assert!(cmake.contains("\"msg/EllipsoidEstimate.msg\""));
}

// ---------------------------------------------------------------------------------------------
// Field-by-field check against the .msg definitions, through a serde Serializer that records the
// shape of a value instead of encoding it.
// ---------------------------------------------------------------------------------------------

/// The shape of a serialized value.
#[derive(Debug, Clone, PartialEq)]
enum Shape {
    Prim(&'static str),
    Bytes,
    Array(Box<Shape>, usize),
    Seq(Option<Box<Shape>>),
    Struct(&'static str, Vec<(&'static str, Shape)>),
}

#[derive(Debug)]
struct ShapeError(String);

impl fmt::Display for ShapeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for ShapeError {}
impl ser::Error for ShapeError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Self(msg.to_string())
    }
}

struct ShapeOf;

struct Collect {
    name: &'static str,
    fields: Vec<(&'static str, Shape)>,
    elements: Vec<Shape>,
    tuple: bool,
}

fn unsupported<T>(what: &str) -> Result<T, ShapeError> {
    Err(ShapeError(format!("{what} is not a ROS type")))
}

impl ser::Serializer for ShapeOf {
    type Ok = Shape;
    type Error = ShapeError;
    type SerializeSeq = Collect;
    type SerializeTuple = Collect;
    type SerializeTupleStruct = Collect;
    type SerializeTupleVariant = ser::Impossible<Shape, ShapeError>;
    type SerializeMap = ser::Impossible<Shape, ShapeError>;
    type SerializeStruct = Collect;
    type SerializeStructVariant = ser::Impossible<Shape, ShapeError>;

    fn serialize_bool(self, _: bool) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("bool"))
    }
    fn serialize_i8(self, _: i8) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("int8"))
    }
    fn serialize_i16(self, _: i16) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("int16"))
    }
    fn serialize_i32(self, _: i32) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("int32"))
    }
    fn serialize_i64(self, _: i64) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("int64"))
    }
    fn serialize_u8(self, _: u8) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("uint8"))
    }
    fn serialize_u16(self, _: u16) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("uint16"))
    }
    fn serialize_u32(self, _: u32) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("uint32"))
    }
    fn serialize_u64(self, _: u64) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("uint64"))
    }
    fn serialize_f32(self, _: f32) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("float32"))
    }
    fn serialize_f64(self, _: f64) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("float64"))
    }
    fn serialize_char(self, _: char) -> Result<Shape, ShapeError> {
        unsupported("char")
    }
    fn serialize_str(self, _: &str) -> Result<Shape, ShapeError> {
        Ok(Shape::Prim("string"))
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<Shape, ShapeError> {
        Ok(Shape::Bytes)
    }
    fn serialize_none(self) -> Result<Shape, ShapeError> {
        unsupported("Option")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<Shape, ShapeError> {
        unsupported("Option")
    }
    fn serialize_unit(self) -> Result<Shape, ShapeError> {
        unsupported("()")
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<Shape, ShapeError> {
        unsupported("unit struct")
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
    ) -> Result<Shape, ShapeError> {
        unsupported("enum")
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<Shape, ShapeError> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<Shape, ShapeError> {
        unsupported("enum")
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Collect, ShapeError> {
        Ok(Collect::new("", false))
    }
    fn serialize_tuple(self, _: usize) -> Result<Collect, ShapeError> {
        Ok(Collect::new("", true))
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Collect, ShapeError> {
        Ok(Collect::new("", true))
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, ShapeError> {
        unsupported("enum")
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, ShapeError> {
        unsupported("map")
    }
    fn serialize_struct(self, name: &'static str, _: usize) -> Result<Collect, ShapeError> {
        Ok(Collect::new(name, false))
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, ShapeError> {
        unsupported("enum")
    }
}

impl Collect {
    fn new(name: &'static str, tuple: bool) -> Self {
        Self {
            name,
            fields: Vec::new(),
            elements: Vec::new(),
            tuple,
        }
    }
    fn finish_elements(self) -> Result<Shape, ShapeError> {
        let first = self.elements.first().cloned();
        if self.elements.iter().any(|e| Some(e) != first.as_ref()) {
            return unsupported("heterogeneous sequence");
        }
        Ok(if self.tuple {
            Shape::Array(
                Box::new(first.unwrap_or(Shape::Prim("?"))),
                self.elements.len(),
            )
        } else {
            Shape::Seq(first.map(Box::new))
        })
    }
}

impl ser::SerializeSeq for Collect {
    type Ok = Shape;
    type Error = ShapeError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, v: &T) -> Result<(), ShapeError> {
        self.elements.push(v.serialize(ShapeOf)?);
        Ok(())
    }
    fn end(self) -> Result<Shape, ShapeError> {
        self.finish_elements()
    }
}

impl ser::SerializeTuple for Collect {
    type Ok = Shape;
    type Error = ShapeError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, v: &T) -> Result<(), ShapeError> {
        self.elements.push(v.serialize(ShapeOf)?);
        Ok(())
    }
    fn end(self) -> Result<Shape, ShapeError> {
        self.finish_elements()
    }
}

impl ser::SerializeTupleStruct for Collect {
    type Ok = Shape;
    type Error = ShapeError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, v: &T) -> Result<(), ShapeError> {
        self.elements.push(v.serialize(ShapeOf)?);
        Ok(())
    }
    fn end(self) -> Result<Shape, ShapeError> {
        self.finish_elements()
    }
}

impl ser::SerializeStruct for Collect {
    type Ok = Shape;
    type Error = ShapeError;
    fn serialize_field<T: ?Sized + Serialize>(
        &mut self,
        key: &'static str,
        v: &T,
    ) -> Result<(), ShapeError> {
        self.fields.push((key, v.serialize(ShapeOf)?));
        Ok(())
    }
    fn end(self) -> Result<Shape, ShapeError> {
        Ok(Shape::Struct(self.name, self.fields))
    }
}

/// The (type, name) field lines of a `.msg` text: comments, blank lines and constants dropped.
fn msg_fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .filter_map(|l| {
            let mut tokens = l.split_whitespace();
            let ty = tokens.next()?;
            let name = tokens.next()?;
            // `int32 ARROW=0` or `int32 ARROW = 0` are constants.
            if name.contains('=') || tokens.next() == Some("=") {
                return None;
            }
            Some((ty.to_string(), name.to_string()))
        })
        .collect()
}

/// Whether a Rust shape matches a `.msg` type string.
fn shape_matches(ty: &str, shape: &Shape) -> bool {
    if ty == "uint8[]" || ty == "byte[]" {
        return *shape == Shape::Bytes;
    }
    if let Some(open) = ty.find('[') {
        let (base, rest) = ty.split_at(open);
        let len = rest.trim_start_matches('[').trim_end_matches(']');
        return match (len, shape) {
            ("", Shape::Seq(Some(elem))) => shape_matches(base, elem),
            ("", Shape::Seq(None)) => false, // instances must have non-empty sequences
            (n, Shape::Array(elem, m)) => n.parse() == Ok(*m) && shape_matches(base, elem),
            _ => false,
        };
    }
    match shape {
        // ROS 2 maps `byte` to an octet, as `uint8`.
        Shape::Prim(p) => *p == ty || (ty == "byte" && *p == "uint8"),
        Shape::Struct(name, _) => ty.rsplit('/').next() == Some(name),
        _ => false,
    }
}

fn check_fields<T: RosMessage>(msg: &T) {
    let shape = msg.serialize(ShapeOf).unwrap();
    let Shape::Struct(rust_name, fields) = shape else {
        panic!("{} does not serialize as a struct", T::TYPE_NAME);
    };
    assert_eq!(
        Some(rust_name),
        T::TYPE_NAME.rsplit('/').next(),
        "Rust struct name"
    );
    let msg_fields = msg_fields(T::DESCRIPTOR.text);
    let rust: Vec<&str> = fields.iter().map(|(n, _)| *n).collect();
    let ros: Vec<&str> = msg_fields.iter().map(|(_, n)| n.as_str()).collect();
    // `type` is a Rust keyword: the field is `r#type`, which serde names "type".
    assert_eq!(
        rust,
        ros,
        "{}: field names/order differ from the .msg",
        T::TYPE_NAME
    );
    for ((name, shape), (ty, _)) in fields.iter().zip(&msg_fields) {
        assert!(
            shape_matches(ty, shape),
            "{}.{name}: Rust {shape:?} does not match .msg type {ty}",
            T::TYPE_NAME
        );
    }
}

#[test]
fn rust_structs_match_msg_definitions() {
    for_every_type!(check_fields);
}

#[test]
fn msg_field_parser_handles_comments_and_constants() {
    let text =
        "# comment\nint32 A=1\nint32 B = 2\nfloat64 x 0 # default\n\nstring name  # trailing\n";
    assert_eq!(
        msg_fields(text),
        [
            ("float64".to_string(), "x".to_string()),
            ("string".to_string(), "name".to_string())
        ]
    );
}

#[test]
fn ellipse_from_gaussian() {
    let e = GaussianEllipse::from_gaussian(
        header("cam"),
        [10.0, 5.0],
        [9.0, 0.0, 0.0, 100.0],
        0.5,
        64,
        64,
    );
    assert!((e.semi_major - 10.0).abs() < 1e-12);
    assert!((e.semi_minor - 3.0).abs() < 1e-12);
    assert!((e.angle - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert!(e.truncated, "y extent 5 ± 10 leaves the image");
    let diag = GaussianEllipse::from_gaussian(
        header("cam"),
        [32.0, 32.0],
        [2.0, 1.0, 1.0, 2.0],
        1.0,
        64,
        64,
    );
    assert!((diag.angle - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    assert!((diag.semi_major - 3f64.sqrt()).abs() < 1e-12);
    assert!(!diag.truncated);
    let anti = GaussianEllipse::from_gaussian(
        header("cam"),
        [32.0, 32.0],
        [2.0, -1.0, -1.0, 2.0],
        1.0,
        64,
        64,
    );
    assert!((anti.angle + std::f64::consts::FRAC_PI_4).abs() < 1e-12);
}
