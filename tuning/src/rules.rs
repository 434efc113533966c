//! Tuning rules (in progress).
