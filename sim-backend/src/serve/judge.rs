//! Judging a real-time run with the lockstep runner's judges.
//!
//! Serve keeps the truth at every control cycle of the plant: each body, and the line its
//! reel pays out. What the judges also need of the flight software (the force each cycle
//! delivered, the reel's tension set-point) is in each program's flight log, so the run is
//! judged once the logs are complete: every recorded cycle is paired with the cycle the
//! program was flying at that instant of its own clock.

use crate::plant::BodyTruth;
use crate::runner::formation::DeploymentJudge;
use crate::runner::single::ReferenceJudge;
use crate::runner::{FlownCycle, Judge, Tracking};
use crate::tether::TetherReadout;
use serde_json::Value;

/// One simulator at one recorded cycle.
#[derive(Clone, Debug)]
pub(super) struct SlotTruth {
    /// The program's on-board time at this instant, s (None until its clock is learnt).
    pub onboard_s: Option<f64>,
    pub truth: BodyTruth,
    pub line: Option<TetherReadout>,
}

/// The truth at one control cycle of the plant, by judge slot.
#[derive(Clone, Debug)]
pub(super) struct Tick {
    pub slots: Vec<Option<SlotTruth>>,
}

/// The judge of the scenario's kind.
pub(super) enum ServeJudge {
    Reference(ReferenceJudge),
    Deployment(Box<DeploymentJudge>),
}

impl ServeJudge {
    fn cycle(
        &mut self,
        slot: usize,
        t_s: f64,
        flown: Option<&FlownCycle>,
        truth: &BodyTruth,
        line: Option<&TetherReadout>,
    ) {
        match self {
            ServeJudge::Reference(j) => {
                j.cycle(slot, t_s, flown, truth, line);
            }
            ServeJudge::Deployment(j) => {
                j.cycle(slot, t_s, flown, truth, line);
            }
        }
    }

    pub fn tracking(&self, slot: usize) -> Tracking {
        match self {
            ServeJudge::Reference(j) => j.tracking(slot),
            ServeJudge::Deployment(j) => j.tracking(slot),
        }
    }
}

/// The cycles one program flew, by on-board time, from its flight log's `/onboard/cycle`
/// records (time order).
#[derive(Clone, Debug, Default)]
pub struct FlownLog {
    /// (cycle time s, what the judge needs of it).
    pub cycles: Vec<(f64, FlownCycle)>,
    /// Each cycle's mode, safe reason and valve schedule, for the fault judge
    /// ([`super::faults::detect`]).
    pub modes: Vec<CycleMode>,
    /// Each cycle's on-board view (estimate, reference, measured tension, delivered force),
    /// for `sim-backend compare` ([`crate::compare`]).
    pub samples: Vec<OnboardSample>,
}

/// What one `/onboard/cycle` record says the program saw and did: the on-board view a flight
/// is compared with its simulation by (a floor run has no truth).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OnboardSample {
    /// The cycle's on-board time, s.
    pub time_s: f64,
    /// The estimate's position, floor frame, m.
    pub x_m: f64,
    /// The estimate's position, floor frame, m.
    pub y_m: f64,
    /// The estimate's heading, rad.
    pub heading_rad: f64,
    /// The reference's position, floor frame, m.
    pub ref_x_m: f64,
    /// The reference's position, floor frame, m.
    pub ref_y_m: f64,
    /// The reference's heading, rad (not wrapped).
    pub ref_heading_rad: f64,
    /// The reel's measured outer tension, N (None: no reel state this cycle).
    pub tension_n: Option<f64>,
    /// The force the cycle's valve schedule delivers, body frame (fx, fy), N.
    pub delivered_force_n: [f64; 2],
    /// The estimate's floor acceleration (the position filter's unmodelled-force state,
    /// floor frame), m/s^2; NaN where the record has none.
    pub floor_accel_m_s2: [f64; 2],
    /// Whether the cycle flew (mode Running).
    pub running: bool,
}

impl FlownLog {
    /// The judge's part of one `/onboard/cycle` record, as JSON.
    pub fn record(&mut self, v: &Value) {
        let Some(t) = v["time_s"].as_f64() else {
            return;
        };
        self.modes.extend(CycleMode::from_record(v));
        let num = |x: &Value| x.as_f64().unwrap_or(f64::NAN);
        self.samples.push(OnboardSample {
            time_s: t,
            x_m: num(&v["estimate"]["x_m"]),
            y_m: num(&v["estimate"]["y_m"]),
            heading_rad: num(&v["estimate"]["heading_rad"]),
            ref_x_m: num(&v["reference"]["x_m"]),
            ref_y_m: num(&v["reference"]["y_m"]),
            ref_heading_rad: num(&v["reference"]["heading_rad"]),
            tension_n: v["reel_state"]["outer_tension_n"].as_f64(),
            delivered_force_n: [
                v["delivered"]["fx_n"].as_f64().unwrap_or(0.0),
                v["delivered"]["fy_n"].as_f64().unwrap_or(0.0),
            ],
            floor_accel_m_s2: [
                num(&v["estimate"]["floor_accel_m_s2"][0]),
                num(&v["estimate"]["floor_accel_m_s2"][1]),
            ],
            running: v["mode"].as_str() == Some("Running"),
        });
        let setpoint = &v["reel_setpoint"];
        let tension_setpoint_n = (setpoint["mode"].as_str() == Some("Tension"))
            .then(|| setpoint["tension_n"].as_f64())
            .flatten();
        self.cycles.push((
            t,
            FlownCycle {
                delivered_force_n: [
                    v["delivered"]["fx_n"].as_f64().unwrap_or(0.0),
                    v["delivered"]["fy_n"].as_f64().unwrap_or(0.0),
                ],
                tension_setpoint_n,
                floor_accel_m_s2: [
                    v["estimate"]["floor_accel_m_s2"][0].as_f64().unwrap_or(0.0),
                    v["estimate"]["floor_accel_m_s2"][1].as_f64().unwrap_or(0.0),
                ],
            },
        ));
    }

