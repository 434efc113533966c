//! Formation deployment: the virtual structure and the Deployment I / II profiles.
//!
//! The `[deployment]` section of a scenario describes a spinning three-body formation that
//! deploys from spin radius `lambda_start * r0_m` to `lambda_end * r0_m` (SPEC sections 2-5).
//! The planner turns it into one profile file per simulator.

use crate::validate::Checker;
use serde::{Deserialize, Serialize};

/// How the spin-rate command is generated during deployment (paper section IV).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DeploymentKind {
    /// Deployment I: an angular-momentum profile (Eq. 44-52).
    #[serde(rename = "I")]
    MomentumProfile,
    /// Deployment II: a tether-tension profile (Eq. 53-54).
    #[serde(rename = "II")]
    TensionProfile,
}

impl DeploymentKind {
    /// The paper's name: "I" or "II".
    pub fn label(self) -> &'static str {
        match self {
            DeploymentKind::MomentumProfile => "I",
            DeploymentKind::TensionProfile => "II",
        }
    }
}

/// A formation deployment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Deployment {
    /// Which command generation: "I" (momentum profile) or "II" (tension profile).
    pub kind: DeploymentKind,
    /// Rig simulator id at virtual-structure slot 1, 2 and 3 (tether j runs from slot j to
    /// slot j+1, mod 3).
    pub simulator_ids: [u8; 3],
    /// The virtual structure's centre on the floor (q_vs, held fixed), m.
    pub centre_m: [f64; 2],
    /// Angle of slot 1 from the floor's x axis at the start, deg.
    pub initial_phase_deg: f64,
    /// Radius of the unscaled structure, |r_j0|, m.
    pub r0_m: f64,
    /// Scale factor at the start (d_s = lambda_start r0).
    pub lambda_start: f64,
    /// Scale factor at the end (d_e = lambda_end r0).
    pub lambda_end: f64,
    /// Spin rate before deployment, w_s, rad/s (counter-clockwise positive).
    pub spin_start_rad_s: f64,
    /// Spin-up before the deployment, s: the spin rises from `spin_up_from_rad_s` to w_s at
    /// the start radius with a half cosine from t = 0, ending by t_sd. Absent or 0: the run
    /// starts on the spun-up formation.
    #[serde(default)]
    pub spin_up_s: f64,
    /// The spin the spin-up starts from, rad/s, at least 0 and below w_s.
    #[serde(default)]
    pub spin_up_from_rad_s: f64,
    /// The lowest tension command the plan gives any tether, N (0.01 to 10 on load; the
    /// profile's commands are checked against the reel's limits when it is armed). The plan
    /// holds the command at the larger of this and the reel's `tension_min_n` where the spin
    /// holds less (a spin-up from rest), and asks each body's thrusters for the difference,
    /// sqrt(3) times it, outward. Absent: the plan's command is the equilibrium tension alone.
    #[serde(default)]
    pub min_tension_command_n: Option<f64>,
    /// Spin rate after deployment, w_e, rad/s.
    pub spin_end_rad_s: f64,
    /// Fraction of the deployment time at constant radius rate (Eq. 43), in [0, 1).
    pub gamma: f64,
    /// Share X of the angular-momentum change given during deployment (Eq. 45), -1 to 3;
    /// Deployment I.
    pub momentum_share_x: f64,
    /// Heading of each body's x axis relative to its outward radial line, deg.
    pub body_heading_offset_deg: f64,
    /// Where tether j leaves simulator j (toward slot j+1), body frame, m.
    pub tether_out_attach_m: [f64; 2],
    /// Where tether j-1 (from slot j-1) is attached on simulator j, body frame, m.
    pub tether_in_attach_m: [f64; 2],
    /// Step of the profile files, ms; at most the control cycle.
    pub profile_step_ms: u32,
    /// The bodies the structure is made of. Absent: the rig's simulators (`[body]` of the
    /// rig file). The orbit case gives its own, since the paper's spacecraft are not the
    /// rig's simulators.
    #[serde(default)]
    pub body: Option<DeploymentBody>,
    /// Largest distance of a simulator's initial position from its planned start slot that
    /// the runner accepts, m (default 0.01: rounding in the file). Within it, each line is
    /// laid at the distance its attachment points actually start at; beyond it the run is
    /// refused.
    #[serde(default = "default_start_pose_tolerance_m")]
    pub start_pose_tolerance_m: f64,
    /// Largest heading error of a simulator's initial pose from its planned start that the
    /// runner accepts, deg (default 1).
    #[serde(default = "default_start_pose_tolerance_deg")]
    pub start_pose_tolerance_deg: f64,
    /// The event times of Fig. 11.
    pub schedule: DeploymentSchedule,
    /// Gains of the virtual-structure dynamics (Eq. 34-35).
    pub vs_gains: VirtualStructureGains,
}

