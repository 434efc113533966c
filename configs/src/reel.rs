//! The tether reel: its mechanism (rig), its loop gains, and the reel bench scenario.
//!
//! Sign conventions used throughout: motor torque and shaft speed are positive in the
//! reel-in direction; tether rate is positive paying out.

use crate::validate::Checker;
use serde::{Deserialize, Serialize};

/// The reel mechanism (rig.toml `[reel]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelRig {
    /// The RS-485 link to the reel's I/O controller.
    pub link: ReelLink,
    /// Period of the tension loop, ms (read inputs, PID, write outputs).
    pub loop_period_ms: u32,
    /// SCHED_FIFO priority of the tension-loop thread (1..=99), 0 for normal scheduling; where
    /// the OS refuses it the loop runs at normal priority and says so.
    pub loop_rt_priority: u8,
    /// Radius of the outer drum driven by motor B, m.
    pub drum_radius_m: f64,
    /// Radius of the empty spool core driven by motor A, m.
    pub spool_core_radius_m: f64,
    /// Growth of the spool radius per metre of tether wound, m/m.
    pub spool_growth_m_per_m: f64,
    /// Total tether on the reel, m (deployed length = total - wound).
    pub tether_total_length_m: f64,
    /// Tether wound on the spool when the encoder reads zero, m.
    pub wound_at_zero_count_m: f64,
    /// Spool encoder counts per spool revolution.
    pub encoder_counts_per_rev: f64,
    /// Laser displacement sensor reading with an empty spool, mm.
    pub laser_empty_spool_mm: f64,
    /// Motor A (spool).
    pub motor_a: ReelMotor,
    /// Motor B (outer drum).
    pub motor_b: ReelMotor,
    /// Gauge A: inner (spool-side) tension.
    pub gauge_a: GaugeCalibration,
    /// Gauge B: outer tension.
    pub gauge_b: GaugeCalibration,
    /// Gauge C: outer tension, at the exit pulley (averaged with B).
    pub gauge_c: GaugeCalibration,
    /// Tension limits and fault detection.
    pub limits: ReelLimits,
    /// The holding brake and the controlled stop that comes before it.
    pub brake: ReelBrake,
    /// Parameters only the simulated twin uses.
    pub twin: ReelTwin,
}

/// The serial link to the reel controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelLink {
    /// Modbus slave address of the reel controller (1..=247).
    pub slave_id: u8,
    /// Line speed, bit/s.
    pub baud_rate_bit_s: u32,
    /// Longest wait for a reply, ms; a request also never waits past the end of its loop
    /// period, so the loop keeps its period while the controller is silent.
    pub response_timeout_ms: u32,
    /// Retries of a failed request within the same loop period, while time remains.
    pub max_retries: u32,
    /// Consecutive failed periods after which the link counts as down (the loops restart
    /// from rest when it returns).
    pub link_down_after_failures: u32,
    /// Silence after which the controller stops the motors on its own, ms.
    pub watchdog_timeout_ms: u16,
}

/// A brushed DC motor as seen at the shaft it drives.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelMotor {
    /// Torque constant, N m/A (equal to the back-EMF constant in V s/rad).
    pub torque_constant_nm_per_a: f64,
    /// Winding resistance, ohm.
    pub resistance_ohm: f64,
    /// Rotor, gearbox and drum inertia at the shaft, kg m^2.
    pub inertia_kg_m2: f64,
    /// Viscous friction, N m per rad/s.
    pub viscous_friction_nm_s_per_rad: f64,
    /// Coulomb friction, N m.
    pub coulomb_friction_nm: f64,
    /// Largest current the drive delivers, A.
    pub max_current_a: f64,
}

/// Strain-gauge calibration: tension = (counts - offset) / scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaugeCalibration {
    /// Reading with no load, counts.
    pub offset_counts: f64,
    /// Sensitivity, counts per N.
    pub scale_counts_per_n: f64,
}

impl GaugeCalibration {
    /// Tension for a raw reading, N.
    pub fn tension_n(&self, counts: f64) -> f64 {
        (counts - self.offset_counts) / self.scale_counts_per_n
    }
}

