//! Virtual-structure guidance and deployment profiles (SPEC sections 2-5).
//!
//! - [`radius`]: the spin-radius command (Eq. 42-43);
//! - [`command`]: Deployment I (momentum profile, Eq. 44-52) and II (tension profile, Eq. 53-54);
//! - [`structure`]: the structure's inertia and the equilibrium tension (Eq. 27, 40, 53);
//! - [`virtual_structure`]: the structure's dynamics as a stepping function (Eq. 32, 34-35);
//! - [`desired`]: each simulator's desired motion and tether length (Eq. 36);
//! - [`tracking`]: the angle theta and tangent of the thruster law (Eq. 37);
//! - [`profile`]: the profile file the planner writes and the on-board program loads;
//! - [`plan`]: the offline planner.
//!
//! The per-sample functions (`sample`, `rates`, `step`, `desired`, `sample_at`) are pure and
//! do not allocate, so they can run every control cycle.
#![warn(missing_docs)]

pub mod command;
pub mod desired;
mod error;
pub mod plan;
pub mod profile;
pub mod radius;
pub mod structure;
pub mod tracking;
pub mod virtual_structure;

pub use error::GuidanceError;