/// The range `min_tension_command_n` may take, N.
pub const MIN_TENSION_COMMAND_N: (f64, f64) = (0.01, 10.0);

fn default_start_pose_tolerance_m() -> f64 {
    0.01
}

fn default_start_pose_tolerance_deg() -> f64 {
    1.0
}

/// Mass and inertia of each body of the structure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentBody {
    /// Mass of each body, M = m_vs, kg.
    pub mass_kg: f64,
    /// Inertia of each body about the spin axis, I_jvs, kg m^2.
    pub inertia_kg_m2: f64,
}

/// The event times of the paper's Fig. 11: [t_sd, t1, t2, t_ed, t_sa, t3, t4, t_ea].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentSchedule {
    /// Deployment I: torque starts ramping up, s.
    pub t_sd_s: f64,
    /// Deployment starts (radius starts to grow), s.
    pub t1_s: f64,
    /// Deployment ends, s.
    pub t2_s: f64,
    /// Deployment I: the torque during deployment has ramped down, s.
    pub t_ed_s: f64,
    /// Deployment I: the torque after deployment starts ramping up, s.
    pub t_sa_s: f64,
    /// Deployment I: that torque is fully up, s.
    pub t3_s: f64,
    /// Deployment I: that torque starts ramping down, s.
    pub t4_s: f64,
    /// Deployment I: that torque has ramped down, s.
    pub t_ea_s: f64,
}

impl DeploymentSchedule {
    /// The times in the paper's order, with their key names.
    pub fn named(&self) -> [(&'static str, f64); 8] {
        [
            ("t_sd_s", self.t_sd_s),
            ("t1_s", self.t1_s),
            ("t2_s", self.t2_s),
            ("t_ed_s", self.t_ed_s),
            ("t_sa_s", self.t_sa_s),
            ("t3_s", self.t3_s),
            ("t4_s", self.t4_s),
            ("t_ea_s", self.t_ea_s),
        ]
    }
}

/// Gains of the virtual structure, as natural frequency and damping so that one set suits a
/// structure whose inertia grows by orders of magnitude while it deploys.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VirtualStructureGains {
    /// Spin-attitude loop natural frequency, rad/s (K_e = I_vs w_n^2).
    pub attitude_natural_frequency_rad_s: f64,
    /// Spin-attitude loop damping ratio (K_w = 2 zeta w_n I_vs).
    pub attitude_damping_ratio: f64,
    /// Scale loop natural frequency, rad/s (K_lambda = w_n^2).
    pub scale_natural_frequency_rad_s: f64,
    /// Scale loop damping ratio (K_lambda' = 2 zeta w_n).
    pub scale_damping_ratio: f64,
}

