//! `gaussloc simulate`: a deterministic CPU renderer of a TANGO-like target with exact ground
//! truth, for training data sets (SPEED+ layout) and ROS 2 MCAP recordings.
//!
//! - [`scene`]: the target's geometry (body frame) and materials;
//! - [`render`](mod@render): the ray caster, background and sensor model;
//! - [`randomize`]: domain randomisation (sun, Earth, sensor, poses) from seeded RNGs;
//! - [`trajectory`]: rendezvous scenarios (approach, fly-around, tumbling);
//! - [`dataset`]: the SPEED+-style data-set writer;
//! - [`recording`]: the MCAP recording writer.
//!
//! Everything is a pure function of the seed: the same seed gives byte-identical files, whatever
//! the number of threads.

pub mod dataset;
pub mod randomize;
pub mod recording;
pub mod render;
pub mod scene;
pub mod trajectory;

pub use render::{Encoding, FrameScene, RenderedFrame, render};
pub use scene::{TANGO_DIMENSIONS, Target};

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    #[error("camera: {0}")]
    Camera(#[from] crate::camera::CameraError),
    #[error("geometry: {0}")]
    Geometry(#[from] crate::geometry::GeometryError),
    #[error("I/O error on {path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("PNG encoding of {path}: {source}")]
    Png {
        path: std::path::PathBuf,
        source: png::EncodingError,
    },
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("could not place the target: {0}")]
    Placement(String),
    #[error("recording: {0}")]
    Recording(String),
}

impl SimError {
    pub(crate) fn io(path: impl Into<std::path::PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
