//! `visualization_msgs`: [`Marker`] (Jazzy layout), [`MarkerArray`], [`UVCoordinate`],
//! [`MeshFile`] and [`ImageMarker`].

use serde::{Deserialize, Serialize};

use super::{ColorRGBA, CompressedImage, Duration, Header, Point, Pose, Vector3, ros_message};

/// `visualization_msgs/msg/UVCoordinate`: a texture coordinate of a `TRIANGLE_LIST` vertex.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UVCoordinate {
    /// Horizontal texture coordinate, `[0, 1]`.
    pub u: f32,
    /// Vertical texture coordinate, `[0, 1]`.
    pub v: f32,
}

ros_message!(
    UVCoordinate,
    "visualization_msgs/msg/UVCoordinate",
    "definitions/visualization_msgs__UVCoordinate.msg",
    []
);

/// `visualization_msgs/msg/MeshFile`: a mesh file embedded in a `MESH_RESOURCE` marker.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MeshFile {
    /// File name; its extension tells the format (e.g. `.stl`, `.dae`).
    pub filename: String,
    /// The file contents.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

ros_message!(
    MeshFile,
    "visualization_msgs/msg/MeshFile",
    "definitions/visualization_msgs__MeshFile.msg",
    [],
    |m| 16 + m.filename.len() + m.data.len()
);

/// `visualization_msgs/msg/Marker` in its Humble/Jazzy layout: a shape for RViz.
///
/// All fields are always serialized, including the texture and mesh ones, even when unused.
/// The default is an `ARROW`, `ADD`, identity orientation, zero scale, transparent black.
///
/// ```
/// # use gaussloc::msgs::{ColorRGBA, Marker, Vector3};
/// let m = Marker {
///     ns: "ellipsoid".into(),
///     r#type: Marker::SPHERE,
///     action: Marker::ADD,
///     scale: Vector3::new(2.0, 1.0, 0.5),
///     color: ColorRGBA::new(0.0, 1.0, 0.0, 0.5),
///     ..Default::default()
/// };
/// assert_eq!(m.r#type, 2);
/// assert_eq!(m.pose.orientation.w, 1.0);
/// ```
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Marker {
    /// Frame and time of the marker.
    pub header: Header,
    /// Namespace; with `id` it identifies the marker.
    pub ns: String,
    /// Identifier within `ns`.
    pub id: i32,
    /// Shape: one of [`Marker::ARROW`] … [`Marker::ARROW_STRIP`].
    pub r#type: i32,
    /// [`Marker::ADD`] (= `MODIFY`), [`Marker::DELETE`] or [`Marker::DELETEALL`].
    pub action: i32,
    /// Pose of the shape in the header frame.
    pub pose: Pose,
    /// Size; for a sphere/cube the full extents along the pose axes, m.
    pub scale: Vector3,
    /// Colour (set `a > 0` to see it).
    pub color: ColorRGBA,
    /// How long the marker stays; zero = forever.
    pub lifetime: Duration,
    /// Whether the marker moves with its frame.
    pub frame_locked: bool,
    /// Points of list/strip types.
    pub points: Vec<Point>,
    /// Per-point colours of list/strip types.
    pub colors: Vec<ColorRGBA>,
    /// Texture URI of a `TRIANGLE_LIST`.
    pub texture_resource: String,
    /// Embedded texture of a `TRIANGLE_LIST`.
    pub texture: CompressedImage,
    /// Per-vertex texture coordinates.
    pub uv_coordinates: Vec<UVCoordinate>,
    /// Text of `TEXT_VIEW_FACING`.
    pub text: String,
    /// Mesh URI of `MESH_RESOURCE`.
    pub mesh_resource: String,
    /// Embedded mesh of `MESH_RESOURCE`.
    pub mesh_file: MeshFile,
    /// Whether to use the mesh's own materials.
    pub mesh_use_embedded_materials: bool,
}

ros_message!(
    Marker,
    "visualization_msgs/msg/Marker",
    "definitions/visualization_msgs__Marker.msg",
    [
        Header,
        Pose,
        Vector3,
        ColorRGBA,
        Duration,
        Point,
        CompressedImage,
        UVCoordinate,
        MeshFile
    ],
    |m| 512
        + 24 * m.points.len()
        + 16 * m.colors.len()
        + 8 * m.uv_coordinates.len()
        + m.texture.data.len()
        + m.mesh_file.data.len()
        + m.text.len()
);