/// Tension limits and fault detection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelLimits {
    /// Lowest tension set-point (T_min of Eq. 39), N; above 0.
    pub tension_min_n: f64,
    /// Highest tension set-point (T_max of Eq. 39), N.
    pub tension_max_n: f64,
    /// Lowest inner (spool-side) tension allowed, N; above 0.
    pub inner_tension_min_n: f64,
    /// Outer tension below which the tether counts as going slack, N.
    pub slack_tension_n: f64,
    /// How long the tension must stay below the slack limit to count as slack, ms.
    pub slack_time_ms: u32,
    /// Outer tension above which the tether counts as over-tensioned, N.
    pub over_tension_n: f64,
    /// How long the tension must stay above the limit to count as over-tension, ms.
    pub over_tension_time_ms: u32,
    /// A fault clears once the tension is back inside its limit by this margin, N.
    pub recovery_margin_n: f64,
    /// Fastest tether speed any mode may command, m/s.
    pub max_speed_m_s: f64,
}

/// The holding brake and the controlled stop before it (rig.toml `[reel.brake]`). The brake
/// holds a line at rest; engaged on a moving drum it would stop the drum at once, and on a
/// short, stiff line the bodies' closing or parting speed would then go slack or ring the
/// line. So a `Brake` set-point while the loop is running first brings the line to rest in
/// the tension loop, then engages the brake. A fault, a lost link, a slack line or a loop that
/// was not running engages it at once.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelBrake {
    /// Deceleration of the line's speed reference during the stop, m/s^2.
    pub stop_deceleration_m_s2: f64,
    /// The line counts as at rest below this measured speed, m/s.
    pub rest_speed_m_s: f64,
    /// How long the line must stay at rest, once the reference is zero, before the brake
    /// engages, ms.
    pub rest_time_ms: u32,
    /// The brake engages after this long whether or not the line has come to rest, ms.
    pub stop_timeout_ms: u32,
}

/// Parameters of the simulated twin that the flight software never sees.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelTwin {
    /// Integration step of the twin, ms.
    pub integration_step_ms: f64,
    /// Supply voltage of the motor drives, V.
    pub supply_voltage_v: f64,
    /// Stiffness of the tether path between spool and drum (dancer spring), N/m.
    pub inner_path_stiffness_n_per_m: f64,
    /// Damping of that path while taut, N s/m.
    pub inner_path_damping_n_s_per_m: f64,
    /// True gauge offsets A, B, C, counts (the calibration may differ).
    pub gauge_offset_counts: [f64; 3],
    /// True gauge sensitivities A, B, C, counts/N.
    pub gauge_scale_counts_per_n: [f64; 3],
    /// One-sigma gauge noise, counts.
    pub gauge_noise_counts: f64,
    /// Motor current sensor resolution, A per count.
    pub current_resolution_a: f64,
}

/// The reel loops' gains (gains.toml `[reel]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelGains {
    /// Outer tension PID driving motor B.
    pub tension: TensionPidGains,
    /// Inner tension loop driving motor A.
    pub inner: InnerTensionGains,
    /// Speed and length-hold loop on motor B.
    pub speed: SpeedGains,
    /// Outer loop of Eq. 39 (firmware-host).
    pub outer: OuterLoopGains,
    /// Reactions to slack and over-tension.
    pub reactions: FaultReactions,
    /// The controlled stop before the brake.
    pub stop: StopGains,
}

/// PID on the outer tension, output a motor B torque.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensionPidGains {
    /// Proportional gain, N m per N.
    pub kp_nm_per_n: f64,
    /// Integral gain, N m per N s.
    pub ki_nm_per_n_s: f64,
    /// Derivative gain (on the measurement), N m s per N.
    pub kd_nm_s_per_n: f64,
    /// Time constant of the derivative's first-order filter, s.
    pub derivative_filter_s: f64,
    /// Motor B torque against the measured tether rate, N m per m/s. Damps the drum on a soft
    /// line without the tension derivative, whose loop gain grows with the line's stiffness.
    pub drum_damping_nm_s_per_m: f64,
    /// Back-calculation anti-windup tracking time constant, s.
    pub anti_windup_tracking_s: f64,
    /// Largest rate of change of the motor B torque command, N m/s.
    pub output_rate_limit_nm_per_s: f64,
    /// Largest rate of change of the tension set-point seen by the PID, N/s.
    pub setpoint_rate_limit_n_per_s: f64,
}

