//! ROS 2 message types, their `.msg` definitions and CDR encoding.
//!
//! Every message is a plain serde struct whose fields are in the exact order of its `.msg` file,
//! so that [`cdr_encoding`] (the serializer that RustDDS and ros2-client use) produces the same
//! bytes as any ROS 2 middleware. One module per ROS package:
//!
//! | module | messages |
//! |---|---|
//! | [`builtin_interfaces`] | [`Time`], [`Duration`] |
//! | [`std_msgs`] | [`Header`], [`ColorRGBA`] |
//! | [`sensor_msgs`] | [`Image`], [`CompressedImage`], [`CameraInfo`], [`RegionOfInterest`] |
//! | [`geometry_msgs`] | [`Point`], [`Quaternion`], [`Pose`], [`PoseStamped`], [`PoseWithCovariance`], [`PoseWithCovarianceStamped`], [`Vector3`], [`Transform`], [`TransformStamped`] |
//! | [`tf2_msgs`] | [`TFMessage`] (`/tf`, `/tf_static`) |
//! | [`vision_msgs`] | [`Detection2DArray`], [`Detection2D`], [`ObjectHypothesisWithPose`], [`ObjectHypothesis`], [`BoundingBox2D`], [`Pose2D`], [`Point2D`] |
//! | [`diagnostic_msgs`] | [`DiagnosticArray`], [`DiagnosticStatus`], [`KeyValue`] |
//! | [`visualization_msgs`] | [`Marker`], [`MarkerArray`], [`UVCoordinate`], [`MeshFile`], [`ImageMarker`] |
//! | [`lifecycle_msgs`] | [`State`], [`Transition`], [`TransitionDescription`], [`TransitionEvent`], and the lifecycle services' halves |
//! | [`bond`] | [`BondStatus`] (the heartbeat Nav2's lifecycle manager waits for) |
//! | [`std_srvs`] | [`SetBoolRequest`], [`SetBoolResponse`], [`TriggerRequest`], [`TriggerResponse`] (services, not recorded) |
//! | [`gaussloc_msgs`] | [`GaussianEllipse`], [`EllipsoidEstimate`] (our own package, `msg/`) |
//!
//! Each type implements [`RosMessage`], which carries the ROS type name and the full
//! rosbag2-style `ros2msg` definition used as MCAP schema.
//!
//! The wire format is XCDR1 with the 4-byte RTPS encapsulation header in front, as in a DDS
//! `SerializedPayload` and in rosbag2 MCAP files: [`encode`] writes `00 01 00 00` (CDR_LE) and
//! the body, [`decode`] accepts CDR_LE and CDR_BE.
//!
//! ```
//! use gaussloc::msgs::{decode, encode, Header, Time, PoseStamped, RosMessage};
//!
//! let msg = PoseStamped { header: Header::new(Time::new(1, 2), "cam"), ..Default::default() };
//! let bytes = encode(&msg);
//! assert_eq!(&bytes[..4], &[0x00, 0x01, 0x00, 0x00]);
//! assert_eq!(bytes.len(), 76);
//! assert_eq!(decode::<PoseStamped>(&bytes).unwrap(), msg);
//! assert_eq!(PoseStamped::TYPE_NAME, "geometry_msgs/msg/PoseStamped");
//! ```

use byteorder::{BigEndian, LittleEndian};
use serde::{Serialize, de::DeserializeOwned};

pub mod bond;
pub mod builtin_interfaces;
pub mod diagnostic_msgs;
pub mod gaussloc_msgs;
pub mod geometry_msgs;
pub mod lifecycle_msgs;
pub mod sensor_msgs;
pub mod std_msgs;
pub mod std_srvs;
pub mod tf2_msgs;
pub mod vision_msgs;
pub mod visualization_msgs;

