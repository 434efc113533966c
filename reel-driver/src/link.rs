//! The Modbus RTU master: tokio-modbus over a serial port.
//!
//! Every request has a deadline. A failed exchange (no reply, a reply that does not decode,
//! an exception, an I/O error) closes the port: the next request reopens it and flushes the
//! input, so the bytes left on the line cannot shift later replies. Flushing alone cannot
//! keep a late reply out, though: one that arrives after the flush, while the next request
//! waits, looks exactly like that request's answer (Modbus RTU has no transaction id). So
//! every read is tagged: it is a function 0x17 request that writes a fresh tag into
//! [`registers::holding::REQUEST_TAG`] and reads, in the same transaction, the input block
//! and the controller's echo of the tag ([`registers::input::TAG_ECHO`]). A reply whose echo
//! is not the tag just sent is a late reply ([`LinkError::LateReply`]); a reply of another
//! function than the request's is one too ([`LinkError::ForeignReply`]). Either fails the
//! exchange like any other bad reply, and its data are dropped.
//!
//! A reply whose bytes arrived but never formed a valid frame (wrong CRC, corrupted bytes) is
//! told apart from silence by counting the bytes the port received.

use crate::registers::{self, Inputs, Outputs, TaggedInputs};
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context as TaskContext, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio_modbus::client::{Context, Reader, Writer};
use tokio_modbus::prelude::Slave;
use tokio_serial::{SerialPort, SerialPortBuilderExt, SerialStream};

/// Why one exchange failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// The port could not be opened.
    #[error("cannot open {path}: {reason}")]
    Open {
        /// The port.
        path: PathBuf,
        /// What the OS said.
        reason: String,
    },
    /// Nothing came back before the deadline.
    #[error("no reply within {0:?}")]
    Timeout(Duration),
    /// Bytes came back but never formed a valid frame (wrong CRC or corrupted bytes).
    #[error("reply did not decode ({0} bytes received): wrong CRC or corrupted frame")]
    CorruptReply(u64),
    /// The controller answered with a Modbus exception.
    #[error("controller exception: {0}")]
    Exception(tokio_modbus::ExceptionCode),
    /// A reply to an earlier read: it echoes another request tag than the one just sent.
    #[error("late reply: it echoes request tag {echoed:#06x}, the request sent {sent:#06x}")]
    LateReply {
        /// The tag this request wrote.
        sent: u16,
        /// The tag the reply echoes.
        echoed: u16,
    },
    /// A reply of another function than the request's: the late answer to an earlier request.
    #[error(
        "reply of function {got:#04x} to a request of function {sent:#04x}: a late reply to an earlier request"
    )]
    ForeignReply {
        /// The request's function code.
        sent: u8,
        /// The reply's function code.
        got: u8,
    },
    /// The reply decoded but did not match the request.
    #[error("reply does not match the request: {0}")]
    Protocol(String),
    /// The port failed.
    #[error("serial I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// How the port was set up for RS-485.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rs485Mode {
    /// The kernel drives the transceiver's direction pin (TIOCSRS485 accepted).
    Kernel,
    /// The port has no RS-485 mode (a USB adapter with automatic direction, or a pty).
    NotSupported,
}

/// A serial port that counts the bytes it receives.
#[derive(Debug)]
struct CountingPort {
    inner: SerialStream,
    received: Arc<AtomicU64>,
}

impl LinkError {
    /// Whether the reply answered an earlier request (a late reply).
    pub fn is_late_reply(&self) -> bool {
        matches!(self, Self::LateReply { .. } | Self::ForeignReply { .. })
    }
}

/// The next request tag after `tag`, never 0 (the value a controller holds at power-up).
fn next_tag(tag: u16) -> u16 {
    match tag.wrapping_add(1) {
        0 => 1,
        t => t,
    }
}

