//! Position determination on the ground station: AprilTag 36h11 markers on each simulator,
//! seen by the overhead camera, turned into planar poses on the floor and streamed to the
//! simulators.
//!
//! - [`geometry`]: the calibrated camera; pixels to rays to the plane of a marker.
//! - [`frame`]: frame sources and mid-exposure stamps.
//! - [`detect`]: OpenCV ArUco detection with SUBPIX refinement, full frame or a region.
//! - [`pose`]: the planar rigid fit of a simulator's marker corners.
//! - [`kalman`]: the constant-velocity filter per simulator.
//! - [`tracker`]: search near predictions, re-acquire lost simulators, reject bad poses.
//! - [`output`]: MAVLink 2 ODOMETRY to each simulator over UDP.
//! - the simulator's end of that stream, as a `rig_api::PositionFeed`, is the OpenCV-free
//!   `ground_link` crate.
//! - [`calibration`]: intrinsics and floor registration files.
//!
//! Camera in the loop (rendered frames through this tracker into lockstep runs) is the
//! simulator side's `camera-hil` crate; this crate links neither the simulator nor the
//! flight software.
#![warn(missing_docs)]

pub mod calibration;
pub mod detect;
pub mod error;
pub mod frame;
pub mod geometry;
pub mod kalman;
pub mod output;
pub mod pose;
pub mod tracker;

pub use error::VisionError;
pub use geometry::CameraGeometry;
pub use tracker::{FixStatus, FrameReport, MissReason, SimulatorFix, Tracker};
