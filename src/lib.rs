//! # gaussloc
//!
//! 3-D-aware localisation of a target spacecraft in camera images, after Gaudillière et al.,
//! "3D-Aware Object Localization using Gaussian Implicit Occupancy Function" (IROS 2023).
//!
//! The target is modelled by an ellipsoid built from its coarse dimensions. Its projection in an
//! image is a 2-D Gaussian N(μ, Σ) whose 1-σ contour is the projected ellipse (paper §II). A network
//! regresses that Gaussian as a heatmap, and E-DSNT (paper §III-B) extracts μ and Σ from it.
//!
//! The pure math lives in modules free of I/O and ROS:
//! [`camera`] (intrinsics, distortion, poses), [`geometry`] (ellipsoid, dual quadric, projection,
//! Gaussian ⇄ ellipse ⇄ dual conic), [`transform`] (source image ⇄ network grid), [`labels`]
//! (label heatmaps), [`edsnt`], [`distances`] (W2, KL, JS) and [`metrics`] (IoU, Overlap, Dice, RVD,
//! MHD). [`triangulation`] recovers the 3-D ellipsoid from ≥ 3 views (§IV, Rubino et al.).
//! [`dataset`] reads and writes the SPEED / SPEED+ files.

pub mod atomic_file;
pub mod calibration;
pub mod camera;
pub mod dataset;
pub mod debug_image;
pub mod diagnostics;
pub mod distances;
pub mod edsnt;
pub mod estimator;
pub mod evaluation;
pub mod geometry;
pub mod graph;
pub mod inference;
pub mod labels;
pub mod lifecycle;
pub mod metrics;
pub mod msgs;
pub mod node;
mod param_services;
pub mod params;
pub mod pipeline;
pub mod preprocess;
pub mod qos;
pub mod recording;
pub mod replay;
pub mod sim;
pub mod tf;
pub mod transform;
pub mod triangulation;