pub use bond::Status as BondStatus;
pub use builtin_interfaces::{Duration, Time};
pub use diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
pub use gaussloc_msgs::{EllipsoidEstimate, GaussianEllipse};
pub use geometry_msgs::{
    Point, Pose, PoseStamped, PoseWithCovariance, PoseWithCovarianceStamped, Quaternion, Transform,
    TransformStamped, Vector3,
};
pub use lifecycle_msgs::{
    ChangeStateRequest, ChangeStateResponse, EmptyRequest, GetAvailableStatesResponse,
    GetAvailableTransitionsResponse, GetStateResponse, State, Transition, TransitionDescription,
    TransitionEvent,
};
pub use sensor_msgs::{CameraInfo, CompressedImage, Image, RegionOfInterest};
pub use std_msgs::{ColorRGBA, Header};
pub use std_srvs::{SetBoolRequest, SetBoolResponse, TriggerRequest, TriggerResponse};
pub use tf2_msgs::TFMessage;
pub use vision_msgs::{
    BoundingBox2D, Detection2D, Detection2DArray, ObjectHypothesis, ObjectHypothesisWithPose,
    Point2D, Pose2D,
};
pub use visualization_msgs::{ImageMarker, Marker, MarkerArray, MeshFile, UVCoordinate};

/// The encapsulation header written by [`encode`]: representation `CDR_LE`, options 0.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// The encapsulation header of a big-endian payload: representation `CDR_BE`, options 0.
pub const CDR_BE_HEADER: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// The line that separates the definitions of dependencies in a `ros2msg` schema (80 `=`).
pub const DEFINITION_SEPARATOR: &str =
    "================================================================================";

/// Errors of CDR encoding and decoding.
#[derive(Debug, thiserror::Error)]
pub enum MsgError {
    /// The payload cannot even hold the 4-byte encapsulation header.
    #[error("CDR payload of {len} bytes is shorter than the 4-byte encapsulation header")]
    TooShort {
        /// Length of the payload, bytes.
        len: usize,
    },
    /// The encapsulation header names a representation other than CDR_LE / CDR_BE
    /// (for example XCDR2 or a parameter list).
    #[error(
        "unsupported CDR encapsulation {:02x} {:02x} (only CDR_BE 00 00 and CDR_LE 00 01 are supported)",
        .id[0], .id[1]
    )]
    UnsupportedEncapsulation {
        /// The first two bytes of the payload (the representation identifier).
        id: [u8; 2],
    },
    /// The CDR body does not decode as the requested type.
    #[error("cannot decode CDR body as {type_name}: {source}")]
    Decode {
        /// Rust type that was requested.
        type_name: &'static str,
        /// The error reported by the CDR deserializer.
        #[source]
        source: cdr_encoding::Error,
    },
    /// A value could not be serialized (only possible for types that are not ROS messages,
    /// e.g. maps or `char`s).
    #[error("cannot encode {type_name} as CDR: {source}")]
    Encode {
        /// Rust type that was serialized.
        type_name: &'static str,
        /// The error reported by the CDR serializer.
        #[source]
        source: cdr_encoding::Error,
    },
}

/// Static description of one ROS message type: its name, its own `.msg` text and the message
/// types its fields use.
///
/// The descriptors form a tree that [`MessageDescriptor::full_definition`] walks to produce the
/// concatenated definition that rosbag2 stores as MCAP schema.
#[derive(Debug)]
pub struct MessageDescriptor {
    /// Full ROS type name, `pkg/msg/Name`.
    pub type_name: &'static str,
    /// The `.msg` text of this type alone.
    pub text: &'static str,
    /// Message types used by the fields, in field order (each listed once).
    pub dependencies: &'static [&'static MessageDescriptor],
}

impl MessageDescriptor {
    /// The `ros2msg` definition with all dependencies, as rosbag2 writes it: this type's text
    /// first, then for every dependency (each once, depth-first in field order) a line of 80
    /// `=`, a line `MSG: pkg/msg/Name` and the dependency's text.
    pub fn full_definition(&self) -> String {
        let mut seen: Vec<&'static str> = vec![self.type_name];
        let mut out = String::from(self.text.trim_end_matches('\n'));
        out.push('\n');
        for dep in self.dependencies {
            dep.append_dependency(&mut seen, &mut out);
        }
        out
    }

