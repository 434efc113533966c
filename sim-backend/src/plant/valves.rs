//! The simulated valves: commanded pulses, their delayed thrust, and the events between.
//!
//! A commanded pulse opens at `open` and closes at `close` (ns). The valve produces thrust from
//! `open + open_delay` until `close + close_delay`; a pulse shorter than the difference of the
//! delays produces none. Back-to-back schedules that keep a valve open merge into one pulse, so
//! a valve held open over many cycles never sees a spurious close/open pair.

use super::body::BodyWrench;
use rig_api::{THRUSTER_COUNT, ValveCommand};

/// Pulses kept per valve: at most one per schedule is added, and a pulse is forgotten once its
/// thrust has ended, so two or three are ever alive with delays shorter than a cycle.
const PULSES_PER_VALVE: usize = 4;

/// One thruster as it really is (true thrust, not the flight software's belief).
#[derive(Clone, Copy, Debug)]
pub(crate) struct TrueThruster {
    /// Force on the body when open, body frame, N.
    pub force_body_n: [f64; 2],
    /// Torque about the centre when open, N m.
    pub torque_nm: f64,
    /// Magnitude of the thrust when open, N.
    pub thrust_n: f64,
    pub open_delay_ns: u64,
    pub close_delay_ns: u64,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Pulse {
    open_ns: u64,
    close_ns: u64,
}

#[derive(Clone, Copy, Debug, Default)]
struct PulseList {
    pulses: [Pulse; PULSES_PER_VALVE],
    len: usize,
}

impl PulseList {
    fn as_slice(&self) -> &[Pulse] {
        &self.pulses[..self.len]
    }

    fn remove(&mut self, index: usize) {
        self.pulses.copy_within(index + 1..self.len, index);
        self.len -= 1;
    }

    /// End every commanded pulse at `cut`: later pulses vanish, running ones close there.
    fn truncate_at(&mut self, cut_ns: u64) {
        let mut i = 0;
        while i < self.len {
            if self.pulses[i].open_ns >= cut_ns {
                self.remove(i);
            } else {
                self.pulses[i].close_ns = self.pulses[i].close_ns.min(cut_ns);
                i += 1;
            }
        }
    }

    /// Add the pulse [open, close), merging with one that closes exactly where it opens.
    /// Returns false if the oldest pulse had to be dropped to make room.
    fn push(&mut self, pulse: Pulse) -> bool {
        if let Some(last) = self.len.checked_sub(1).map(|i| &mut self.pulses[i]) {
            if last.close_ns == pulse.open_ns {
                last.close_ns = pulse.close_ns;
                return true;
            }
        }
        let mut kept_all = true;
        if self.len == PULSES_PER_VALVE {
            // Dropping the oldest can only shorten thrust: the safe direction.
            self.remove(0);
            kept_all = false;
        }
        self.pulses[self.len] = pulse;
        self.len += 1;
        kept_all
    }

    /// Forget pulses whose command and thrust have both ended by `now`.
    fn prune(&mut self, now_ns: u64, close_delay_ns: u64) {
        let mut i = 0;
        while i < self.len {
            let p = self.pulses[i];
            if p.close_ns <= now_ns && p.close_ns.saturating_add(close_delay_ns) <= now_ns {
                self.remove(i);
            } else {
                i += 1;
            }
        }
    }
}

/// The valve bank of one simulator as the plant sees it.
#[derive(Clone, Debug)]
pub(crate) struct ValveModel {
    thrusters: [TrueThruster; THRUSTER_COUNT],
    pulses: [PulseList; THRUSTER_COUNT],
    /// Commanded level of each valve on the current segment.
    pub commanded: [bool; THRUSTER_COUNT],
    /// Whether each valve produces thrust on the current segment.
    pub producing: [bool; THRUSTER_COUNT],
    /// Resultant of the producing thrusters.
    pub wrench: BodyWrench,
    /// Sum of |thrust| of the producing thrusters, N.
    pub thrust_sum_n: f64,
    /// Number of valves commanded open.
    pub commanded_count: u32,
    /// The next time any level above changes, ns (u64::MAX: never).
    pub next_event_ns: u64,
}

impl ValveModel {
    pub fn new(thrusters: [TrueThruster; THRUSTER_COUNT]) -> Self {
        ValveModel {
            thrusters,
            pulses: [PulseList::default(); THRUSTER_COUNT],
            commanded: [false; THRUSTER_COUNT],
            producing: [false; THRUSTER_COUNT],
            wrench: BodyWrench::default(),
            thrust_sum_n: 0.0,
            commanded_count: 0,
            next_event_ns: u64::MAX,
        }
    }

