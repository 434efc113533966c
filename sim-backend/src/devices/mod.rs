//! Simulated backends of the hardware seams.