/// PI on the inner tension, output a motor A torque.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InnerTensionGains {
    /// Inner tension held by motor A, N (at least the rig's inner minimum).
    pub setpoint_n: f64,
    /// Proportional gain, N m per N.
    pub kp_nm_per_n: f64,
    /// Integral gain, N m per N s.
    pub ki_nm_per_n_s: f64,
    /// Gain from the measured spool rate to extra motor A torque, N m per m/s (helps it follow
    /// the drum while reeling).
    pub rate_feedforward_nm_s_per_m: f64,
    /// Share (0..1) of the drum's commanded acceleration fed forward to the spool, so the
    /// path between them stays taut while the drum speeds up.
    pub drum_acceleration_feedforward_ratio: f64,
}

/// Speed loop (pay out / reel in) and length hold, on motor B.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedGains {
    /// Proportional gain, N m per m/s.
    pub kp_nm_s_per_m: f64,
    /// Integral gain, N m per m.
    pub ki_nm_per_m: f64,
    /// Length hold: commanded speed per metre of length error, 1/s.
    pub length_hold_gain_per_s: f64,
    /// Time constant of the first-order filter on the encoder rate, s.
    pub rate_filter_s: f64,
}

/// SPEC Eq. 39: f = f_d + K_L (L - L_d) + K_L' (L' - L_d').
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OuterLoopGains {
    /// K_L, N/m.
    pub k_l_n_per_m: f64,
    /// K_L', N s/m.
    pub k_l_rate_n_s_per_m: f64,
    /// Largest change of the tension command per second, N/s.
    pub rate_limit_n_per_s: f64,
}

/// What the loop does on slack and over-tension.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultReactions {
    /// Speed at which the reel takes up a slack tether, m/s (reeling in).
    pub slack_take_up_speed_m_s: f64,
    /// Speed at which the reel pays out on over-tension, m/s.
    pub over_tension_pay_out_speed_m_s: f64,
}

/// The controlled stop before the brake (gains.toml `[reel.stop]`). The tension loop keeps
/// running with its set-point the tension at the stop's start plus a spring and a damper on
/// the line's length and rate about the stop's reference, which slows to rest at the rig's
/// stop deceleration. So the line's own pull slows the bodies at its end: on a short, stiff
/// line the drum cannot, it moves with them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StopGains {
    /// Tension added per m the line is longer than the stop's length reference (taken away
    /// when it is shorter), N/m.
    pub length_gain_n_per_m: f64,
    /// Tension added per m/s the line pays out faster than the stop's speed reference (taken
    /// away when it reels in faster), N s/m.
    pub speed_gain_n_s_per_m: f64,
    /// Time constant of the first-order filter the stop puts on the measured rate, on top of
    /// the speed loop's own, s.
    pub rate_filter_s: f64,
}

/// The reel bench (scenario `[reel_bench]`): one simulator held fixed, its tether tied to an
/// anchor through a spring.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReelBench {
    /// Simulator whose reel is on the bench.
    pub simulator: u8,
    /// Spring between tether end and anchor, N/m.
    pub spring_stiffness_n_per_m: f64,
    /// Damping of the spring, N s/m.
    pub spring_damping_n_s_per_m: f64,
    /// Deployed tether length at the start, m.
    pub initial_length_m: f64,
    /// Tension before the step, N.
    pub step_from_n: f64,
    /// Tension after the step, N.
    pub step_to_n: f64,
    /// When the step is commanded, s.
    pub step_at_s: f64,
    /// Settling band for the step, % of the step size.
    pub settle_band_pct: f64,
    /// When the half-cosine profile starts (from step_to_n), s.
    pub profile_start_s: f64,
    /// How long the profile takes, s.
    pub profile_duration_s: f64,
    /// Tension at the end of the profile, N.
    pub profile_to_n: f64,
    /// When the anchor starts moving toward the reel, s.
    pub slack_at_s: f64,
    /// Anchor speed toward the reel, m/s.
    pub anchor_speed_m_s: f64,
    /// How far the anchor moves, m.
    pub anchor_travel_m: f64,
}

