//! Relay identification (in progress).