    /// The cycle being flown at on-board time `t_s`: the last that started at or before it,
    /// and not more than `stale_s` before it (a program that stopped flies nothing).
    fn at(&self, t_s: f64, stale_s: f64) -> Option<&FlownCycle> {
        let i = self.cycles.partition_point(|(c, _)| *c <= t_s + 1e-9);
        let (start, flown) = self.cycles.get(i.checked_sub(1)?)?;
        (t_s - start <= stale_s).then_some(flown)
    }
}

/// Judge every recorded tick: slot `s` against `logs[s]` (None: no log, only the plant is
/// judged, as for a stalled loop). `cycle_s` is the control cycle.
pub(super) fn judge_ticks(
    judge: &mut ServeJudge,
    ticks: &[Tick],
    logs: &[Option<&FlownLog>],
    cycle_s: f64,
) {
    for tick in ticks {
        for (slot, st) in tick.slots.iter().enumerate() {
            let Some(SlotTruth {
                onboard_s: Some(t_s),
                truth,
                line,
            }) = st
            else {
                continue;
            };
            if *t_s < 0.0 {
                continue;
            }
            let flown = logs
                .get(slot)
                .copied()
                .flatten()
                .and_then(|l| l.at(*t_s, 1.5 * cycle_s));
            judge.cycle(slot, *t_s, flown, truth, line.as_ref());
        }
    }
}

/// One `/onboard/cycle` record's safety view.
#[derive(Clone, Debug)]
pub struct CycleMode {
    /// The cycle's on-board time, s.
    pub time_s: f64,
    /// Its mode.
    pub mode: String,
    /// Its safe reason, if any.
    pub safe_reason: Option<String>,
    /// Whether its valve schedule keeps every valve closed.
    pub valves_closed: bool,
}

impl CycleMode {
    /// From one `/onboard/cycle` record (None without a time).
    pub fn from_record(v: &serde_json::Value) -> Option<CycleMode> {
        let time_s = v["time_s"].as_f64()?;
        let on_time = v["valves"]["on_time"].as_array();
        let valves_closed = on_time.is_none_or(|a| {
            a.iter().all(|d| match d {
                serde_json::Value::Number(n) => n.as_f64() == Some(0.0),
                serde_json::Value::Object(o) => o.values().all(|x| x.as_f64() == Some(0.0)),
                _ => true,
            })
        });
        Some(CycleMode {
            time_s,
            mode: v["mode"].as_str().unwrap_or("").to_string(),
            safe_reason: v["safe_reason"].as_str().map(str::to_string),
            valves_closed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_is_paired_with_the_cycle_flying_then() {
        let mut log = FlownLog::default();
        for (t, fx) in [(0.06, 1.0), (0.12, 2.0), (0.18, 3.0)] {
            log.record(&serde_json::json!({
                "time_s": t,
                "delivered": {"fx_n": fx, "fy_n": 0.0},
                "reel_setpoint": {"mode": "Tension", "tension_n": 1.5, "speed_m_s": 0.0},
            }));
        }
        assert!(
            log.at(0.05, 0.09).is_none(),
            "nothing flew before the first cycle"
        );
        assert_eq!(
            log.at(0.13, 0.09).map(|f| f.delivered_force_n[0]),
            Some(2.0)
        );
        assert_eq!(
            log.at(0.12, 0.09).map(|f| f.delivered_force_n[0]),
            Some(2.0)
        );
        assert_eq!(
            log.at(0.13, 0.09).and_then(|f| f.tension_setpoint_n),
            Some(1.5)
        );
        assert!(
            log.at(0.40, 0.09).is_none(),
            "a program that stopped flies nothing"
        );
    }

    #[test]
    fn a_reel_not_holding_tension_has_no_set_point() {
        let mut log = FlownLog::default();
        log.record(&serde_json::json!({
            "time_s": 0.06,
            "delivered": {"fx_n": 0.0, "fy_n": 0.0},
            "reel_setpoint": {"mode": "Brake", "tension_n": 0.3, "speed_m_s": 0.0},
        }));
        log.record(&serde_json::json!({"time_s": 0.12, "reel_setpoint": null}));
        assert_eq!(log.at(0.07, 0.09).and_then(|f| f.tension_setpoint_n), None);
        assert_eq!(log.at(0.13, 0.09).and_then(|f| f.tension_setpoint_n), None);
    }
}
