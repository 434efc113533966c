//! The thruster valves on the Linux GPIO character device.

use crate::hw::clock::MonotonicEpoch;
use crate::hw::heartbeat::HeartbeatOutput;
use crate::hw::pwm::{OutputLines, PwmExecutor, PwmStatus, PwmTiming};
use gpiocdev::line::{Value, Values};
use rig_api::{THRUSTER_COUNT, ValveBank, ValveCommand, ValveError};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The GPIO lines of the eight valves.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ValveOutputs {
    /// GPIO character device, e.g. /dev/gpiochip0.
    pub chip_path: PathBuf,
    /// Line offset of each valve, in thruster order (T1..T8).
    pub line_offsets: [u32; THRUSTER_COUNT],
    /// True if a low line opens the valve (driver board inverts).
    #[serde(default)]
    pub active_low: bool,
}

/// The heartbeat's GPIO line.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatLine {
    /// GPIO character device.
    pub chip_path: PathBuf,
    /// Line offset.
    pub line_offset: u32,
}

/// Eight GPIO output lines, requested as outputs driven inactive (valves closed).
#[derive(Debug)]
pub struct GpioLines {
    request: gpiocdev::Request,
    offsets: [u32; THRUSTER_COUNT],
    values: Values,
}

impl GpioLines {
    /// Request the configured lines as outputs, initially inactive.
    pub fn open(config: &ValveOutputs) -> Result<Self, ValveError> {
        let mut builder = gpiocdev::Request::builder();
        builder
            .on_chip(&config.chip_path)
            .with_consumer("firmware-host valves")
            .with_lines(&config.line_offsets);
        if config.active_low {
            builder.as_active_low();
        }
        builder.as_output(Value::Inactive);
        let request = builder
            .request()
            .map_err(|e| ValveError::Device(format!("{}: {e}", config.chip_path.display())))?;
        let mut values = Values::default();
        for offset in config.line_offsets {
            values.set(offset, Value::Inactive);
        }
        Ok(GpioLines {
            request,
            offsets: config.line_offsets,
            values,
        })
    }
}

impl OutputLines for GpioLines {
    fn set(&mut self, levels: [bool; THRUSTER_COUNT]) -> Result<(), ValveError> {
        for (offset, open) in self.offsets.iter().zip(levels) {
            self.values
                .set(*offset, if open { Value::Active } else { Value::Inactive });
        }
        self.request
            .set_values(&self.values)
            .map_err(|e| ValveError::Write(e.to_string()))
    }
}

/// The valve bank of the rig: GPIO outputs driven by the PWM executor and its deadman.
#[derive(Debug)]
pub struct GpioValveBank {
    executor: PwmExecutor<GpioLines>,
}

impl GpioValveBank {
    /// Open the lines and start the executor.
    pub fn open(
        config: &ValveOutputs,
        epoch: MonotonicEpoch,
        timing: PwmTiming,
    ) -> Result<Self, ValveError> {
        let lines = GpioLines::open(config)?;
        Ok(GpioValveBank {
            executor: PwmExecutor::start(lines, epoch, timing)?,
        })
    }

    /// Edge timing and counters of the executor.
    pub fn status(&self) -> PwmStatus {
        self.executor.status()
    }
}

impl ValveBank for GpioValveBank {
    fn apply(&mut self, command: &ValveCommand) -> Result<(), ValveError> {
        self.executor.apply(command)
    }

    fn close_all(&mut self, reason: &str) -> Result<(), ValveError> {
        self.executor.close_all(reason)
    }
}

/// The watchdog heartbeat on one GPIO output line, requested low.
#[derive(Debug)]
pub struct GpioHeartbeat {
    request: gpiocdev::Request,
    offset: u32,
    level: bool,
}

impl GpioHeartbeat {
    /// Request the line as an output, initially low.
    pub fn open(line: &HeartbeatLine) -> Result<Self, ValveError> {
        let request = gpiocdev::Request::builder()
            .on_chip(&line.chip_path)
            .with_consumer("firmware-host heartbeat")
            .with_line(line.line_offset)
            .as_output(Value::Inactive)
            .request()
            .map_err(|e| ValveError::Device(format!("{}: {e}", line.chip_path.display())))?;
        Ok(GpioHeartbeat {
            request,
            offset: line.line_offset,
            level: false,
        })
    }
}

impl HeartbeatOutput for GpioHeartbeat {
    fn toggle(&mut self) -> Result<bool, ValveError> {
        let level = !self.level;
        let value = if level {
            Value::Active
        } else {
            Value::Inactive
        };
        self.request
            .set_value(self.offset, value)
            .map_err(|e| ValveError::Write(e.to_string()))?;
        self.level = level;
        Ok(level)
    }
}