    fn append_dependency(&'static self, seen: &mut Vec<&'static str>, out: &mut String) {
        if seen.contains(&self.type_name) {
            return;
        }
        seen.push(self.type_name);
        out.push_str(DEFINITION_SEPARATOR);
        out.push_str("\nMSG: ");
        out.push_str(self.type_name);
        out.push('\n');
        out.push_str(self.text.trim_end_matches('\n'));
        out.push('\n');
        for dep in self.dependencies {
            dep.append_dependency(seen, out);
        }
    }

    /// The package part of the type name (`sensor_msgs` for `sensor_msgs/msg/Image`).
    pub fn package(&self) -> &'static str {
        self.type_name.split('/').next().unwrap_or(self.type_name)
    }

    /// The short name (`Image` for `sensor_msgs/msg/Image`).
    pub fn name(&self) -> &'static str {
        self.type_name.rsplit('/').next().unwrap_or(self.type_name)
    }
}

/// A ROS 2 message type: serde-(de)serializable in `.msg` field order, with its ROS name and
/// definition.
///
/// Implementations must only contain what a `.msg` can: numbers, `bool`, `String`, fixed arrays,
/// `Vec`s (`uint8[]` with `serde_bytes`) and other messages.
pub trait RosMessage: Serialize + DeserializeOwned {
    /// The static descriptor (name, own text, dependencies).
    const DESCRIPTOR: &'static MessageDescriptor;
    /// Full ROS type name, e.g. `"sensor_msgs/msg/Image"`.
    const TYPE_NAME: &'static str = Self::DESCRIPTOR.type_name;

    /// The full `ros2msg` definition with dependencies (see
    /// [`MessageDescriptor::full_definition`]); this is the MCAP schema data.
    fn definition() -> String {
        Self::DESCRIPTOR.full_definition()
    }

    /// A guess of the encoded size in bytes, used to size the output buffer of [`encode`].
    fn encoded_size_hint(&self) -> usize {
        256
    }
}

/// Encodes a message as a CDR payload: the CDR_LE encapsulation header `00 01 00 00` followed by
/// the little-endian CDR body (exactly what RustDDS puts on the wire and rosbag2 into MCAP).
///
/// # Panics
///
/// Never for the message types of this module. A foreign [`RosMessage`] implementation whose
/// fields CDR cannot represent (maps, `char`, `Option`, …) panics here; use [`try_encode`] for
/// such types.
pub fn encode<T: RosMessage>(msg: &T) -> Vec<u8> {
    match encode_sized(msg) {
        Ok(bytes) => bytes,
        // Structs made of numbers, strings, fixed arrays and sequences of known length (all
        // that a RosMessage contains) always serialize into a Vec; see `try_encode`.
        Err(err) => unreachable!("a RosMessage always encodes: {err}"),
    }
}

/// Encodes any serde value like [`encode`], reporting the (rare) values CDR cannot represent,
/// such as maps or sequences of unknown length.
pub fn try_encode<T: Serialize>(value: &T) -> Result<Vec<u8>, MsgError> {
    try_encode_with_capacity(value, 256)
}

fn try_encode_with_capacity<T: Serialize>(value: &T, capacity: usize) -> Result<Vec<u8>, MsgError> {
    let mut out = Vec::with_capacity(capacity.saturating_add(CDR_LE_HEADER.len()));
    out.extend_from_slice(&CDR_LE_HEADER);
    // CDR alignment is relative to the first byte after the encapsulation header, and the
    // serializer counts from zero, so writing after the header is correct.
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut out, value).map_err(|source| {
        MsgError::Encode {
            type_name: std::any::type_name::<T>(),
            source,
        }
    })?;
    Ok(out)
}