impl ReelRig {
    pub(crate) fn check(&self, c: &mut Checker) {
        let l = &self.link;
        if !(1..=247).contains(&l.slave_id) {
            c.fail(
                "reel.link.slave_id",
                "must be a Modbus unit address, 1..=247",
            );
        }
        if l.baud_rate_bit_s < 1200 {
            c.fail("reel.link.baud_rate_bit_s", "must be at least 1200");
        }
        if l.response_timeout_ms == 0 || l.response_timeout_ms >= self.loop_period_ms {
            c.fail(
                "reel.link.response_timeout_ms",
                "must be above 0 and shorter than the loop period",
            );
        }
        if l.max_retries > 10 {
            c.fail("reel.link.max_retries", "must be at most 10");
        }
        if l.link_down_after_failures == 0 {
            c.fail("reel.link.link_down_after_failures", "must be at least 1");
        }
        if u32::from(l.watchdog_timeout_ms) <= self.loop_period_ms {
            c.fail(
                "reel.link.watchdog_timeout_ms",
                "must be longer than the loop period, or the watchdog trips in normal running",
            );
        }
        if self.loop_rt_priority > 99 {
            c.fail("reel.loop_rt_priority", "must be between 0 and 99");
        }
        if self.loop_period_ms == 0 || self.loop_period_ms > 60 {
            c.fail("reel.loop_period_ms", "must be between 1 and 60");
        }
        c.positive("reel.drum_radius_m", self.drum_radius_m);
        c.positive("reel.spool_core_radius_m", self.spool_core_radius_m);
        c.non_negative("reel.spool_growth_m_per_m", self.spool_growth_m_per_m);
        c.positive("reel.tether_total_length_m", self.tether_total_length_m);
        c.non_negative("reel.wound_at_zero_count_m", self.wound_at_zero_count_m);
        if self.wound_at_zero_count_m > self.tether_total_length_m {
            c.fail(
                "reel.wound_at_zero_count_m",
                "cannot exceed the total tether length",
            );
        }
        c.positive("reel.encoder_counts_per_rev", self.encoder_counts_per_rev);
        c.positive("reel.laser_empty_spool_mm", self.laser_empty_spool_mm);
        for (name, m) in [("motor_a", &self.motor_a), ("motor_b", &self.motor_b)] {
            let key = |f: &str| format!("reel.{name}.{f}");
            c.positive(&key("torque_constant_nm_per_a"), m.torque_constant_nm_per_a);
            c.positive(&key("resistance_ohm"), m.resistance_ohm);
            c.positive(&key("inertia_kg_m2"), m.inertia_kg_m2);
            c.non_negative(
                &key("viscous_friction_nm_s_per_rad"),
                m.viscous_friction_nm_s_per_rad,
            );
            c.non_negative(&key("coulomb_friction_nm"), m.coulomb_friction_nm);
            // The current registers carry mA in an i16.
            c.in_range(&key("max_current_a"), m.max_current_a, 1e-3, 32.0);
        }
        for (name, g) in [
            ("gauge_a", &self.gauge_a),
            ("gauge_b", &self.gauge_b),
            ("gauge_c", &self.gauge_c),
        ] {
            c.in_range(
                &format!("reel.{name}.offset_counts"),
                g.offset_counts,
                0.0,
                65535.0,
            );
            c.positive(
                &format!("reel.{name}.scale_counts_per_n"),
                g.scale_counts_per_n,
            );
        }
        let lim = &self.limits;
        c.positive("reel.limits.tension_min_n", lim.tension_min_n);
        c.positive("reel.limits.tension_max_n", lim.tension_max_n);
        if lim.tension_max_n <= lim.tension_min_n {
            c.fail("reel.limits.tension_max_n", "must exceed tension_min_n");
        }
        c.positive("reel.limits.inner_tension_min_n", lim.inner_tension_min_n);
        c.positive("reel.limits.slack_tension_n", lim.slack_tension_n);
        if lim.slack_tension_n >= lim.tension_min_n {
            c.fail(
                "reel.limits.slack_tension_n",
                "must be below tension_min_n, or every legal set-point could read as slack",
            );
        }
        if lim.over_tension_n <= lim.tension_max_n {
            c.fail("reel.limits.over_tension_n", "must exceed tension_max_n");
        }
        if lim.slack_time_ms == 0 {
            c.fail("reel.limits.slack_time_ms", "must be above 0");
        }
        if lim.over_tension_time_ms == 0 {
            c.fail("reel.limits.over_tension_time_ms", "must be above 0");
        }
        c.positive("reel.limits.recovery_margin_n", lim.recovery_margin_n);
        c.positive("reel.limits.max_speed_m_s", lim.max_speed_m_s);
        let b = &self.brake;
        c.positive(
            "reel.brake.stop_deceleration_m_s2",
            b.stop_deceleration_m_s2,
        );
        c.positive("reel.brake.rest_speed_m_s", b.rest_speed_m_s);
        if b.rest_speed_m_s.is_finite() && b.rest_speed_m_s >= lim.max_speed_m_s {
            c.fail(
                "reel.brake.rest_speed_m_s",
                "must be below reel.limits.max_speed_m_s",
            );
        }
        if b.rest_time_ms < self.loop_period_ms {
            c.fail(
                "reel.brake.rest_time_ms",
                "must be at least one loop period, or one sample decides",
            );
        }
        if b.stop_timeout_ms <= b.rest_time_ms || b.stop_timeout_ms > 5000 {
            c.fail(
                "reel.brake.stop_timeout_ms",
                "must be longer than rest_time_ms and at most 5000 ms",
            );
        }
        let t = &self.twin;
        c.in_range(
            "reel.twin.integration_step_ms",
            t.integration_step_ms,
            1e-3,
            1.0,
        );
        c.positive("reel.twin.supply_voltage_v", t.supply_voltage_v);
        c.positive(
            "reel.twin.inner_path_stiffness_n_per_m",
            t.inner_path_stiffness_n_per_m,
        );
        c.non_negative(
            "reel.twin.inner_path_damping_n_s_per_m",
            t.inner_path_damping_n_s_per_m,
        );
        for i in 0..3 {
            c.in_range(
                &format!("reel.twin.gauge_offset_counts[{i}]"),
                t.gauge_offset_counts[i],
                0.0,
                65535.0,
            );
            c.positive(
                &format!("reel.twin.gauge_scale_counts_per_n[{i}]"),
                t.gauge_scale_counts_per_n[i],
            );
        }
        c.non_negative("reel.twin.gauge_noise_counts", t.gauge_noise_counts);
        c.positive("reel.twin.current_resolution_a", t.current_resolution_a);
    }
}

