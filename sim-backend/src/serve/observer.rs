//! The ground station's view of a HIL run (`realtime.station`): a station built on
//! groundctl's library listens to every simulator's command link for the whole run, records
//! each STATUSTEXT and change of state, and takes a `groundctl status` near the end, so a
//! test can check what the operator is told, not only what the flight logs say.

use ground_link::command::{heartbeat_state, reason_name};
use ground_station::{SimStatus, Station, StationConfig, ground_now};
use mavlink::dialects::common::MavMessage;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The station greets every simulator this often, so their links go on sending to it.
const GREET_EVERY: Duration = Duration::from_secs(1);
/// How long one receive pass lasts before the stop flag and the clock are looked at.
const PASS: Duration = Duration::from_millis(50);
/// How long the final status may wait for every simulator.
const STATUS_WAIT: Duration = Duration::from_millis(1200);

/// One STATUSTEXT the station received.
#[derive(Clone, Debug, Serialize)]
pub struct StationText {
    /// The simulator that sent it.
    pub simulator: u8,
    /// When it arrived, s of plant time (filled at judging; the ground clock's is kept).
    pub plant_s: Option<f64>,
    /// When it arrived on the ground station's clock (CLOCK_MONOTONIC), s.
    pub ground_s: f64,
    /// The text.
    pub text: String,
}

/// A change of a simulator's state, as its HEARTBEATs told it.
#[derive(Clone, Debug, Serialize)]
pub struct StationState {
    /// The simulator.
    pub simulator: u8,
    /// When the first HEARTBEAT with it arrived, s of plant time (filled at judging).
    pub plant_s: Option<f64>,
    /// The same on the ground station's clock, s.
    pub ground_s: f64,
    /// The state's name, as groundctl prints it.
    pub state: String,
    /// Its reason code (0: none).
    pub reason: u16,
    /// The reason's name.
    pub reason_name: Option<String>,
}

/// What the ground station heard during the run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct StationRecord {
    /// Every STATUSTEXT, in order of arrival.
    pub texts: Vec<StationText>,
    /// Every change of state, in order of arrival.
    pub states: Vec<StationState>,
    /// When the status below was asked for, ground clock, s.
    pub status_ground_s: Option<f64>,
    /// The same on the plant's clock, s.
    pub status_plant_s: Option<f64>,
    /// `groundctl status` of every simulator, taken near the end of the run.
    pub status: Vec<SimStatus>,
    /// Why the station could not listen, if it could not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl StationRecord {
    /// Give each ground-clock time its plant time: `plant_s = ground_s - zero_s`.
    pub fn to_plant_time(&mut self, zero_s: f64) {
        for t in &mut self.texts {
            t.plant_s = Some(t.ground_s - zero_s);
        }
        for s in &mut self.states {
            s.plant_s = Some(s.ground_s - zero_s);
        }
        self.status_plant_s = self.status_ground_s.map(|g| g - zero_s);
    }
}

/// The listening station's thread.
#[derive(Debug)]
pub struct Observer {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<StationRecord>,
}

impl Observer {
    /// Listen from now on with the station file `station_file` (written by serve), and take
    /// the status at `status_at`.
    pub fn start(station_file: PathBuf, ids: Vec<u8>, status_at: Instant) -> Observer {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || listen(&station_file, &ids, status_at, &flag));
        Observer { stop, thread }
    }

    /// Stop listening and hand over the record.
    pub fn finish(self) -> StationRecord {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap_or_else(|_| StationRecord {
            error: Some("the listening station's thread panicked".into()),
            ..StationRecord::default()
        })
    }
}

fn listen(
    station_file: &PathBuf,
    ids: &[u8],
    status_at: Instant,
    stop: &AtomicBool,
) -> StationRecord {
    let mut record = StationRecord::default();
    let mut station = match StationConfig::load(station_file)
        .map_err(|e| e.to_string())
        .and_then(|c| Station::connect(c).map_err(|e| e.to_string()))
    {
        Ok(s) => s,
        Err(e) => {
            record.error = Some(e);
            return record;
        }
    };
    let mut last_state: Vec<(u8, Option<(String, u16)>)> =
        ids.iter().map(|id| (*id, None)).collect();
    let mut next_greet = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if Instant::now() >= next_greet {
            station.greet(ids);
            next_greet += GREET_EVERY;
        }
        if record.status_ground_s.is_none() && Instant::now() >= status_at {
            record.status_ground_s = Some(ground_now().as_secs_f64());
            record.status = station.status(ids, STATUS_WAIT);
            continue;
        }
        station.pump_each(PASS, |id, message| {
            let ground_s = ground_now().as_secs_f64();
            match message {
                MavMessage::STATUSTEXT(t) => {
                    if let Ok(text) = t.text.to_str() {
                        record.texts.push(StationText {
                            simulator: id,
                            plant_s: None,
                            ground_s,
                            text: text.to_string(),
                        });
                    }
                }
                MavMessage::HEARTBEAT(h) => {
                    let Some((state, reason)) = heartbeat_state(h) else {
                        return;
                    };
                    let now = (state.name().to_string(), reason);
                    let Some(slot) = last_state.iter_mut().find(|(s, _)| *s == id) else {
                        return;
                    };
                    if slot.1.as_ref() != Some(&now) {
                        record.states.push(StationState {
                            simulator: id,
                            plant_s: None,
                            ground_s,
                            state: now.0.clone(),
                            reason,
                            reason_name: reason_name(reason).map(str::to_string),
                        });
                        slot.1 = Some(now);
                    }
                }
                _ => {}
            }
        });
    }
    record
}
