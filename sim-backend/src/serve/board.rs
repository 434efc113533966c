//! One simulator's simulated valve board: the valve levels the program commands, the epoch
//! offset of its clock, and the valve-power watchdog on its heartbeat.
//!
//! Two clocks meet here. Messages arrive on serve's clock (ns since serve started); the
//! plant runs on its own, which is serve's clock less `origin_ns` (the run's start instant).

use super::{LinkCounts, RealtimeFigures, WatchdogCut};
use crate::plant::Plant;
use crate::world::SimWorld;
use firmware_host::hw::valve_channel::{MessageKind, ValveMessage, mask_to_levels};
use rig_api::{THRUSTER_COUNT, Timestamp, ValveCommand};
use std::collections::VecDeque;
use std::time::Duration;

/// Messages over which the epoch offset's minimum is taken (about two seconds).
const OFFSET_WINDOW: usize = 64;
/// A sequence number this far or less behind the newest is a message that left late (the
/// PWM and control threads share the counter, so two sends can swap); further behind, or 0,
/// is a new sender.
const REORDER_WINDOW: u64 = 64;

pub(super) struct ValveBoard {
    pub id: u8,
    levels: [bool; THRUSTER_COUNT],
    powered: bool,
    offsets: VecDeque<i64>,
    /// Serve clock minus the program's on-board clock, ns, once learnt.
    pub offset_ns: Option<i64>,
    /// Whether the program has said anything yet (it is up).
    pub heard: bool,
    last_seq: Option<u64>,
    /// Sequence numbers skipped and not (yet) seen late.
    seq_gaps: u64,
    /// Messages that arrived after a later one.
    reordered: u64,
    last_heartbeat_ns: Option<u64>,
    cut: Option<WatchdogCut>,
    open_at_cut_valve_s: f64,
    restored: bool,
}

impl ValveBoard {
    pub fn new(id: u8) -> Self {
        ValveBoard {
            id,
            levels: [false; THRUSTER_COUNT],
            powered: true,
            offsets: VecDeque::with_capacity(OFFSET_WINDOW),
            offset_ns: None,
            heard: false,
            last_seq: None,
            seq_gaps: 0,
            reordered: 0,
            last_heartbeat_ns: None,
            cut: None,
            open_at_cut_valve_s: 0.0,
            restored: false,
        }
    }

    /// Whether any valve is powered and commanded open.
    pub fn holding_open(&self) -> bool {
        self.powered && self.levels.iter().any(|l| *l)
    }

    /// Command the present levels from now on, for one cycle (re-commanded while held).
    pub fn command(&self, plant: &mut Plant, cycle_ns: u64) {
        if !self.levels.iter().any(|l| *l) {
            plant.close_valves(self.id, "valve channel: every valve closed");
            return;
        }
        let now = plant.now();
        let mut on_time = [Duration::ZERO; THRUSTER_COUNT];
        for (t, open) in on_time.iter_mut().zip(self.levels) {
            if open {
                *t = Duration::from_nanos(cycle_ns);
            }
        }
        let cmd = ValveCommand {
            cycle: 0,
            start: now,
            on_time,
        };
        if let Err(e) = plant.apply_valves(self.id, &cmd) {
            tracing::error!(simulator = self.id, error = %e, "valve levels refused by the plant");
        }
    }