/// A first tag that differs from run to run, so a reply to an earlier run's request is
/// unlikely to echo a tag this run sends soon.
fn first_tag() -> u16 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() ^ (d.as_secs() as u32))
        .unwrap_or(0);
    next_tag((nanos ^ (nanos >> 16)) as u16)
}

impl AsyncRead for CountingPort {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let poll = Pin::new(&mut self.inner).poll_read(cx, buf);
        let got = buf.filled().len().saturating_sub(before);
        self.received.fetch_add(got as u64, Ordering::Relaxed);
        poll
    }
}

impl AsyncWrite for CountingPort {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
    ) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// Ask the kernel to drive the RS-485 direction pin; ports without the mode refuse, quietly.
fn enable_rs485(port: &SerialStream) -> Rs485Mode {
    use std::os::fd::AsRawFd;
    /// `struct serial_rs485` from linux/serial.h.
    #[repr(C)]
    struct SerialRs485 {
        flags: u32,
        delay_rts_before_send: u32,
        delay_rts_after_send: u32,
        padding: [u32; 5],
    }
    const SER_RS485_ENABLED: u32 = 1 << 0;
    const SER_RS485_RTS_ON_SEND: u32 = 1 << 1;
    const TIOCSRS485: u32 = 0x542F;
    nix::ioctl_write_ptr_bad!(set_rs485, TIOCSRS485, SerialRs485);
    let cfg = SerialRs485 {
        flags: SER_RS485_ENABLED | SER_RS485_RTS_ON_SEND,
        delay_rts_before_send: 0,
        delay_rts_after_send: 0,
        padding: [0; 5],
    };
    // SAFETY: the fd is open for the life of `port`, and `cfg` is a valid serial_rs485.
    match unsafe { set_rs485(port.as_raw_fd(), &cfg) } {
        Ok(_) => Rs485Mode::Kernel,
        Err(e) => {
            tracing::debug!(error = %e, "port has no kernel RS-485 mode; using it as a plain UART");
            Rs485Mode::NotSupported
        }
    }
}

/// The master side of the reel link.
pub struct ModbusLink {
    path: PathBuf,
    baud_rate_bit_s: u32,
    slave: Slave,
    context: Option<Context>,
    received: Arc<AtomicU64>,
    rs485: Option<Rs485Mode>,
    opens: u64,
    tag: u16,
}

impl std::fmt::Debug for ModbusLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModbusLink")
            .field("path", &self.path)
            .field("connected", &self.context.is_some())
            .field("rs485", &self.rs485)
            .field("opens", &self.opens)
            .finish()
    }
}

impl ModbusLink {
    /// A link to `path`; the port opens on the first request.
    pub fn new(path: &Path, baud_rate_bit_s: u32, slave_id: u8) -> Self {
        Self {
            path: path.to_path_buf(),
            baud_rate_bit_s,
            slave: Slave(slave_id),
            context: None,
            received: Arc::new(AtomicU64::new(0)),
            rs485: None,
            opens: 0,
            tag: first_tag(),
        }
    }

    /// How the port was last set up, once opened.
    pub fn rs485_mode(&self) -> Option<Rs485Mode> {
        self.rs485
    }

    /// How many times the port has been opened (the first open and every reconnection).
    pub fn opens(&self) -> u64 {
        self.opens
    }

    /// Close the port; the next request reopens it.
    pub fn close(&mut self) {
        self.context = None;
    }

    fn context(&mut self) -> Result<&mut Context, LinkError> {
        if self.context.is_none() {
            let open_error = |e: tokio_serial::Error| LinkError::Open {
                path: self.path.clone(),
                reason: e.to_string(),
            };
            let port = tokio_serial::new(self.path.to_string_lossy(), self.baud_rate_bit_s)
                .open_native_async()
                .map_err(open_error)?;
            self.rs485 = Some(enable_rs485(&port));
            // Drop whatever a previous exchange left in the line.
            port.clear(tokio_serial::ClearBuffer::All)
                .map_err(open_error)?;
            let counted = CountingPort {
                inner: port,
                received: Arc::clone(&self.received),
            };
            self.context = Some(tokio_modbus::client::rtu::attach_slave(counted, self.slave));
            self.opens += 1;
        }
        self.context
            .as_mut()
            .ok_or_else(|| LinkError::Protocol("port not open".into()))
    }