impl ReelGains {
    pub(crate) fn check(&self, c: &mut Checker) {
        let t = &self.tension;
        c.non_negative("reel.tension.kp_nm_per_n", t.kp_nm_per_n);
        c.non_negative("reel.tension.ki_nm_per_n_s", t.ki_nm_per_n_s);
        c.non_negative("reel.tension.kd_nm_s_per_n", t.kd_nm_s_per_n);
        c.positive("reel.tension.derivative_filter_s", t.derivative_filter_s);
        c.non_negative(
            "reel.tension.drum_damping_nm_s_per_m",
            t.drum_damping_nm_s_per_m,
        );
        c.positive(
            "reel.tension.anti_windup_tracking_s",
            t.anti_windup_tracking_s,
        );
        c.positive(
            "reel.tension.output_rate_limit_nm_per_s",
            t.output_rate_limit_nm_per_s,
        );
        c.positive(
            "reel.tension.setpoint_rate_limit_n_per_s",
            t.setpoint_rate_limit_n_per_s,
        );
        let i = &self.inner;
        c.positive("reel.inner.setpoint_n", i.setpoint_n);
        c.non_negative("reel.inner.kp_nm_per_n", i.kp_nm_per_n);
        c.non_negative("reel.inner.ki_nm_per_n_s", i.ki_nm_per_n_s);
        c.non_negative(
            "reel.inner.rate_feedforward_nm_s_per_m",
            i.rate_feedforward_nm_s_per_m,
        );
        c.in_range(
            "reel.inner.drum_acceleration_feedforward_ratio",
            i.drum_acceleration_feedforward_ratio,
            0.0,
            1.0,
        );
        let s = &self.speed;
        c.non_negative("reel.speed.kp_nm_s_per_m", s.kp_nm_s_per_m);
        c.non_negative("reel.speed.ki_nm_per_m", s.ki_nm_per_m);
        c.non_negative(
            "reel.speed.length_hold_gain_per_s",
            s.length_hold_gain_per_s,
        );
        c.positive("reel.speed.rate_filter_s", s.rate_filter_s);
        let o = &self.outer;
        c.non_negative("reel.outer.k_l_n_per_m", o.k_l_n_per_m);
        c.non_negative("reel.outer.k_l_rate_n_s_per_m", o.k_l_rate_n_s_per_m);
        c.positive("reel.outer.rate_limit_n_per_s", o.rate_limit_n_per_s);
        let r = &self.reactions;
        c.positive(
            "reel.reactions.slack_take_up_speed_m_s",
            r.slack_take_up_speed_m_s,
        );
        c.positive(
            "reel.reactions.over_tension_pay_out_speed_m_s",
            r.over_tension_pay_out_speed_m_s,
        );
        c.non_negative(
            "reel.stop.length_gain_n_per_m",
            self.stop.length_gain_n_per_m,
        );
        c.non_negative(
            "reel.stop.speed_gain_n_s_per_m",
            self.stop.speed_gain_n_s_per_m,
        );
        c.non_negative("reel.stop.rate_filter_s", self.stop.rate_filter_s);
    }
}

