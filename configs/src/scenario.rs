//! Scenarios: which rig and gains, how long, the seed, and what each simulator should do.

use crate::validate::Checker;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A run of the testbed, simulated or real.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in logs and the summary.
    pub name: String,
    /// What the run shows, for the reader of the file and the log.
    #[serde(default)]
    pub description: String,
    /// Seed of every random process in the simulated rig.
    pub seed: u64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Errors are measured from this time on, s.
    pub settle_s: f64,
    /// Rig file, relative to this file.
    pub rig: PathBuf,
    /// Gains file, relative to this file.
    pub gains: PathBuf,
    /// Tolerances the run is judged by.
    pub tolerances: Tolerances,
    /// What each simulator does.
    pub simulators: Vec<ScenarioSimulator>,
    /// A reel bench run instead of free flight, where present.
    #[serde(default)]
    pub reel_bench: Option<crate::reel::ReelBench>,
    /// A formation deployment, where present.
    #[serde(default)]
    pub deployment: Option<crate::deployment::Deployment>,
    /// Faults injected into the simulated rig, to show how the flight software reacts.
    #[serde(default)]
    pub faults: Vec<Fault>,
}

/// A fault injected into a simulated run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    /// Which simulator it hits.
    pub simulator: u8,
    /// When it starts, s.
    pub at_s: f64,
    /// What fails.
    pub kind: FaultKind,
}

/// What a fault breaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// The position-determination service stops sending fixes.
    CameraLoss,
    /// The position-determination service keeps sending the last fix, re-stamped as new
    /// (the frozen-pose failure of other testbeds).
    FrozenPose,
    /// The gyro stops sending.
    GyroLoss,
    /// The flight loop hangs and stops refreshing the valves.
    LoopStall,
}

/// How close counts as "at the target".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// Position tolerance, m.
    pub position_m: f64,
    /// Heading tolerance, deg.
    pub heading_deg: f64,
}

/// A planar pose on the floor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, deg, counter-clockwise from the floor's x axis.
    pub heading_deg: f64,
}

/// One simulator's part in a scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSimulator {
    /// Which simulator of the rig.
    pub id: u8,
    /// Where it starts, at rest.
    pub initial: Pose,
    /// What it is asked to do.
    pub reference: Reference,
    /// True thrust of each valve relative to the rig file's value (real valves differ by
    /// 10-15 %); the flight software does not know this. Default: all 1.
    #[serde(default)]
    pub true_thrust_scale: Option<Vec<f64>>,
}

/// The commanded motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Reference {
    /// Hold a pose.
    Hold {
        /// The pose to hold.
        target: Pose,
    },
    /// Move from the initial pose to a target along a smooth (minimum-jerk) path, then hold.
    Slew(SlewReference),
    /// Drive from the initial pose at a constant velocity (after a smooth ramp), heading held,
    /// with no end: a test of the floor-edge braking, which is what stops it.
    Drive(DriveReference),
}

/// A drive at a constant velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveReference {
    /// When the ramp up starts, s.
    pub start_s: f64,
    /// How long the minimum-jerk ramp from rest to the velocity takes, s.
    pub ramp_s: f64,
    /// The floor-frame velocity, m/s.
    pub velocity_m_s: [f64; 2],
}

/// A smooth move to a target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlewReference {
    /// When the move starts, s.
    pub start_s: f64,
    /// How long the move takes, s.
    pub duration_s: f64,
    /// Where it ends.
    pub target: Pose,
}

impl Reference {
    /// The pose held at the end; a drive has none.
    pub fn final_pose(&self) -> Option<Pose> {
        match self {
            Reference::Hold { target } => Some(*target),
            Reference::Slew(s) => Some(s.target),
            Reference::Drive(_) => None,
        }
    }
}

impl Scenario {
    pub(crate) fn check(&self, c: &mut Checker) {
        if self.name.trim().is_empty() {
            c.fail("name", "must not be empty");
        }
        c.positive("duration_s", self.duration_s);
        c.non_negative("settle_s", self.settle_s);
        if self.settle_s >= self.duration_s {
            c.fail("settle_s", "must be shorter than duration_s");
        }
        c.positive("tolerances.position_m", self.tolerances.position_m);
        c.positive("tolerances.heading_deg", self.tolerances.heading_deg);
        if self.simulators.is_empty() {
            c.fail("simulators", "at least one simulator is needed");
        }
        for (i, s) in self.simulators.iter().enumerate() {
            let key = |f: &str| format!("simulators[{i}].{f}");
            check_pose(c, &key("initial"), &s.initial);
            match &s.reference {
                Reference::Hold { target } => check_pose(c, &key("reference.target"), target),
                Reference::Slew(r) => {
                    c.non_negative(&key("reference.start_s"), r.start_s);
                    c.positive(&key("reference.duration_s"), r.duration_s);
                    check_pose(c, &key("reference.target"), &r.target);
                }
                Reference::Drive(d) => {
                    c.non_negative(&key("reference.start_s"), d.start_s);
                    c.positive(&key("reference.ramp_s"), d.ramp_s);
                    for (axis, v) in d.velocity_m_s.iter().enumerate() {
                        c.in_range(
                            &key(&format!("reference.velocity_m_s[{axis}]")),
                            *v,
                            -1.0,
                            1.0,
                        );
                    }
                }
            }
            if let Some(scale) = &s.true_thrust_scale {
                if scale.len() != rig_api::THRUSTER_COUNT {
                    c.fail(
                        key("true_thrust_scale"),
                        format!(
                            "needs one value per thruster ({}), found {}",
                            rig_api::THRUSTER_COUNT,
                            scale.len()
                        ),
                    );
                }
                for (j, v) in scale.iter().enumerate() {
                    c.in_range(&format!("{}[{j}]", key("true_thrust_scale")), *v, 0.0, 2.0);
                }
            }
            if self.simulators[..i].iter().any(|o| o.id == s.id) {
                c.fail(key("id"), format!("simulator {} appears twice", s.id));
            }
        }
        for (i, f) in self.faults.iter().enumerate() {
            f.check(c, &format!("faults[{i}]"), &self.simulators);
        }
        if let Some(d) = &self.deployment {
            d.check(c);
        }
        if let Some(r) = &self.reel_bench {
            r.check(c);
        }
    }
}

impl Fault {
    pub(crate) fn check(&self, c: &mut Checker, key: &str, simulators: &[ScenarioSimulator]) {
        c.non_negative(&format!("{key}.at_s"), self.at_s);
        if !simulators.iter().any(|s| s.id == self.simulator) {
            c.fail(
                format!("{key}.simulator"),
                format!("simulator {} is not in this scenario", self.simulator),
            );
        }
    }
}

fn check_pose(c: &mut Checker, key: &str, p: &Pose) {
    c.finite(&format!("{key}.x_m"), p.x_m);
    c.finite(&format!("{key}.y_m"), p.y_m);
    c.finite(&format!("{key}.heading_deg"), p.heading_deg);
}
