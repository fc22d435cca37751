//! Running a scenario: the trajectory is integrated through every IMU time and every
//! measurement time; the records come out in time order (at equal times the IMU sample first,
//! then the measurements, in sensor order), each measurement made from the truth at its own
//! time. Then real delivery: IMU samples of the scenario's dropouts and random losses are left
//! out (the truth is not), and a sensor with a delivery delay has its measurements come out
//! in arrival order, after the IMU sample at or after their time plus the delay.

use rand::Rng;

use crate::dataset::records::{ImuSample, Measurement, Record, TruthRecord};
use crate::earth::{MAX_HEIGHT, MIN_HEIGHT};
use crate::sim::scenario::Scenario;
use crate::sim::sensors::{AidingSimulator, ImuSimulator, rng};
use crate::sim::timing::TimeIter;
use crate::sim::trajectory::TrajectorySimulator;

/// Why a simulation stopped.
#[derive(Debug, thiserror::Error)]
pub enum SimError<E: std::error::Error + 'static> {
    /// The trajectory left the supported height range.
    #[error("at t = {t_s} s the trajectory's height {height_m} m left the supported range")]
    HeightOutOfRange {
        /// Time [s].
        t_s: f64,
        /// Height [m].
        height_m: f64,
    },
    /// The record sink failed.
    #[error("writing the dataset: {0}")]
    Sink(#[source] E),
}

/// What a run produced.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SimSummary {
    /// IMU samples.
    pub imu_samples: u64,
    /// Measurements per sensor (scenario order).
    pub measurements: Vec<u64>,
    /// Truth records.
    pub truth_records: u64,
    /// IMU samples left out (dropouts and random losses).
    pub imu_lost: u64,
}

/// Random stream numbers: 0 for the IMU, 1 + i for sensor i, 2000 for IMU losses.
const IMU_STREAM: u64 = 0;
const IMU_LOSS_STREAM: u64 = 2000;

