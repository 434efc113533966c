//! The on-board flight software.
