//! Seeded random processes.