/// Run `scenario`, passing every record to `emit` (in time order) and the fraction done to
/// `progress` about a thousand times.
pub fn simulate<E: std::error::Error + 'static>(
    scenario: &Scenario,
    mut emit: impl FnMut(Record) -> Result<(), E>,
    mut progress: impl FnMut(f64),
) -> Result<SimSummary, SimError<E>> {
    let mut traj = TrajectorySimulator::new(scenario.trajectory.clone(), scenario.max_substep_s);
    let mut imu = ImuSimulator::new(scenario.imu.clone(), rng(scenario.seed, IMU_STREAM));
    let duration = scenario.trajectory.duration;
    let mut sensors: Vec<AidingSimulator> = scenario
        .sensors
        .iter()
        .enumerate()
        .map(|(i, s)| AidingSimulator::new(s.clone(), rng(scenario.seed, 1 + i as u64)))
        .collect();
    let mut times: Vec<std::iter::Peekable<TimeIter<'_>>> = scenario
        .sensors
        .iter()
        .map(|s| s.timing.iter(duration).peekable())
        .collect();
    let mut summary = SimSummary {
        measurements: vec![0; sensors.len()],
        ..SimSummary::default()
    };
    let n_imu = (duration * scenario.imu_rate_hz + 1e-9).floor() as u64;
    let progress_every = (n_imu / 1000).max(1);
    // Lost IMU samples: index ranges of the dropouts, and a seeded random loss.
    let loss = &scenario.imu_loss;
    let dropouts: Vec<(u64, u64)> = loss
        .dropouts
        .iter()
        .map(|&(t_s, n)| {
            let k0 = ((t_s * scenario.imu_rate_hz) - 1e-9).ceil().max(1.0) as u64;
            (k0, k0 + n)
        })
        .collect();
    let mut loss_rng = rng(scenario.seed, IMU_LOSS_STREAM);
    // Delayed measurements by arrival time (then order of making).
    let delays: Vec<f64> = scenario
        .sensors
        .iter()
        .map(|s| s.delivery_delay_s)
        .collect();
    let mut delayed = std::collections::BTreeMap::<(u64, u64), Measurement>::new();
    let mut made = 0u64;

    // Measurements up to and including `t_end` (strictly before it when `before`), in time order.
    type Delayed = std::collections::BTreeMap<(u64, u64), Measurement>;
    let mut measure_until = |traj: &mut TrajectorySimulator,
                             t_end: f64,
                             inclusive: bool,
                             summary: &mut SimSummary,
                             delayed: &mut Delayed,
                             emit: &mut dyn FnMut(Record) -> Result<(), E>|
     -> Result<(), SimError<E>> {
        loop {
            let next = times
                .iter_mut()
                .enumerate()
                .filter_map(|(i, it)| it.peek().map(|&t| (i, t)))
                .filter(|&(_, t)| if inclusive { t <= t_end } else { t < t_end })
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            let Some((i, t)) = next else { return Ok(()) };
            times[i].next();
            if t > traj.t() {
                traj.advance_to(t);
            }
            let truth = traj.truth();
            if let Some(value) = sensors[i].measure(&truth) {
                let m = Measurement {
                    sensor: i as u16,
                    t,
                    value,
                };
                if delays[i] > 0.0 {
                    // Arrival times are non-negative: their bit patterns sort as the numbers.
                    delayed.insert(((t + delays[i]).to_bits(), made), m);
                    made += 1;
                } else {
                    emit(Record::Measurement(m)).map_err(SimError::Sink)?;
                }
                summary.measurements[i] += 1;
            }
        }
    };

    // The first truth carries the IMU's biases at the start too (as every later one does).
    let mut truth0 = TruthRecord::from(&traj.truth());
    (truth0.gyro_bias_b, truth0.accel_bias_b) = imu.total_biases();
    emit(Record::Truth(truth0)).map_err(SimError::Sink)?;
    summary.truth_records += 1;
    measure_until(&mut traj, 0.0, true, &mut summary, &mut delayed, &mut emit)?;
    for k in 1..=n_imu {
        let t_k = k as f64 / scenario.imu_rate_hz;
        measure_until(&mut traj, t_k, false, &mut summary, &mut delayed, &mut emit)?;
        let exact = traj.imu_interval(t_k);
        let truth = traj.truth();
        if !(MIN_HEIGHT..=MAX_HEIGHT).contains(&truth.h) || !truth.h.is_finite() {
            return Err(SimError::HeightOutOfRange {
                t_s: t_k,
                height_m: truth.h,
            });
        }
        // The bias the IMU applies over this interval (its Gauss-Markov part steps after it).
        let (gyro_bias_b, accel_bias_b) = imu.total_biases();
        let inc = imu.corrupt(&exact);
        let lost_random = loss.loss_rate > 0.0 && loss_rng.random::<f64>() < loss.loss_rate;
        let lost = lost_random || dropouts.iter().any(|&(a, b)| (a..b).contains(&k));
        if lost {
            summary.imu_lost += 1;
        } else {
            emit(Record::Imu(ImuSample { t: t_k, inc })).map_err(SimError::Sink)?;
            summary.imu_samples += 1;
        }
        let mut truth_rec = TruthRecord::from(&truth);
        truth_rec.gyro_bias_b = gyro_bias_b;
        truth_rec.accel_bias_b = accel_bias_b;
        emit(Record::Truth(truth_rec)).map_err(SimError::Sink)?;
        summary.truth_records += 1;
        measure_until(&mut traj, t_k, true, &mut summary, &mut delayed, &mut emit)?;
        // Delayed measurements that have arrived by now.
        while let Some(e) = delayed.first_entry() {
            if f64::from_bits(e.key().0) > t_k + 1e-9 {
                break;
            }
            emit(Record::Measurement(e.remove())).map_err(SimError::Sink)?;
        }
        if k % progress_every == 0 {
            progress(k as f64 / n_imu as f64);
        }
    }
    // Measurements after the last IMU time, up to the mission end, then the delayed ones.
    measure_until(
        &mut traj,
        duration,
        true,
        &mut summary,
        &mut delayed,
        &mut emit,
    )?;
    while let Some((_, m)) = delayed.pop_first() {
        emit(Record::Measurement(m)).map_err(SimError::Sink)?;
    }
    progress(1.0);
    Ok(summary)
}
