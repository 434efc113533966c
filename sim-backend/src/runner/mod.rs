//! The lockstep runner.