/// Encodes a message with a buffer pre-sized by [`RosMessage::encoded_size_hint`].
fn encode_sized<T: RosMessage>(msg: &T) -> Result<Vec<u8>, MsgError> {
    try_encode_with_capacity(msg, msg.encoded_size_hint())
}

/// Decodes a CDR payload (encapsulation header + body) as `T`.
///
/// Accepts CDR_LE (`00 01`) and CDR_BE (`00 00`); the two option bytes are ignored, as are
/// trailing padding bytes after the body. Any other representation, a payload shorter than 4
/// bytes and a body that does not match `T` are errors, never panics.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, MsgError> {
    let Some((header, body)) = bytes.split_first_chunk::<4>() else {
        return Err(MsgError::TooShort { len: bytes.len() });
    };
    let result = match [header[0], header[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, BigEndian>(body),
        id => return Err(MsgError::UnsupportedEncapsulation { id }),
    };
    result
        .map(|(value, _consumed)| value)
        .map_err(|source| MsgError::Decode {
            type_name: std::any::type_name::<T>(),
            source,
        })
}

/// Encodes a CDR payload in big-endian (CDR_BE) byte order; mainly for tests of [`decode`].
pub fn encode_big_endian<T: Serialize>(value: &T) -> Result<Vec<u8>, MsgError> {
    let mut out = CDR_BE_HEADER.to_vec();
    cdr_encoding::to_writer::<T, BigEndian, _>(&mut out, value).map_err(|source| {
        MsgError::Encode {
            type_name: std::any::type_name::<T>(),
            source,
        }
    })?;
    Ok(out)
}

/// The descriptors of all message types defined in this module.
pub fn all_descriptors() -> &'static [&'static MessageDescriptor] {
    &[
        Time::DESCRIPTOR,
        Duration::DESCRIPTOR,
        Header::DESCRIPTOR,
        ColorRGBA::DESCRIPTOR,
        Image::DESCRIPTOR,
        CompressedImage::DESCRIPTOR,
        CameraInfo::DESCRIPTOR,
        RegionOfInterest::DESCRIPTOR,
        Point::DESCRIPTOR,
        Quaternion::DESCRIPTOR,
        Pose::DESCRIPTOR,
        PoseStamped::DESCRIPTOR,
        PoseWithCovariance::DESCRIPTOR,
        PoseWithCovarianceStamped::DESCRIPTOR,
        Vector3::DESCRIPTOR,
        UVCoordinate::DESCRIPTOR,
        MeshFile::DESCRIPTOR,
        Marker::DESCRIPTOR,
        MarkerArray::DESCRIPTOR,
        GaussianEllipse::DESCRIPTOR,
        EllipsoidEstimate::DESCRIPTOR,
        KeyValue::DESCRIPTOR,
        DiagnosticStatus::DESCRIPTOR,
        DiagnosticArray::DESCRIPTOR,
        State::DESCRIPTOR,
        Transition::DESCRIPTOR,
        TransitionDescription::DESCRIPTOR,
        TransitionEvent::DESCRIPTOR,
        BondStatus::DESCRIPTOR,
        Transform::DESCRIPTOR,
        TransformStamped::DESCRIPTOR,
        TFMessage::DESCRIPTOR,
        ImageMarker::DESCRIPTOR,
        Point2D::DESCRIPTOR,
        Pose2D::DESCRIPTOR,
        BoundingBox2D::DESCRIPTOR,
        ObjectHypothesis::DESCRIPTOR,
        ObjectHypothesisWithPose::DESCRIPTOR,
        Detection2D::DESCRIPTOR,
        Detection2DArray::DESCRIPTOR,
    ]
}

/// Looks up the descriptor of a message type by its ROS name (`pkg/msg/Name`).
pub fn descriptor_by_name(type_name: &str) -> Option<&'static MessageDescriptor> {
    all_descriptors()
        .iter()
        .copied()
        .find(|d| d.type_name == type_name)
}