impl Deployment {
    pub(crate) fn check(&self, c: &mut Checker) {
        let key = |f: &str| format!("deployment.{f}");
        // A start pose further off than a tenth of a metre or 10 deg is not a start-pose
        // error but another formation.
        c.in_range(
            &key("start_pose_tolerance_m"),
            self.start_pose_tolerance_m,
            0.0,
            0.1,
        );
        c.in_range(
            &key("start_pose_tolerance_deg"),
            self.start_pose_tolerance_deg,
            0.0,
            10.0,
        );
        for (i, id) in self.simulator_ids.iter().enumerate() {
            if self.simulator_ids[..i].contains(id) {
                c.fail(
                    key("simulator_ids"),
                    format!("simulator {id} appears twice"),
                );
            }
        }
        c.finite(&key("centre_m[0]"), self.centre_m[0]);
        c.finite(&key("centre_m[1]"), self.centre_m[1]);
        c.finite(&key("initial_phase_deg"), self.initial_phase_deg);
        c.positive(&key("r0_m"), self.r0_m);
        c.positive(&key("lambda_start"), self.lambda_start);
        c.positive(&key("lambda_end"), self.lambda_end);
        c.positive(&key("spin_start_rad_s"), self.spin_start_rad_s);
        c.positive(&key("spin_end_rad_s"), self.spin_end_rad_s);
        // gamma = 1 would leave no time for the half-cosine rise and fall.
        if c.finite(&key("gamma"), self.gamma) && !(0.0..1.0).contains(&self.gamma) {
            c.fail(
                key("gamma"),
                format!("must be in [0, 1), got {}", self.gamma),
            );
        }
        c.in_range(&key("momentum_share_x"), self.momentum_share_x, -1.0, 3.0);
        c.finite(
            &key("body_heading_offset_deg"),
            self.body_heading_offset_deg,
        );
        for (name, p) in [
            ("tether_out_attach_m", self.tether_out_attach_m),
            ("tether_in_attach_m", self.tether_in_attach_m),
        ] {
            c.finite(&key(&format!("{name}[0]")), p[0]);
            c.finite(&key(&format!("{name}[1]")), p[1]);
        }
        if self.profile_step_ms == 0 {
            c.fail(key("profile_step_ms"), "must be greater than 0");
        }
        if let Some(b) = &self.body {
            c.positive(&key("body.mass_kg"), b.mass_kg);
            c.positive(&key("body.inertia_kg_m2"), b.inertia_kg_m2);
        }
        if c.finite(&key("spin_up_s"), self.spin_up_s)
            && self.schedule.t_sd_s.is_finite()
            && !(0.0..=self.schedule.t_sd_s).contains(&self.spin_up_s)
        {
            c.fail(
                key("spin_up_s"),
                format!(
                    "must be between 0 and schedule.t_sd_s ({} s): the spin-up ends before the \
                     deployment's torque starts, got {}",
                    self.schedule.t_sd_s, self.spin_up_s
                ),
            );
        }
        if c.finite(&key("spin_up_from_rad_s"), self.spin_up_from_rad_s)
            && self.spin_start_rad_s.is_finite()
            && !(0.0..self.spin_start_rad_s).contains(&self.spin_up_from_rad_s)
        {
            c.fail(
                key("spin_up_from_rad_s"),
                format!(
                    "must be at least 0 and below spin_start_rad_s ({} rad/s), got {}",
                    self.spin_start_rad_s, self.spin_up_from_rad_s
                ),
            );
        }
        if let Some(t) = self.min_tension_command_n {
            // The reel's own limits (rig.toml [reel.limits], 0.3 .. 4 N shipped) are checked
            // when the profile is armed; this bounds the number to what a reel can hold at all.
            c.in_range(
                &key("min_tension_command_n"),
                t,
                MIN_TENSION_COMMAND_N.0,
                MIN_TENSION_COMMAND_N.1,
            );
        }
        let times = self.schedule.named();
        let mut all_finite = true;
        for (name, t) in times {
            all_finite &= c.finite(&key(&format!("schedule.{name}")), t);
        }
        if all_finite {
            c.non_negative(&key("schedule.t_sd_s"), self.schedule.t_sd_s);
            // Ramps divide by their length, so their ends must be strictly ordered; the gap
            // between the two torque phases and the hold may be empty.
            let strict = [true, true, true, false, true, false, true];
            for (w, strict) in times.windows(2).zip(strict) {
                let (a, b) = (w[0], w[1]);
                let bad = if strict { b.1 <= a.1 } else { b.1 < a.1 };
                if bad {
                    let rel = if strict {
                        "later than"
                    } else {
                        "no earlier than"
                    };
                    c.fail(
                        key(&format!("schedule.{}", b.0)),
                        format!("must be {rel} {} ({} s), got {} s", a.0, a.1, b.1),
                    );
                }
            }
        }
        let g = &self.vs_gains;
        c.positive(
            &key("vs_gains.attitude_natural_frequency_rad_s"),
            g.attitude_natural_frequency_rad_s,
        );
        c.positive(
            &key("vs_gains.attitude_damping_ratio"),
            g.attitude_damping_ratio,
        );
        c.positive(
            &key("vs_gains.scale_natural_frequency_rad_s"),
            g.scale_natural_frequency_rad_s,
        );
        c.positive(&key("vs_gains.scale_damping_ratio"), g.scale_damping_ratio);
    }
}