impl ReelBench {
    pub(crate) fn check(&self, c: &mut Checker) {
        if self.simulator == 0 {
            c.fail("reel_bench.simulator", "ids start at 1");
        }
        c.positive(
            "reel_bench.spring_stiffness_n_per_m",
            self.spring_stiffness_n_per_m,
        );
        c.non_negative(
            "reel_bench.spring_damping_n_s_per_m",
            self.spring_damping_n_s_per_m,
        );
        c.positive("reel_bench.initial_length_m", self.initial_length_m);
        c.positive("reel_bench.step_from_n", self.step_from_n);
        c.positive("reel_bench.step_to_n", self.step_to_n);
        if (self.step_to_n - self.step_from_n).abs() < 1e-6 {
            c.fail("reel_bench.step_to_n", "must differ from step_from_n");
        }
        c.non_negative("reel_bench.step_at_s", self.step_at_s);
        c.in_range(
            "reel_bench.settle_band_pct",
            self.settle_band_pct,
            0.1,
            50.0,
        );
        if self.profile_start_s.partial_cmp(&self.step_at_s) != Some(std::cmp::Ordering::Greater) {
            c.fail("reel_bench.profile_start_s", "must come after step_at_s");
        }
        c.positive("reel_bench.profile_duration_s", self.profile_duration_s);
        c.positive("reel_bench.profile_to_n", self.profile_to_n);
        if self.slack_at_s.is_nan()
            || self.slack_at_s < self.profile_start_s + self.profile_duration_s
        {
            c.fail(
                "reel_bench.slack_at_s",
                "must come after the profile has ended",
            );
        }
        c.positive("reel_bench.anchor_speed_m_s", self.anchor_speed_m_s);
        c.positive("reel_bench.anchor_travel_m", self.anchor_travel_m);
    }
}