    async fn exchange<T, F>(&mut self, timeout: Duration, request: F) -> Result<T, LinkError>
    where
        F: for<'a> FnOnce(
            &'a mut Context,
        ) -> Pin<
            Box<dyn std::future::Future<Output = tokio_modbus::Result<T>> + Send + 'a>,
        >,
    {
        let before = self.received.load(Ordering::Relaxed);
        let ctx = self.context()?;
        let outcome = tokio::time::timeout(timeout, request(ctx)).await;
        let result = match outcome {
            Ok(Ok(Ok(value))) => return Ok(value),
            Ok(Ok(Err(code))) => LinkError::Exception(code),
            Ok(Err(tokio_modbus::Error::Transport(e))) => LinkError::Io(e),
            Ok(Err(tokio_modbus::Error::Protocol(
                tokio_modbus::ProtocolError::FunctionCodeMismatch { request, result },
            ))) => LinkError::ForeignReply {
                sent: request.value(),
                got: match &result {
                    Ok(response) => response.function_code().value(),
                    Err(exception) => exception.function.value(),
                },
            },
            Ok(Err(tokio_modbus::Error::Protocol(e))) => LinkError::Protocol(e.to_string()),
            Err(_) => {
                let got = self.received.load(Ordering::Relaxed).wrapping_sub(before);
                if got > 0 {
                    LinkError::CorruptReply(got)
                } else {
                    LinkError::Timeout(timeout)
                }
            }
        };
        self.close();
        Err(result)
    }

    /// The tag the last tagged read sent.
    pub fn last_tag(&self) -> u16 {
        self.tag
    }

    /// Read the input block, tagged: one function 0x17 request writes a fresh tag and reads
    /// the input block with the controller's echo of the tag. A reply that echoes another tag
    /// answers an earlier request: it is dropped, the port closed, and
    /// [`LinkError::LateReply`] returned, so only a fresh sample ever comes back.
    pub async fn read_inputs(&mut self, timeout: Duration) -> Result<Inputs, LinkError> {
        self.tag = next_tag(self.tag);
        let tag = self.tag;
        let words = self
            .exchange(timeout, move |ctx| {
                Box::pin(async move {
                    ctx.read_write_multiple_registers(
                        registers::MIRROR_BASE,
                        registers::TAGGED_READ_COUNT,
                        registers::holding::REQUEST_TAG,
                        &[tag],
                    )
                    .await
                })
            })
            .await?;
        let tagged = TaggedInputs::decode(&words).map_err(|e| {
            self.close();
            LinkError::Protocol(e.to_string())
        })?;
        if tagged.tag_echo != tag {
            self.close();
            return Err(LinkError::LateReply {
                sent: tag,
                echoed: tagged.tag_echo,
            });
        }
        Ok(tagged.inputs)
    }

    /// Write the holding block.
    pub async fn write_outputs(
        &mut self,
        outputs: &Outputs,
        timeout: Duration,
    ) -> Result<(), LinkError> {
        let words = outputs.encode();
        self.exchange(timeout, move |ctx| {
            Box::pin(async move {
                ctx.write_multiple_registers(registers::HOLDING_BASE, &words)
                    .await
            })
        })
        .await
    }

    /// Read the holding block back.
    pub async fn read_outputs(&mut self, timeout: Duration) -> Result<Outputs, LinkError> {
        let words = self
            .exchange(timeout, |ctx| {
                Box::pin(
                    ctx.read_holding_registers(registers::HOLDING_BASE, registers::HOLDING_COUNT),
                )
            })
            .await?;
        Outputs::decode(&words).map_err(|e| {
            self.close();
            LinkError::Protocol(e.to_string())
        })
    }
}
