//! The tether reel: its mechanism (rig), its loop gains, and the reel bench scenario.

use serde::{Deserialize, Serialize};

/// Placeholder until this section is specified.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelRig {}

/// Placeholder until this section is specified.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelGains {}

/// Placeholder until this section is specified.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelBench {}
