//! The overhead camera renderer.
//!
//! Pure Rust, no OpenCV: it ray-casts every sub-pixel sample through the configured pinhole
//! and lens distortion onto the floor (with its surveyed markers), each simulator's top plate
//! and markers at their true poses, and any occluder; averages samples across the exposure for
//! motion blur; then applies optical blur and seeded sensor noise. Frames carry exact ground
//! truth for the vision tests and benchmark, and feed the real vision pipeline in
//! camera-in-the-loop runs. [`PlanarTarget`] draws a calibration board held anywhere in view.
//!
//! Per frame only the windows around the simulators and occluders are drawn over the floor,
//! which is anti-aliased and blurred once (the README's "Drawing only the windows").
//!
//! Sensor noise comes from `rig_api::planar::SplitMix64`, so a seed gives the same frame bit
//! for bit. The crate depends only on `rig-api`, `testbed-config` and `nix` (the clock): neither
//! the simulator, nor the flight software, nor OpenCV.
//!
//! [`stream`] is the wire format that carries rendered frames to the vision service
//! (docs/camera-stream.md).
#![warn(missing_docs)]

mod lens;
mod render;
pub mod stream;
pub mod tag36h11;
mod target;

pub use lens::{CameraModel, Lens, Mount};
pub use render::{CameraRenderer, GreyFrame, Occluder, RenderError, RenderSettings, SimulatorView};
pub use target::{PlanarTarget, TargetPose};