impl Marker {
    /// Shape type: arrow.
    pub const ARROW: i32 = 0;
    /// Shape type: cube.
    pub const CUBE: i32 = 1;
    /// Shape type: sphere (an ellipsoid with unequal `scale`).
    pub const SPHERE: i32 = 2;
    /// Shape type: cylinder.
    pub const CYLINDER: i32 = 3;
    /// Shape type: line strip through `points`.
    pub const LINE_STRIP: i32 = 4;
    /// Shape type: line segments between pairs of `points`.
    pub const LINE_LIST: i32 = 5;
    /// Shape type: a cube at each of `points`.
    pub const CUBE_LIST: i32 = 6;
    /// Shape type: a sphere at each of `points`.
    pub const SPHERE_LIST: i32 = 7;
    /// Shape type: points.
    pub const POINTS: i32 = 8;
    /// Shape type: text facing the viewer.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// Shape type: mesh from `mesh_resource` / `mesh_file`.
    pub const MESH_RESOURCE: i32 = 10;
    /// Shape type: triangles from consecutive triples of `points`.
    pub const TRIANGLE_LIST: i32 = 11;
    /// Shape type: arrow strip (Jazzy and later).
    pub const ARROW_STRIP: i32 = 12;

    /// Action: add or replace the marker.
    pub const ADD: i32 = 0;
    /// Action: same as [`Marker::ADD`].
    pub const MODIFY: i32 = 0;
    /// Action: delete the marker `ns`/`id`.
    pub const DELETE: i32 = 2;
    /// Action: delete all markers (of `ns`, if set).
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/msg/MarkerArray`: several markers at once.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}

ros_message!(
    MarkerArray,
    "visualization_msgs/msg/MarkerArray",
    "definitions/visualization_msgs__MarkerArray.msg",
    [Marker],
    |m| 8 + m
        .markers
        .iter()
        .map(super::RosMessage::encoded_size_hint)
        .sum::<usize>()
);

/// `visualization_msgs/msg/ImageMarker`: a 2-D shape over an image, in pixels (drawn by
/// Foxglove's Image panel over the image of the same stamp).
///
/// Same layout in Humble and Jazzy. The default is a `CIRCLE`, `ADD`, transparent black.
///
/// ```
/// # use gaussloc::msgs::{ColorRGBA, ImageMarker, Point};
/// let m = ImageMarker {
///     r#type: ImageMarker::POLYGON,
///     scale: 2.0,
///     outline_color: ColorRGBA::new(1.0, 0.0, 0.0, 1.0),
///     points: vec![Point::new(0.5, 0.5, 0.0), Point::new(10.5, 0.5, 0.0), Point::new(5.5, 8.5, 0.0)],
///     ..Default::default()
/// };
/// assert_eq!((m.r#type, m.action, m.filled), (3, ImageMarker::ADD, 0));
/// ```
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ImageMarker {
    /// The image's stamp and frame (the viewer matches the marker to the image by stamp).
    pub header: Header,
    /// Namespace; with `id` it identifies the marker.
    pub ns: String,
    /// Identifier within `ns`.
    pub id: i32,
    /// Shape: one of [`ImageMarker::CIRCLE`] … [`ImageMarker::POINTS`].
    pub r#type: i32,
    /// [`ImageMarker::ADD`] or [`ImageMarker::REMOVE`].
    pub action: i32,
    /// Centre of a `CIRCLE`, px (`z` unused).
    pub position: Point,
    /// Diameter of a `CIRCLE`; line width of the other shapes, px.
    pub scale: f32,
    /// Outline colour.
    pub outline_color: ColorRGBA,
    /// Non-zero: fill the shape with `fill_color`.
    pub filled: u8,
    /// Fill colour.
    pub fill_color: ColorRGBA,
    /// How long the marker stays; zero = forever.
    pub lifetime: Duration,
    /// Vertices of `LINE_STRIP`, `LINE_LIST`, `POLYGON` and `POINTS`, px (`z` unused).
    pub points: Vec<Point>,
    /// Per-point (or per-segment) outline colours; empty = `outline_color` throughout.
    pub outline_colors: Vec<ColorRGBA>,
}

ros_message!(
    ImageMarker,
    "visualization_msgs/msg/ImageMarker",
    "definitions/visualization_msgs__ImageMarker.msg",
    [Header, Point, ColorRGBA, Duration],
    |m| 192
        + m.header.frame_id.len()
        + m.ns.len()
        + 24 * m.points.len()
        + 16 * m.outline_colors.len()
);

impl ImageMarker {
    /// Shape type: a circle of diameter `scale` at `position`.
    pub const CIRCLE: i32 = 0;
    /// Shape type: a line through `points`.
    pub const LINE_STRIP: i32 = 1;
    /// Shape type: line segments between pairs of `points`.
    pub const LINE_LIST: i32 = 2;
    /// Shape type: the closed polygon through `points`.
    pub const POLYGON: i32 = 3;
    /// Shape type: points.
    pub const POINTS: i32 = 4;

    /// Action: add or replace the marker `ns`/`id`.
    pub const ADD: i32 = 0;
    /// Action: remove the marker `ns`/`id`.
    pub const REMOVE: i32 = 1;
}