    /// Take over from `cmd.start` (which the caller has checked is not before `now`): what the
    /// previous schedule still had to do from then on is replaced. Returns the number of
    /// pulses dropped for lack of room.
    pub fn schedule(&mut self, now_ns: u64, cmd: &ValveCommand) -> u32 {
        let start_ns = cmd.start.as_nanos();
        let mut dropped = 0;
        for (i, list) in self.pulses.iter_mut().enumerate() {
            list.truncate_at(start_ns);
            let on_ns = u64::try_from(cmd.on_time[i].as_nanos()).unwrap_or(u64::MAX);
            if on_ns > 0 {
                let pulse = Pulse {
                    open_ns: start_ns,
                    close_ns: start_ns.saturating_add(on_ns),
                };
                if !list.push(pulse) {
                    dropped += 1;
                }
            }
            list.prune(now_ns, self.thrusters[i].close_delay_ns);
        }
        self.refresh(now_ns);
        dropped
    }

    /// Command every valve closed at `now` (thrust still tails off over the close delay, as a
    /// real solenoid does).
    pub fn close_all(&mut self, now_ns: u64) {
        for list in &mut self.pulses {
            list.truncate_at(now_ns);
        }
        self.refresh(now_ns);
    }

    /// The air supply is empty from `now`: the valves still open and close as commanded,
    /// but no thruster gives thrust any more.
    pub fn empty_supply(&mut self, now_ns: u64) {
        for th in &mut self.thrusters {
            th.force_body_n = [0.0; 2];
            th.torque_nm = 0.0;
            th.thrust_n = 0.0;
        }
        self.refresh(now_ns);
    }

    /// Recompute the levels that hold from `now` until the next event.
    pub fn refresh(&mut self, now_ns: u64) {
        let mut wrench = BodyWrench::default();
        let mut thrust_sum_n = 0.0;
        let mut commanded_count = 0;
        let mut next_event_ns = u64::MAX;
        for (i, list) in self.pulses.iter_mut().enumerate() {
            let th = &self.thrusters[i];
            list.prune(now_ns, th.close_delay_ns);
            let mut commanded = false;
            let mut producing = false;
            for p in list.as_slice() {
                let thrust_on = p.open_ns.saturating_add(th.open_delay_ns);
                let thrust_off = p.close_ns.saturating_add(th.close_delay_ns);
                commanded |= p.open_ns <= now_ns && now_ns < p.close_ns;
                producing |= thrust_on < thrust_off && thrust_on <= now_ns && now_ns < thrust_off;
                for edge in [p.open_ns, p.close_ns, thrust_on, thrust_off] {
                    if edge > now_ns {
                        next_event_ns = next_event_ns.min(edge);
                    }
                }
            }
            self.commanded[i] = commanded;
            self.producing[i] = producing;
            if commanded {
                commanded_count += 1;
            }
            if producing {
                wrench.force_body_n[0] += th.force_body_n[0];
                wrench.force_body_n[1] += th.force_body_n[1];
                wrench.torque_nm += th.torque_nm;
                thrust_sum_n += th.thrust_n;
            }
        }
        self.wrench = wrench;
        self.thrust_sum_n = thrust_sum_n;
        self.commanded_count = commanded_count;
        self.next_event_ns = next_event_ns;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::time::Duration;
    use rig_api::Timestamp;

    fn model() -> ValveModel {
        let th = TrueThruster {
            force_body_n: [1.0, 0.0],
            torque_nm: 0.2,
            thrust_n: 1.0,
            open_delay_ns: 6_000_000,
            close_delay_ns: 4_000_000,
        };
        ValveModel::new([th; THRUSTER_COUNT])
    }

    fn cmd(start_ms: u64, on_ms: u64) -> ValveCommand {
        let mut c = ValveCommand::all_closed(0, Timestamp(start_ms * 1_000_000));
        c.on_time[0] = Duration::from_millis(on_ms);
        c
    }

    #[test]
    fn back_to_back_full_cycles_merge_into_one_open_valve() {
        let mut m = model();
        m.schedule(0, &cmd(0, 60));
        m.refresh(6_000_000);
        assert!(m.producing[0]);
        m.schedule(60_000_000, &cmd(60, 60));
        // No close edge at 60 ms: the next event is the final close at 120 ms.
        assert_eq!(m.next_event_ns, 120_000_000);
        assert!(m.producing[0] && m.commanded[0]);
    }

    #[test]
    fn pulse_shorter_than_delay_difference_gives_no_thrust() {
        let mut m = model();
        m.schedule(0, &cmd(0, 1));
        for t in [0, 1_000_000, 5_000_000, 6_000_000] {
            m.refresh(t);
            assert!(!m.producing[0], "no thrust at {t} ns");
        }
    }

    #[test]
    fn close_all_ends_command_now_and_thrust_after_close_delay() {
        let mut m = model();
        m.schedule(0, &cmd(0, 60));
        m.refresh(20_000_000);
        m.close_all(20_000_000);
        assert!(!m.commanded[0]);
        assert!(m.producing[0]);
        assert_eq!(m.next_event_ns, 24_000_000);
        m.refresh(24_000_000);
        assert!(!m.producing[0]);
        assert_eq!(m.next_event_ns, u64::MAX);
    }
}
