//! `sensor_msgs`: [`Image`], [`CompressedImage`], [`CameraInfo`] and [`RegionOfInterest`].

use serde::{Deserialize, Serialize};

use super::{Header, ros_message};

/// `sensor_msgs/msg/Image`: an uncompressed image.
///
/// Pixel `(x, y)` starts at byte `y * step + x * bytes_per_pixel` of `data`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Image {
    /// Acquisition time and camera optical frame.
    pub header: Header,
    /// Number of rows, px.
    pub height: u32,
    /// Number of columns, px.
    pub width: u32,
    /// Pixel encoding, e.g. `"mono8"`, `"rgb8"`, `"mono16"`, `"32FC1"`.
    pub encoding: String,
    /// 1 if multi-byte pixel components are big-endian.
    pub is_bigendian: u8,
    /// Row length, bytes.
    pub step: u32,
    /// Pixel data, `step * height` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

ros_message!(
    Image,
    "sensor_msgs/msg/Image",
    "definitions/sensor_msgs__Image.msg",
    [Header],
    |m| 48 + m.header.frame_id.len() + m.encoding.len() + m.data.len()
);

impl Image {
    /// Creates a `mono8` image (one byte per pixel, `step = width`).
    ///
    /// ```
    /// # use gaussloc::msgs::{Header, Image};
    /// let img = Image::mono8(Header::default(), 3, 2, vec![0; 6]);
    /// assert_eq!((img.step, img.encoding.as_str()), (3, "mono8"));
    /// assert!(img.is_consistent());
    /// ```
    pub fn mono8(header: Header, width: u32, height: u32, data: Vec<u8>) -> Self {
        Self::packed(header, width, height, "mono8", 1, data)
    }

    /// Creates an `rgb8` image (three bytes per pixel, `step = 3 * width`).
    pub fn rgb8(header: Header, width: u32, height: u32, data: Vec<u8>) -> Self {
        Self::packed(header, width, height, "rgb8", 3, data)
    }

    /// Creates a little-endian image without row padding: `step = width * bytes_per_pixel`.
    pub fn packed(
        header: Header,
        width: u32,
        height: u32,
        encoding: impl Into<String>,
        bytes_per_pixel: u32,
        data: Vec<u8>,
    ) -> Self {
        Self {
            header,
            height,
            width,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: width.saturating_mul(bytes_per_pixel),
            data,
        }
    }

    /// Whether `data` holds exactly `step * height` bytes.
    pub fn is_consistent(&self) -> bool {
        u64::from(self.step) * u64::from(self.height) == self.data.len() as u64
    }
}

/// `sensor_msgs/msg/CompressedImage`: an image compressed as JPEG or PNG.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Acquisition time and camera optical frame.
    pub header: Header,
    /// Compression format, `"jpeg"` or `"png"` (image_transport also writes e.g. `"mono8; png
    /// compressed "`).
    pub format: String,
    /// The compressed file contents.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

ros_message!(
    CompressedImage,
    "sensor_msgs/msg/CompressedImage",
    "definitions/sensor_msgs__CompressedImage.msg",
    [Header],
    |m| 32 + m.header.frame_id.len() + m.format.len() + m.data.len()
);

/// `sensor_msgs/msg/RegionOfInterest`: a sub-window of an image, px.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost column of the region, px.
    pub x_offset: u32,
    /// Topmost row of the region, px.
    pub y_offset: u32,
    /// Number of rows, px (0 = full image).
    pub height: u32,
    /// Number of columns, px (0 = full image).
    pub width: u32,
    /// Whether the region should be computed from the rectified image.
    pub do_rectify: bool,
}

ros_message!(
    RegionOfInterest,
    "sensor_msgs/msg/RegionOfInterest",
    "definitions/sensor_msgs__RegionOfInterest.msg",
    []
);

/// `sensor_msgs/msg/CameraInfo`: intrinsic calibration of a camera.
///
/// `k` is the row-major 3×3 intrinsic matrix `[fx 0 cx; 0 fy cy; 0 0 1]` (px), `r` the
/// rectification rotation, `p` the row-major 3×4 projection matrix.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Acquisition time and camera optical frame.
    pub header: Header,
    /// Image height the calibration is for, px.
    pub height: u32,
    /// Image width the calibration is for, px.
    pub width: u32,
    /// Distortion model, e.g. `"plumb_bob"` (k1, k2, t1, t2, k3) or `"rational_polynomial"`.
    pub distortion_model: String,
    /// Distortion coefficients of `distortion_model`.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major 3×3.
    pub k: [f64; 9],
    /// Rectification matrix, row-major 3×3.
    pub r: [f64; 9],
    /// Projection matrix, row-major 3×4.
    pub p: [f64; 12],
    /// Horizontal binning factor (0 or 1 = none).
    pub binning_x: u32,
    /// Vertical binning factor (0 or 1 = none).
    pub binning_y: u32,
    /// Region of interest (all zero = full image).
    pub roi: RegionOfInterest,
}

ros_message!(
    CameraInfo,
    "sensor_msgs/msg/CameraInfo",
    "definitions/sensor_msgs__CameraInfo.msg",
    [Header, RegionOfInterest],
    |m| 360 + m.header.frame_id.len() + m.distortion_model.len() + 8 * m.d.len()
);

impl CameraInfo {
    /// A distortion-free pinhole calibration (`plumb_bob` with five zero coefficients,
    /// `r` = identity, `p = [k | 0]`).
    ///
    /// ```
    /// # use gaussloc::msgs::{CameraInfo, Header};
    /// let info = CameraInfo::pinhole(Header::default(), 1920, 1200, 3000.0, 3000.0, 959.5, 599.5);
    /// assert_eq!(info.k[2], 959.5);
    /// assert_eq!(info.p[10], 1.0);
    /// ```
    pub fn pinhole(
        header: Header,
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Self {
        Self {
            header,
            height,
            width,
            distortion_model: "plumb_bob".to_string(),
            d: vec![0.0; 5],
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        }
    }
}
