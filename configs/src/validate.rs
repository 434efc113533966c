//! A small collector of range problems, so one pass reports every bad value with its key.

use crate::error::Problem;

/// Collects problems found while checking a parsed file.
#[derive(Debug, Default)]
pub(crate) struct Checker {
    pub problems: Vec<Problem>,
}

impl Checker {
    pub fn fail(&mut self, key: impl Into<String>, reason: impl Into<String>) {
        self.problems.push(Problem {
            key: key.into(),
            reason: reason.into(),
        });
    }

    /// `value` must be finite.
    pub fn finite(&mut self, key: &str, value: f64) -> bool {
        if value.is_finite() {
            true
        } else {
            self.fail(key, format!("must be a finite number, got {value}"));
            false
        }
    }

    /// `value` must be finite and > 0.
    pub fn positive(&mut self, key: &str, value: f64) {
        if self.finite(key, value) && value <= 0.0 {
            self.fail(key, format!("must be greater than 0, got {value}"));
        }
    }

    /// `value` must be finite and >= 0.
    pub fn non_negative(&mut self, key: &str, value: f64) {
        if self.finite(key, value) && value < 0.0 {
            self.fail(key, format!("must not be negative, got {value}"));
        }
    }

    /// `value` must lie in `[lo, hi]`.
    pub fn in_range(&mut self, key: &str, value: f64, lo: f64, hi: f64) {
        if self.finite(key, value) && !(lo..=hi).contains(&value) {
            self.fail(key, format!("must be between {lo} and {hi}, got {value}"));
        }
    }
}
