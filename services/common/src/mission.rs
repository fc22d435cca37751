//! The end of a mission as every consumer process sees it, in one place: MISSION_END says how
//! many IMU samples and measurements the source published; a consumer is done when it has
//! taken them all, or when its inputs stay silent for [`END_SILENCE`] after the END (then what
//! it did not get is missing, and counted as lost); SHUTDOWN ends it at once. The timeouts the
//! processes use are named here, not scattered through their loops.

use std::time::{Duration, Instant};

use aidnav_ipc as m;

/// Longest wait of a process's loop between two looks at its inputs and its stop flag.
pub const IDLE_WAIT: Duration = Duration::from_millis(20);
/// After MISSION_END, inputs silent for this long end the process even though not everything
/// announced arrived (the rest is counted as lost).
pub const END_SILENCE: Duration = Duration::from_secs(3);
/// Period of the filter's status heartbeat while nothing happens (a late subscriber sees the
/// filter alive, and READY).
pub const HEARTBEAT: Duration = Duration::from_millis(200);
/// Period of a waiting strapdown's NAV_WAITING message.
pub const WAITING_PERIOD: Duration = Duration::from_millis(50);
/// A lock-step source says it is still waiting for the pipeline after this long.
pub const LOCK_STEP_NOTICE: Duration = Duration::from_secs(30);
/// How long an IMU sample waits for the measurements its source published before it (they
/// are in flight on other streams) before it is taken anyway, and the order counted as
/// broken.
pub const ORDER_WAIT: Duration = Duration::from_millis(500);

/// What the source announced at the end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Announced {
    /// IMU samples published in all (numbered, counting those a resumed source skipped).
    pub imu: u64,
    /// Measurements published in all.
    pub measurements: u64,
}

/// Why a process ended its mission.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ending {
    /// Everything announced arrived.
    Complete,
    /// The inputs fell silent after END before everything arrived.
    Silent {
        /// IMU samples announced but not received.
        imu_missing: u64,
        /// Measurements announced but not received.
        measurements_missing: u64,
    },
    /// MISSION_SHUTDOWN.
    Shutdown,
}

impl Ending {
    /// For a mission that fell silent before everything announced arrived: the IMU samples and
    /// measurements missing, warned about in the log (a loss the process counts).
    pub fn missing(&self) -> Option<(u64, u64)> {
        match *self {
            Ending::Silent {
                imu_missing,
                measurements_missing,
            } => {
                tracing::warn!(
                    "the mission ended without {imu_missing} announced IMU samples and {measurements_missing} measurements"
                );
                Some((imu_missing, measurements_missing))
            }
            _ => None,
        }
    }
}

/// Tracks the mission-control stream and the process's progress.
#[derive(Clone, Debug)]
pub struct MissionEnd {
    mission_id: Option<u64>,
    started: bool,
    announced: Option<Announced>,
    shutdown: bool,
    last_input: Instant,
}

impl Default for MissionEnd {
    fn default() -> Self {
        Self::new()
    }
}

impl MissionEnd {
    /// Nothing seen yet.
    pub fn new() -> Self {
        Self {
            mission_id: None,
            started: false,
            announced: None,
            shutdown: false,
            last_input: Instant::now(),
        }
    }

    /// Take a mission-control message. A message from another source (a new mission, or a
    /// source that resumed this one) cancels an END seen before.
    pub fn take(&mut self, c: &m::MissionControl) {
        if self.mission_id.is_some_and(|id| id != c.mission_id) {
            self.announced = None;
        }
        self.mission_id = Some(c.mission_id);
        match c.command {
            m::MISSION_START => self.started = true,
            m::MISSION_END => {
                self.announced = Some(Announced {
                    imu: c.imu_published,
                    measurements: c.measurements_published,
                });
            }
            m::MISSION_SHUTDOWN => self.shutdown = true,
            _ => {}
        }
    }

    /// Some input arrived now.
    pub fn input(&mut self) {
        self.last_input = Instant::now();
    }

    /// Whether the inputs have been silent for [`END_SILENCE`].
    pub fn silent(&self) -> bool {
        self.last_input.elapsed() > END_SILENCE
    }

    /// Whether a MISSION_SHUTDOWN was seen.
    pub fn shutdown(&self) -> bool {
        self.shutdown
    }

    /// Whether a MISSION_START was seen.
    pub fn started(&self) -> bool {
        self.started
    }

    /// What END announced, once it came.
    pub fn announced(&self) -> Option<Announced> {
        self.announced
    }

    /// Whether the mission is over for a process that has received `imu` IMU samples (the
    /// next sequence number it expects: last + 1) and `measurements` measurements (`None`:
    /// it does not consume them).
    pub fn ending(&self, imu: u64, measurements: Option<u64>) -> Option<Ending> {
        if self.shutdown {
            return Some(Ending::Shutdown);
        }
        let a = self.announced?;
        let imu_missing = a.imu.saturating_sub(imu);
        let measurements_missing = measurements.map_or(0, |n| a.measurements.saturating_sub(n));
        if imu_missing == 0 && measurements_missing == 0 {
            return Some(Ending::Complete);
        }
        self.silent().then_some(Ending::Silent {
            imu_missing,
            measurements_missing,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn control(command: u64, id: u64, imu: u64, meas: u64) -> m::MissionControl {
        m::MissionControl {
            command,
            mission_id: id,
            imu_published: imu,
            measurements_published: meas,
            ..Default::default()
        }
    }

    #[test]
    fn a_mission_ends_when_everything_announced_arrived() {
        let mut e = MissionEnd::new();
        e.take(&control(m::MISSION_START, 1, 0, 0));
        assert!(e.started());
        assert_eq!(e.ending(10, Some(2)), None, "no END yet");
        e.take(&control(m::MISSION_END, 1, 100, 7));
        e.input();
        assert_eq!(e.ending(99, Some(7)), None, "one IMU sample still to come");
        assert_eq!(
            e.ending(100, Some(6)),
            None,
            "one measurement still to come"
        );
        assert_eq!(e.ending(100, Some(7)), Some(Ending::Complete));
        assert_eq!(e.ending(100, None), Some(Ending::Complete));
    }

    #[test]
    fn an_end_from_another_source_is_forgotten_and_shutdown_ends_at_once() {
        let mut e = MissionEnd::new();
        e.take(&control(m::MISSION_END, 1, 100, 0));
        e.take(&control(m::MISSION_START, 2, 0, 0));
        assert_eq!(e.ending(100, Some(0)), None);
        e.take(&control(m::MISSION_SHUTDOWN, 2, 0, 0));
        assert_eq!(e.ending(0, Some(0)), Some(Ending::Shutdown));
    }

    #[test]
    fn silent_inputs_after_the_end_count_what_is_missing() {
        let mut e = MissionEnd::new();
        e.take(&control(m::MISSION_END, 1, 100, 7));
        e.last_input = Instant::now() - END_SILENCE - Duration::from_millis(1);
        assert_eq!(
            e.ending(90, Some(5)),
            Some(Ending::Silent {
                imu_missing: 10,
                measurements_missing: 2
            })
        );
    }
}
