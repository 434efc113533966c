//! Frame sources (a V4L2 camera, a video file, a folder of images, a renderer's frame stream)
//! and mid-exposure stamps.
//!
//! Capture times: a V4L2 camera stamps its buffers on CLOCK_MONOTONIC, and a frame stream
//! carries CLOCK_MONOTONIC stamps (`camera_sim::stream`), so both are on the host's
//! monotonic clock; a video or a folder is stamped from its frame index, from 0.

use crate::error::VisionError;
use camera_sim::stream::{StreamError, read_frame};
use opencv::core::{CV_8UC1, Mat};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use std::io::BufReader;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};

/// One frame as read.
#[derive(Debug)]
pub struct Frame {
    /// Position in the source, from 0.
    pub index: u64,
    /// Mid-exposure capture time, s, on the source's clock.
    pub capture_time_s: f64,
    /// 8-bit grey pixels; empty if the frame could not be decoded.
    pub image: Mat,
}

/// Where frames come from.
#[derive(Debug)]
pub enum FrameSource {
    /// A live camera (V4L2 device index).
    Camera {
        /// The capture.
        capture: VideoCapture,
        /// Exposure, s.
        exposure_s: f64,
        /// Frames read.
        next: u64,
    },
    /// A recorded video.
    Video {
        /// The capture.
        capture: VideoCapture,
        /// Frame period, s.
        period_s: f64,
        /// Exposure, s.
        exposure_s: f64,
        /// Frames read.
        next: u64,
    },
    /// A folder of images, read in name order.
    Folder {
        /// The image files.
        files: Vec<PathBuf>,
        /// Frame period, s.
        period_s: f64,
        /// Exposure, s.
        exposure_s: f64,
        /// Next file.
        next: usize,
    },
    /// Frames from a renderer over a Unix stream socket (docs/camera-stream.md).
    Stream {
        /// The socket, read through a buffer.
        reader: BufReader<UnixStream>,
        /// The socket's path, for messages.
        path: PathBuf,
        /// The last frame's pixels, reused.
        pixels: Vec<u8>,
    },
}

fn source_error(what: &str, reason: impl Into<String>) -> VisionError {
    VisionError::Source {
        what: what.to_string(),
        reason: reason.into(),
    }
}

impl FrameSource {
    /// A V4L2 camera by index.
    pub fn camera(index: i32, exposure_s: f64) -> Result<Self, VisionError> {
        let capture = VideoCapture::new(index, videoio::CAP_V4L2)?;
        if !capture.is_opened()? {
            return Err(source_error(&format!("camera {index}"), "cannot open"));
        }
        Ok(FrameSource::Camera {
            capture,
            exposure_s,
            next: 0,
        })
    }

    /// A video file; frames are stamped from their index at `frame_rate_hz`.
    pub fn video(path: &Path, frame_rate_hz: f64, exposure_s: f64) -> Result<Self, VisionError> {
        let name = path.to_string_lossy();
        let capture = VideoCapture::from_file(path, videoio::CAP_ANY)?;
        if !capture.is_opened()? {
            return Err(source_error(&name, "cannot open"));
        }
        Ok(FrameSource::Video {
            capture,
            period_s: 1.0 / frame_rate_hz,
            exposure_s,
            next: 0,
        })
    }

