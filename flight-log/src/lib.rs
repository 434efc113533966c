//! Flight-data recording in MCAP.
//!
//! Every record is a JSON message on a named topic, which Foxglove Studio and PlotJuggler plot
//! without a plug-in. The run's configuration files go into the same file as attachments and
//! metadata, so a log always says what produced it. Time stamps are the run's own clock (virtual
//! in lockstep), never the host's wall clock, so a lockstep log is reproducible bit for bit.
#![warn(missing_docs)]

use serde::Serialize;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LogError {
    /// The file could not be created.
    #[error("cannot create log {path}: {source}")]
    Create {
        /// The log file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("writing MCAP log: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A record could not be encoded.
    #[error("encoding a log record: {0}")]
    Encode(#[from] serde_json::Error),
}

/// A topic registered in the log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Topic(u16);

/// An MCAP flight log being written.
pub struct FlightLog {
    writer: mcap::Writer<BufWriter<File>>,
    sequence: u32,
    scratch: Vec<u8>,
}

impl std::fmt::Debug for FlightLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlightLog")
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

impl FlightLog {
    /// Create a log at `path`.
    pub fn create(path: &Path) -> Result<Self, LogError> {
        let file = File::create(path).map_err(|source| LogError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .profile("")
            .library("flight-log")
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(file))?;
        Ok(FlightLog {
            writer,
            sequence: 0,
            scratch: Vec::with_capacity(4096),
        })
    }

    /// Register a JSON topic. `schema` is a JSON Schema for its messages; `{"type":"object"}`
    /// is enough for the plotting tools.
    pub fn topic(
        &mut self,
        name: &str,
        schema_name: &str,
        schema: &str,
    ) -> Result<Topic, LogError> {
        let schema_id = self
            .writer
            .add_schema(schema_name, "jsonschema", schema.as_bytes())?;
        let id = self
            .writer
            .add_channel(schema_id, name, "json", &BTreeMap::new())?;
        Ok(Topic(id))
    }

    /// Write one record on a topic, stamped with the run's clock in nanoseconds.
    pub fn write<T: Serialize>(
        &mut self,
        topic: Topic,
        time_ns: u64,
        record: &T,
    ) -> Result<(), LogError> {
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, record)?;
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: topic.0,
                sequence: self.sequence,
                log_time: time_ns,
                publish_time: time_ns,
            },
            &self.scratch,
        )?;
        Ok(())
    }

    /// Attach a file (a config, a profile) verbatim.
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), LogError> {
        self.writer.attach(&mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: Cow::Borrowed(data),
        })?;
        Ok(())
    }

    /// Write a named metadata record (string key-value pairs).
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.to_string(),
            metadata: entries,
        })?;
        Ok(())
    }

    /// End the current chunk and hand everything written so far to the operating system.
    ///
    /// After a flush the file on disk reads, with [`read_messages_lenient`], up to the last
    /// message written before it, even if the process is killed before [`FlightLog::finish`]
    /// (a half-written chunk could not be decoded, so the chunk is closed first). Each flush
    /// starts a new chunk: flushing about once a second costs little compression.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Finish the file: write the summary and index so readers can seek.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.writer.finish()?;
        Ok(())
    }
}

/// A message read back from a log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LoggedMessage {
    /// The topic it was written on.
    pub topic: String,
    /// The run's clock, ns.
    pub log_time: u64,
    /// The JSON record.
    pub data: Vec<u8>,
}

/// Every message of a log, reading up to the first record that cannot be decoded; `true` when
/// the file is complete (ends in a footer and magic, every record read).
///
/// A log whose writer was killed (`kill -9`, power loss) has no summary, index or footer and
/// may end in a half-written chunk. `mcap::MessageStream` stops at its end with an error; this
/// keeps the messages before it, which after [`FlightLog::flush`] are every message written
/// before the last flush.
pub fn read_messages_lenient(bytes: &[u8]) -> (Vec<LoggedMessage>, bool) {
    let mut messages = Vec::new();
    let stream = match mcap::MessageStream::new_with_options(
        bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    ) {
        Ok(stream) => stream,
        Err(_) => return (messages, false),
    };
    let mut clean = true;
    for message in stream {
        match message {
            Ok(m) => messages.push(LoggedMessage {
                topic: m.channel.topic.clone(),
                log_time: m.log_time,
                data: m.data.into_owned(),
            }),
            Err(_) => {
                clean = false;
                break;
            }
        }
    }
    let complete = clean && mcap::read::footer(bytes).is_ok();
    (messages, complete)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Sample {
        x: f64,
    }

    #[test]
    fn writes_a_readable_log_with_messages_attachments_and_metadata() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("t.mcap");
        let mut log = FlightLog::create(&path).expect("create");
        let topic = log
            .topic("/x", "Sample", r#"{"type":"object"}"#)
            .expect("topic");
        for i in 0..10u64 {
            log.write(topic, i * 1000, &Sample { x: i as f64 })
                .expect("write");
        }
        log.attach("rig.toml", "application/toml", b"[floor]\n")
            .expect("attach");
        log.metadata("run", BTreeMap::from([("seed".into(), "1".into())]))
            .expect("metadata");
        log.finish().expect("finish");

        let bytes = std::fs::read(&path).expect("read");
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .expect("stream")
            .collect::<Result<_, _>>()
            .expect("messages");
        assert_eq!(messages.len(), 10);
        assert_eq!(messages[3].log_time, 3000);
        assert_eq!(&*messages[3].data, br#"{"x":3.0}"#);
        let summary = mcap::Summary::read(&bytes)
            .expect("summary")
            .expect("has summary");
        assert_eq!(summary.attachment_indexes.len(), 1);
    }

    #[test]
    fn a_flushed_log_reads_back_without_finish_as_after_kill_9() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("killed.mcap");
        let mut log = FlightLog::create(&path).expect("create");
        let topic = log
            .topic("/x", "Sample", r#"{"type":"object"}"#)
            .expect("topic");
        for i in 0..100u64 {
            log.write(topic, i * 1000, &Sample { x: i as f64 })
                .expect("write");
        }
        log.flush().expect("flush");
        // Written after the last flush: lost or not, it must not hide what came before.
        for i in 100..103u64 {
            log.write(topic, i * 1000, &Sample { x: i as f64 })
                .expect("write");
        }
        // The bytes as they are on disk now, as if the process had been killed here.
        let bytes = std::fs::read(&path).expect("read");

        // The plain stream fails at the missing footer (or at a half-written chunk).
        let plain: Result<Vec<_>, _> = mcap::MessageStream::new(&bytes).expect("header").collect();
        assert!(plain.is_err(), "an unfinished file does not stream cleanly");

        let (messages, complete) = read_messages_lenient(&bytes);
        assert!(!complete);
        assert!(messages.len() >= 100, "{} messages", messages.len());
        for (i, m) in messages.iter().take(100).enumerate() {
            assert_eq!(m.topic, "/x");
            assert_eq!(m.log_time, i as u64 * 1000);
            assert_eq!(m.data, format!(r#"{{"x":{}.0}}"#, i).into_bytes());
        }
        log.finish().expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let (messages, complete) = read_messages_lenient(&bytes);
        assert!(complete);
        assert_eq!(messages.len(), 103);
    }
}