    /// A valve-channel message received at `recv_ns` on serve's clock.
    pub fn receive(
        &mut self,
        world: &mut SimWorld,
        recv_ns: u64,
        origin_ns: u64,
        m: &ValveMessage,
        links: &mut LinkCounts,
    ) {
        links.valve_messages += 1;
        self.heard = true;
        match self.last_seq {
            Some(last) if m.seq > last + 1 => self.seq_gaps += m.seq - last - 1,
            Some(last) if m.seq < last && m.seq > 0 && last - m.seq <= REORDER_WINDOW => {
                // Counted as a gap when its successor came; it was late, not lost.
                self.seq_gaps = self.seq_gaps.saturating_sub(1);
                self.reordered += 1;
            }
            Some(last) if m.seq < last => {
                // A new sender (the program restarted): forget what was learnt of the old one.
                self.offsets.clear();
                self.last_seq = None;
            }
            _ => {}
        }
        self.last_seq = Some(self.last_seq.map_or(m.seq, |l| l.max(m.seq)));
        // A program given a start instant stamps 0 until its flight begins (its epoch is
        // still ahead): such a stamp says nothing of its clock.
        if m.onboard.as_nanos() > 0 {
            let sample = recv_ns as i64 - m.onboard.as_nanos() as i64;
            if self.offsets.len() == OFFSET_WINDOW {
                self.offsets.pop_front();
            }
            self.offsets.push_back(sample);
            let offset = self.offsets.iter().copied().min().unwrap_or(sample);
            self.offset_ns = Some(offset);
            links.valve_transit_max_ms = links
                .valve_transit_max_ms
                .max((sample - offset) as f64 * 1e-6);
        }
        // The message's time on the plant's clock.
        let at_plant_ns = self.offset_ns.map_or(0, |offset| {
            u64::try_from(m.onboard.as_nanos() as i64 + offset - origin_ns as i64).unwrap_or(0)
        });

        match m.kind {
            MessageKind::Heartbeat => {
                links.heartbeats += 1;
                self.last_heartbeat_ns = Some(recv_ns);
                if !self.powered {
                    self.powered = true;
                    self.restored = true;
                    let open_s = world.plant().stats(self.id).map_or(0.0, |s| s.valve_open_s);
                    if let Some(c) = self.cut.as_mut() {
                        c.restored_s = Some(recv_ns as f64 * 1e-9);
                        c.valve_open_while_cut_s = open_s - self.open_at_cut_valve_s;
                    }
                    tracing::warn!(
                        simulator = self.id,
                        t_s = recv_ns as f64 * 1e-9,
                        "heartbeats resumed: valve power restored, every valve closed until the next edge"
                    );
                }
            }
            MessageKind::Edge | MessageKind::AllClosed => {
                if !self.powered {
                    if let Some(c) = self.cut.as_mut() {
                        c.edges_ignored += 1;
                    }
                    return;
                }
                let plant_now = world.now().as_nanos();
                let apply_ns = if at_plant_ns < plant_now {
                    // Before the run starts every message is "late": nothing has flown yet.
                    if plant_now > 0 {
                        links.valve_edges_late += 1;
                        links.valve_edge_late_max_ms = links
                            .valve_edge_late_max_ms
                            .max((plant_now - at_plant_ns) as f64 * 1e-6);
                    }
                    plant_now
                } else {
                    at_plant_ns
                };
                world.advance_to(Timestamp::from_nanos(apply_ns));
                let levels = mask_to_levels(m.mask);
                let opens = levels
                    .iter()
                    .zip(self.levels)
                    .any(|(new, old)| *new && !old);
                if opens && self.restored {
                    if let Some(c) = self.cut.as_mut() {
                        c.openings_after_restore += 1;
                    }
                }
                self.levels = levels;
                let cycle_ns = world.plant().control_cycle().as_nanos() as u64;
                self.command(world.plant_mut(), cycle_ns);
            }
        }
    }

    /// Cut the valve power if no heartbeat arrived for the timeout (by `now_ns`, serve's
    /// clock).
    pub fn watchdog(
        &mut self,
        world: &mut SimWorld,
        now_ns: u64,
        origin_ns: u64,
        watchdog_ns: u64,
        figures: &mut RealtimeFigures,
    ) {
        let Some(last) = self.last_heartbeat_ns else {
            return;
        };
        let cut_ns = last.saturating_add(watchdog_ns);
        if !self.powered || now_ns < cut_ns {
            return;
        }
        let cut_plant_ns = cut_ns.saturating_sub(origin_ns);
        if cut_plant_ns > world.now().as_nanos() {
            world.advance_to(Timestamp::from_nanos(cut_plant_ns));
        }
        let at_s = (world.now().as_nanos() + origin_ns) as f64 * 1e-9;
        let plant = world.plant_mut();
        let open_at_cut = plant
            .valve_levels(self.id)
            .map_or(0, |l| l.iter().filter(|o| **o).count() as u32);
        plant.close_valves(self.id, "valve-power watchdog: heartbeat missing");
        self.open_at_cut_valve_s = plant.stats(self.id).map_or(0.0, |s| s.valve_open_s);
        self.levels = [false; THRUSTER_COUNT];
        self.powered = false;
        self.restored = false;
        figures.watchdog_cuts += 1;
        tracing::warn!(
            simulator = self.id,
            last_heartbeat_s = last as f64 * 1e-9,
            cut_s = at_s,
            open_at_cut,
            "valve-power watchdog: no heartbeat for the timeout, valve power cut"
        );
        if let Some(prev) = self.cut.take() {
            figures.cuts.push(prev);
        }
        self.cut = Some(WatchdogCut {
            simulator: self.id,
            last_heartbeat_s: last as f64 * 1e-9,
            cut_s: at_s,
            restored_s: None,
            open_at_cut,
            valve_open_while_cut_s: 0.0,
            edges_ignored: 0,
            openings_after_restore: 0,
        });
    }

    pub fn finish(&mut self, world: &SimWorld, figures: &mut RealtimeFigures) {
        figures.links.valve_seq_gaps += self.seq_gaps;
        figures.links.valve_reordered += self.reordered;
        if let Some(mut c) = self.cut.take() {
            if c.restored_s.is_none() {
                let now = world.plant().stats(self.id).map_or(0.0, |s| s.valve_open_s);
                c.valve_open_while_cut_s = now - self.open_at_cut_valve_s;
            }
            figures.cuts.push(c);
        }
    }
}
