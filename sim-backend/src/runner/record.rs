//! What the runner records: the MCAP flight log and the series the plots are drawn from.

use crate::plant::BodyTruth;
use firmware_host::CycleTelemetry;
use flight_log::{FlightLog, LogError, Topic};
use rig_api::THRUSTER_COUNT;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use testbed_config::LoadedScenario;

const OBJECT_SCHEMA: &str = r#"{"type":"object"}"#;

/// One simulator's recorded series, for plotting.
#[derive(Clone, Debug, Default)]
pub(crate) struct Series {
    pub id: u8,
    pub t_s: Vec<f64>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub ref_x_m: Vec<f64>,
    pub ref_y_m: Vec<f64>,
    pub pos_err_m: Vec<f64>,
    pub heading_err_rad: Vec<f64>,
    /// On-time of each valve in each cycle, s.
    pub on_time_s: [Vec<f64>; THRUSTER_COUNT],
}

struct Topics {
    telemetry: Topic,
    truth: Topic,
    error: Topic,
    valve_edges: Topic,
}

pub(crate) struct Recorder {
    log: FlightLog,
    topics: BTreeMap<u8, Topics>,
    series: BTreeMap<u8, Series>,
}

#[derive(Serialize)]
struct TruthRecord {
    x_m: f64,
    y_m: f64,
    heading_rad: f64,
    vx_m_s: f64,
    vy_m_s: f64,
    rate_rad_s: f64,
}

#[derive(Serialize)]
struct ErrorRecord {
    pos_err_m: f64,
    heading_err_rad: f64,
}

#[derive(Serialize)]
struct Edge {
    valve: usize,
    open_s: f64,
    close_s: f64,
}

#[derive(Serialize)]
struct EdgesRecord {
    cycle: u64,
    edges: Vec<Edge>,
}

impl Recorder {
    pub fn create(path: &Path, loaded: &LoadedScenario) -> Result<Self, LogError> {
        let mut log = FlightLog::create(path)?;
        let mut metadata = BTreeMap::new();
        metadata.insert("scenario".to_string(), loaded.scenario.name.clone());
        metadata.insert("seed".to_string(), loaded.scenario.seed.to_string());
        for src in &loaded.sources {
            let name = file_name(&src.path);
            log.attach(&name, "application/toml", src.text.as_bytes())?;
            metadata.insert(name, src.text.clone());
        }
        log.metadata("config", metadata)?;

        let mut topics = BTreeMap::new();
        let mut series = BTreeMap::new();
        for sim in &loaded.scenario.simulators {
            let id = sim.id;
            let name = |what: &str| format!("/sim{id}/{what}");
            topics.insert(
                id,
                Topics {
                    telemetry: log.topic(&name("telemetry"), "CycleTelemetry", OBJECT_SCHEMA)?,
                    truth: log.topic(&name("truth"), "BodyTruth", OBJECT_SCHEMA)?,
                    error: log.topic(&name("error"), "TrackingError", OBJECT_SCHEMA)?,
                    valve_edges: log.topic(&name("valve_edges"), "ValveEdges", OBJECT_SCHEMA)?,
                },
            );
            series.insert(
                id,
                Series {
                    id,
                    ..Series::default()
                },
            );
        }
        Ok(Recorder {
            log,
            topics,
            series,
        })
    }

    pub fn cycle(
        &mut self,
        id: u8,
        tm: &CycleTelemetry,
        truth: &BodyTruth,
        pos_err_m: f64,
        heading_err_rad: f64,
    ) -> Result<(), LogError> {
        let (Some(topics), Some(series)) = (self.topics.get(&id), self.series.get_mut(&id)) else {
            return Ok(());
        };
        let t_ns = (tm.time_s * 1e9).round() as u64;
        self.log.write(topics.telemetry, t_ns, tm)?;
        self.log.write(
            topics.truth,
            t_ns,
            &TruthRecord {
                x_m: truth.x_m,
                y_m: truth.y_m,
                heading_rad: truth.heading_rad,
                vx_m_s: truth.vx_m_s,
                vy_m_s: truth.vy_m_s,
                rate_rad_s: truth.rate_rad_s,
            },
        )?;
        self.log.write(
            topics.error,
            t_ns,
            &ErrorRecord {
                pos_err_m,
                heading_err_rad,
            },
        )?;
        let start_s = tm.valves.start.as_secs_f64();
        let edges: Vec<Edge> = tm
            .valves
            .on_time
            .iter()
            .enumerate()
            .filter(|(_, d)| !d.is_zero())
            .map(|(valve, d)| Edge {
                valve,
                open_s: start_s,
                close_s: start_s + d.as_secs_f64(),
            })
            .collect();
        if !edges.is_empty() {
            self.log.write(
                topics.valve_edges,
                t_ns,
                &EdgesRecord {
                    cycle: tm.cycle,
                    edges,
                },
            )?;
        }

        series.t_s.push(tm.time_s);
        series.x_m.push(truth.x_m);
        series.y_m.push(truth.y_m);
        series.ref_x_m.push(tm.reference.x_m);
        series.ref_y_m.push(tm.reference.y_m);
        series.pos_err_m.push(pos_err_m);
        series.heading_err_rad.push(heading_err_rad);
        for (v, d) in tm.valves.on_time.iter().enumerate() {
            series.on_time_s[v].push(d.as_secs_f64());
        }
        Ok(())
    }

    pub fn finish(self) -> Result<Vec<Series>, LogError> {
        self.log.finish()?;
        Ok(self.series.into_values().collect())
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}
