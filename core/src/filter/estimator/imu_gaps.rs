//! IMU steps with real timing: the stamps' intervals, and gaps bridged by interpolated
//! sub-steps with the process noise of what the interpolation cannot know.

use super::*;

/// The last good IMU sample's mean rates (for bridging a gap after it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LastRates {
    /// Midpoint of its interval [s].
    pub t_mid: f64,
    /// Mean angular rate [rad/s].
    pub omega: Vector3<f64>,
    /// Mean specific force [m/s^2].
    pub f: Vector3<f64>,
}

impl LastRates {
    /// The mean rates of a sample.
    pub fn of(s: &ImuSample) -> Self {
        Self {
            t_mid: s.t - 0.5 * s.inc.dt,
            omega: s.inc.dtheta_ib_b.into_vector() / s.inc.dt,
            f: s.inc.dv_ib_b.into_vector() / s.inc.dt,
        }
    }
}

/// One increment to integrate, ending at `t_end`, with its extra process noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuStep {
    /// The increment.
    pub inc: ImuIncrement,
    /// End of its interval [s].
    pub t_end: f64,
    /// Extra process noise (bridged steps).
    pub extra: ExtraNoise,
    /// The [`flags`] this step sets on the next row (bridged steps: a gap, degraded).
    pub flags: u32,
}

/// A bridged gap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gap {
    /// Sub-steps it was bridged with.
    pub steps: u64,
    /// Its length [s].
    pub length_s: f64,
}

/// The increments that take the navigation from the epoch `now` to the sample `s` (whose
/// stamp must be later): the sample alone when it follows on, or a bridge of sub-steps of the
/// sample interval over a gap (rates interpolated from `last` to the sample, extra process
/// noise of the interpolation, see the module documentation) and then the sample. A sample
/// that starts before `now` (the estimator's start) is taken in proportion. A gap longer than
/// `timing.max_imu_gap_s` is an error.
pub fn imu_steps(
    now: f64,
    last: Option<&LastRates>,
    s: &ImuSample,
    timing: &TimingOptions,
) -> Result<(Vec<ImuStep>, Option<Gap>), FilterError> {
    let dt = s.inc.dt;
    let gap = s.t - now;
    let mine = LastRates::of(s);
    if gap > 1.5 * dt {
        let bridge = gap - dt;
        if bridge > timing.max_imu_gap_s {
            return Err(FilterError::ImuGapTooLong {
                t_s: s.t,
                gap_s: bridge,
                max_s: timing.max_imu_gap_s,
            });
        }
        let n = ((bridge / dt) - 1e-6).ceil().max(1.0) as usize;
        let h = bridge / n as f64;
        let last = last.copied().unwrap_or(LastRates { t_mid: now, ..mine });
        let extra = ExtraNoise {
            attitude: timing.gap_rate_walk.powi(2) * bridge * bridge / 12.0,
            velocity: timing.gap_accel_walk.powi(2) * bridge * bridge / 12.0,
        };
        let flags = flags::IMU_GAP | if bridge > MAX_DT { flags::DEGRADED } else { 0 };
        let mut steps = Vec::with_capacity(n + 1);
        for j in 0..n {
            let t_end = if j + 1 == n {
                s.t - dt
            } else {
                now + h * (j + 1) as f64
            };
            let t_mid = now + h * (j as f64 + 0.5);
            let span = mine.t_mid - last.t_mid;
            let w = if span > 0.0 {
                ((t_mid - last.t_mid) / span).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let om = last.omega * (1.0 - w) + mine.omega * w;
            let ff = last.f * (1.0 - w) + mine.f * w;
            steps.push(ImuStep {
                inc: ImuIncrement {
                    dtheta_ib_b: Vec3::from_vector(om * h),
                    dv_ib_b: Vec3::from_vector(ff * h),
                    dt: h,
                },
                t_end,
                extra,
                flags,
            });
        }
        steps.push(ImuStep {
            inc: s.inc,
            t_end: s.t,
            extra: ExtraNoise::default(),
            flags: 0,
        });
        return Ok((
            steps,
            Some(Gap {
                steps: n as u64,
                length_s: bridge,
            }),
        ));
    }
    let inc = if gap < 0.5 * dt {
        // The sample starts before `now`: the part after it, in proportion.
        s.inc.portion(gap / dt, gap)
    } else {
        ImuIncrement { dt: gap, ..s.inc }
    };
    Ok((
        vec![ImuStep {
            inc,
            t_end: s.t,
            extra: ExtraNoise::default(),
            flags: 0,
        }],
        None,
    ))
}

/// Whether an IMU sample at `t_sample` can follow the epoch `t_now` (a finite, later stamp).
pub fn imu_in_order(t_sample: f64, t_now: f64) -> bool {
    t_sample.is_finite() && t_sample > t_now
}
