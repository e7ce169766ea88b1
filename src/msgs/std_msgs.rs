//! `std_msgs`: [`Header`] and [`ColorRGBA`].

use serde::{Deserialize, Serialize};

use super::{Time, ros_message};

/// `std_msgs/msg/Header`: acquisition time and coordinate frame of the data in a message.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time of the data (for an image: when it was captured).
    pub stamp: Time,
    /// Coordinate frame the data is expressed in (for an image: the camera's optical frame).
    pub frame_id: String,
}

ros_message!(
    Header,
    "std_msgs/msg/Header",
    "definitions/std_msgs__Header.msg",
    [Time],
    |m| 16 + m.frame_id.len()
);

impl Header {
    /// Creates a header.
    ///
    /// ```
    /// # use gaussloc::msgs::{Header, Time};
    /// let h = Header::new(Time::from_nanos(5), "camera_optical");
    /// assert_eq!(h.frame_id, "camera_optical");
    /// ```
    pub fn new(stamp: Time, frame_id: impl Into<String>) -> Self {
        Self {
            stamp,
            frame_id: frame_id.into(),
        }
    }
}

/// `std_msgs/msg/ColorRGBA`: a colour, each component in `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ColorRGBA {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity (0 is invisible in RViz).
    pub a: f32,
}

ros_message!(
    ColorRGBA,
    "std_msgs/msg/ColorRGBA",
    "definitions/std_msgs__ColorRGBA.msg",
    []
);

impl ColorRGBA {
    /// Creates a colour.
    pub const fn new(r: f32, g: f32, b: f32, a: f32) -> Self {
        Self { r, g, b, a }
    }
}
