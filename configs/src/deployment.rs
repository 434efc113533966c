//! Formation deployment: the virtual structure and the Deployment I / II profiles.

use serde::{Deserialize, Serialize};

/// Placeholder until this section is specified.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Deployment {}