    /// The images (png, pgm, bmp, tif, jpg) of a folder, in name order.
    pub fn folder(dir: &Path, frame_rate_hz: f64, exposure_s: f64) -> Result<Self, VisionError> {
        let what = dir.to_string_lossy();
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| source_error(&what, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(
                        e.to_ascii_lowercase().as_str(),
                        "png" | "pgm" | "bmp" | "tif" | "tiff" | "jpg" | "jpeg"
                    )
                })
            })
            .collect();
        files.sort();
        Ok(FrameSource::Folder {
            files,
            period_s: 1.0 / frame_rate_hz,
            exposure_s,
            next: 0,
        })
    }

    /// Connect to the renderer's frame stream at `path`.
    pub fn stream(path: &Path) -> Result<Self, VisionError> {
        let socket = UnixStream::connect(path)
            .map_err(|e| source_error(&path.to_string_lossy(), e.to_string()))?;
        Ok(FrameSource::Stream {
            // A frame is about a megabyte: read it in large chunks.
            reader: BufReader::with_capacity(1 << 20, socket),
            path: path.to_path_buf(),
            pixels: Vec::new(),
        })
    }

    /// True when capture times are on the host's CLOCK_MONOTONIC (a camera, a stream), so
    /// that TIMESYNC answered on that clock tells a simulator what they mean.
    pub fn on_monotonic_clock(&self) -> bool {
        matches!(
            self,
            FrameSource::Camera { .. } | FrameSource::Stream { .. }
        )
    }

    /// The next frame, `None` at the end. A frame that cannot be decoded comes back with an
    /// empty image, so the tracker can report it and carry on.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        match self {
            FrameSource::Camera {
                capture,
                exposure_s,
                next,
            } => {
                let mut raw = Mat::default();
                if !capture.read(&mut raw)? {
                    return Ok(None);
                }
                // V4L2 stamps the buffer when the exposure ends; the fix belongs to its middle.
                let end_s = capture.get(videoio::CAP_PROP_POS_MSEC)? * 1e-3;
                let index = *next;
                *next += 1;
                Ok(Some(Frame {
                    index,
                    capture_time_s: end_s - 0.5 * *exposure_s,
                    image: to_grey(raw)?,
                }))
            }
            FrameSource::Video {
                capture,
                period_s,
                exposure_s,
                next,
            } => {
                let mut raw = Mat::default();
                if !capture.read(&mut raw)? {
                    return Ok(None);
                }
                let index = *next;
                *next += 1;
                Ok(Some(Frame {
                    index,
                    capture_time_s: mid_exposure_s(index, *period_s, *exposure_s),
                    image: to_grey(raw)?,
                }))
            }
            FrameSource::Folder {
                files,
                period_s,
                exposure_s,
                next,
            } => {
                let Some(path) = files.get(*next) else {
                    return Ok(None);
                };
                let index = *next as u64;
                *next += 1;
                let image =
                    imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE).unwrap_or_default();
                if image.empty() {
                    tracing::warn!(file = %path.display(), "cannot decode frame");
                }
                Ok(Some(Frame {
                    index,
                    capture_time_s: mid_exposure_s(index, *period_s, *exposure_s),
                    image,
                }))
            }
            FrameSource::Stream {
                reader,
                path,
                pixels,
            } => {
                let header = match read_frame(reader, pixels) {
                    Ok(Some(h)) => h,
                    Ok(None) => return Ok(None),
                    // A renderer that stops mid-frame or resets the socket has gone away:
                    // that is the end of the stream, not a failure of the service.
                    Err(StreamError::Truncated) => {
                        tracing::warn!(stream = %path.display(), "stream ended inside a frame");
                        return Ok(None);
                    }
                    Err(StreamError::Io(e)) if e.kind() == std::io::ErrorKind::ConnectionReset => {
                        tracing::warn!(stream = %path.display(), "stream reset by the renderer");
                        return Ok(None);
                    }
                    Err(e) => return Err(e.into()),
                };
                Ok(Some(Frame {
                    index: header.index,
                    capture_time_s: header.capture_ns as f64 * 1e-9,
                    image: grey_mat(header.width, header.height, pixels)?,
                }))
            }
        }
    }
}

/// Mid-exposure time of frame `index` when exposures start every `period_s` from 0.
pub fn mid_exposure_s(index: u64, period_s: f64, exposure_s: f64) -> f64 {
    index as f64 * period_s + 0.5 * exposure_s
}

/// An 8-bit grey copy of any 8-bit frame (grey, BGR or BGRA); others come back empty.
pub fn to_grey(raw: Mat) -> Result<Mat, VisionError> {
    if raw.empty() || raw.typ() == CV_8UC1 {
        return Ok(raw);
    }
    let code = match raw.channels() {
        3 => imgproc::COLOR_BGR2GRAY,
        4 => imgproc::COLOR_BGRA2GRAY,
        _ => return Ok(Mat::default()),
    };
    if raw.depth() != opencv::core::CV_8U {
        return Ok(Mat::default());
    }
    let mut grey = Mat::default();
    imgproc::cvt_color_def(&raw, &mut grey, code)?;
    Ok(grey)
}

/// An owned 8-bit grey `Mat` from row-major pixels.
pub fn grey_mat(width: u32, height: u32, pixels: &[u8]) -> Result<Mat, VisionError> {
    let (w, h) = (width as usize, height as usize);
    if pixels.len() != w * h || w == 0 || h == 0 {
        return Err(VisionError::BadFrame(format!(
            "{} bytes for a {width} x {height} frame",
            pixels.len()
        )));
    }
    let flat = Mat::from_slice(pixels)?;
    let shaped = flat.reshape(1, height as i32)?;
    Ok(shaped.try_clone()?)
}
