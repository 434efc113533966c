//! What can go wrong in position determination.

use std::path::PathBuf;

/// Why a vision operation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VisionError {
    /// An OpenCV call failed.
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
    /// The configuration could not be loaded.
    #[error(transparent)]
    Config(#[from] testbed_config::ConfigError),
    /// A frame is unusable (empty, wrong size or wrong pixel format).
    #[error("bad frame: {0}")]
    BadFrame(String),
    /// A frame source could not be opened or read.
    #[error("frame source {what}: {reason}")]
    Source {
        /// Which source.
        what: String,
        /// Why.
        reason: String,
    },
    /// A calibration file is missing a field or holds a wrong value.
    #[error("calibration file {file}: {reason}")]
    Calibration {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Calibration could not be computed from the images given.
    #[error("calibration failed: {0}")]
    CalibrationFailed(String),
    /// A frame stream is malformed.
    #[error("frame stream: {0}")]
    Stream(#[from] camera_sim::stream::StreamError),
    /// File or socket I/O.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}
