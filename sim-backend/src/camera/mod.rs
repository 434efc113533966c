//! The overhead camera renderer.
//!
//! Pure Rust, no OpenCV: it ray-casts every sub-pixel sample through the configured pinhole
//! and lens distortion onto the floor (with its surveyed markers), each simulator's top plate
//! and markers at their true poses, and any occluder; averages samples across the exposure for
//! motion blur; then applies optical blur and seeded sensor noise. Frames carry exact ground
//! truth for the vision tests and benchmark, and feed the real vision pipeline in
//! camera-in-the-loop runs. [`PlanarTarget`] draws a calibration board held anywhere in view.

mod lens;
mod render;
mod rng;
pub mod tag36h11;
mod target;

pub use lens::{CameraModel, Lens, Mount};
pub use render::{CameraRenderer, GreyFrame, Occluder, RenderError, RenderSettings, SimulatorView};
pub use rng::SplitMix64;
pub use target::{PlanarTarget, TargetPose};
