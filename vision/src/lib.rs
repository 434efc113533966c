//! Position determination from the overhead camera.
