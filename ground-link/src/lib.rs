//! The simulators' end of the ground station's position stream: MAVLink 2 ODOMETRY over UDP
//! from the position-determination service (`vision`), read as a `rig_api::PositionFeed`.
//!
//! Kept apart from `vision` so that the on-board program and the lockstep tools can take
//! fixes from the real service without building OpenCV.
//!
//! - [`link::GroundLink`]: the on-board path. A thread of its own owns the UDP socket: it
//!   sends TIMESYNC requests to the ground station every `timesync_interval`, feeds the
//!   replies to a [`timesync::TimesyncEstimator`], answers the ground station's own TIMESYNC
//!   requests, and turns each ODOMETRY message accepted (source address, system id and
//!   component id all the ground station's; finite fields; offset converged) into a
//!   `PoseFix` with its capture time on the on-board clock, pushed into a bounded lock-free
//!   queue. [`link::FixFeed`] is the control loop's end: `next_fix` pops that queue, never
//!   reads a socket, never takes a lock, never allocates, never waits.
//!   [`link::GroundLink::stats`] (counters, [`link::GroundLinkStats`]) and
//!   [`link::GroundLink::timesync`] (the offset's health) copy what the link thread
//!   publishes under a mutex that `FixFeed` never touches: read them from a telemetry
//!   thread, not the control thread.
//! - [`station::GroundStation`]: the ground station's side on a real socket, for tests and a
//!   real-time HIL server: its own clock (monotonic time plus an offset), TIMESYNC answers on
//!   a background thread (optionally with a seeded per-leg delay), ODOMETRY sent with
//!   configurable ids.
//! - [`receiver::OdometryReceiver`]: the older non-blocking receiver polled from the caller's
//!   thread, one MAVLink system believed, capture times left on the ground station's clock;
//!   kept for the lockstep tools and `vision`'s tests;
//! - [`receiver::pose_fix`]: one ODOMETRY message to a `PoseFix`, refusing non-finite or
//!   negative fields;
//! - [`signing`]: optional MAVLink 2 message signing of both sides ([`signing::LinkKey`]
//!   from a key file, [`signing::SigningSettings`], [`signing::Signer`]);
//! - [`command::CommandLink`]: the simulator's second socket, for the operator's commands
//!   (COMMAND_LONG, answered with COMMAND_ACK), its telemetry (HEARTBEAT, ATTITUDE,
//!   LOCAL_POSITION_NED, SYS_STATUS, NAMED_VALUE_*, STATUSTEXT) and the other simulators'
//!   heartbeats; [`command::CommandPort`] is the control loop's lock-free end;
//! - [`timesync::TimesyncEstimator`]: the ground station's clock offset from MAVLink TIMESYNC
//!   round trips, pure and allocation-free.

pub mod command;
pub mod link;
pub mod params;
pub mod receiver;
pub mod signing;
pub mod station;
pub mod timesync;

pub use command::{
    CalibrationValue, CommandLink, CommandLinkConfig, CommandLinkError, CommandLinkStats,
    CommandOutcome, CommandPort, ConfigIdentity, FixedStr, IdentityError,
    MISSION_PLANNER_COMPONENT, OnboardStatus, OperatorCommand, PartHash, PeerHeartbeat,
    ReceivedCommand, SafetyState, Severity, TelemetryRates, decode_command, encode_command,
    heartbeat, heartbeat_state,
};
pub use link::{
    ClockMap, FixFeed, GroundLink, GroundLinkConfig, GroundLinkError, GroundLinkStats,
    ONBOARD_COMPUTER_COMPONENT, VISUAL_INERTIAL_ODOMETRY_COMPONENT,
};
pub use receiver::{OdometryReceiver, pose_fix};
pub use signing::{
    KEY_BYTES, KeyError, LinkKey, Signer, SigningRefusals, SigningSettings, Verdict,
};
pub use station::{
    GroundStation, GroundStationConfig, GroundStationError, LegDelay, StationClock, StationFix,
};
pub use timesync::{
    InvalidTimesyncConfig, Rejection, ReplyOutcome, TimesyncConfig, TimesyncEstimator,
    TimesyncEvent, TimesyncHealth, TimesyncRejections, answer, request, request_message,
};