/// Implements [`RosMessage`] for a type: `ros_message!(Type, "pkg/msg/Name",
/// "definitions/pkg__Name.msg", [Dep1, Dep2])`.
macro_rules! ros_message {
    ($ty:ty, $name:literal, $file:literal, [$($dep:ty),* $(,)?]) => {
        ros_message!($ty, $name, $file, [$($dep),*], |_msg| 256);
    };
    ($ty:ty, $name:literal, $file:literal, [$($dep:ty),* $(,)?], |$m:ident| $hint:expr) => {
        impl $crate::msgs::RosMessage for $ty {
            const DESCRIPTOR: &'static $crate::msgs::MessageDescriptor =
                &$crate::msgs::MessageDescriptor {
                    type_name: $name,
                    text: include_str!($file),
                    dependencies: &[$(<$dep as $crate::msgs::RosMessage>::DESCRIPTOR),*],
                };
            fn encoded_size_hint(&self) -> usize {
                let $m = self;
                $hint
            }
        }
    };
}
pub(crate) use ros_message;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_short_and_unknown_encapsulations() {
        assert!(matches!(
            decode::<Time>(&[0, 1, 0]),
            Err(MsgError::TooShort { len: 3 })
        ));
        let err = decode::<Time>(&[0, 7, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0]).unwrap_err();
        assert!(matches!(
            err,
            MsgError::UnsupportedEncapsulation { id: [0, 7] }
        ));
        assert!(err.to_string().contains("00 07"), "{err}");
        // XCDR2 little endian.
        assert!(matches!(
            decode::<Time>(&[0, 0x07, 0, 0]),
            Err(MsgError::UnsupportedEncapsulation { .. })
        ));
    }

    #[test]
    fn truncated_body_is_an_error() {
        let bytes = encode(&Header::new(Time::new(1, 2), "camera"));
        for cut in 4..bytes.len() {
            let err = decode::<Header>(&bytes[..cut]).unwrap_err();
            assert!(matches!(err, MsgError::Decode { .. }), "{err}");
        }
    }

    #[test]
    fn big_endian_round_trip() {
        let h = Header::new(Time::new(-3, 17), "base_link");
        let be = encode_big_endian(&h).unwrap();
        assert_eq!(&be[..4], &CDR_BE_HEADER);
        assert_eq!(&be[4..8], &[0xff, 0xff, 0xff, 0xfd]);
        assert_eq!(decode::<Header>(&be).unwrap(), h);
    }

    #[test]
    fn definitions_have_separators_and_no_duplicates() {
        let def = Marker::definition();
        let msg_lines: Vec<&str> = def.lines().filter(|l| l.starts_with("MSG: ")).collect();
        assert_eq!(
            msg_lines,
            [
                "MSG: std_msgs/msg/Header",
                "MSG: builtin_interfaces/msg/Time",
                "MSG: geometry_msgs/msg/Pose",
                "MSG: geometry_msgs/msg/Point",
                "MSG: geometry_msgs/msg/Quaternion",
                "MSG: geometry_msgs/msg/Vector3",
                "MSG: std_msgs/msg/ColorRGBA",
                "MSG: builtin_interfaces/msg/Duration",
                "MSG: sensor_msgs/msg/CompressedImage",
                "MSG: visualization_msgs/msg/UVCoordinate",
                "MSG: visualization_msgs/msg/MeshFile",
            ]
        );
        assert_eq!(
            def.lines().filter(|l| *l == DEFINITION_SEPARATOR).count(),
            msg_lines.len()
        );
        assert_eq!(Time::definition(), "int32 sec\nuint32 nanosec\n");
    }

    #[test]
    fn descriptors_are_found_by_name() {
        for d in all_descriptors() {
            assert_eq!(
                descriptor_by_name(d.type_name).map(|x| x.type_name),
                Some(d.type_name)
            );
            assert_eq!(d.type_name, format!("{}/msg/{}", d.package(), d.name()));
        }
        assert!(descriptor_by_name("nope/msg/Nope").is_none());
    }
}
