//! Measurement times: a constant rate, a rate per interval (rate 0 = dropout), or an explicit
//! list of times. Times are computed as `start + k / rate` (never by accumulating a step), so
//! they are exactly the requested ones to rounding.

/// One interval of a piecewise rate: times `start_s + k / rate_hz` in `[start_s, end_s)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateInterval {
    /// Start [s], inclusive.
    pub start_s: f64,
    /// End [s], exclusive.
    pub end_s: f64,
    /// Rate [Hz]; 0 is a dropout.
    pub rate_hz: f64,
}

/// When a sensor measures.
#[derive(Clone, Debug, PartialEq)]
pub enum Timing {
    /// `start_s + k / rate_hz` for k = 0, 1, ... up to the mission end.
    Rate {
        /// Rate [Hz], > 0.
        rate_hz: f64,
        /// First time [s].
        start_s: f64,
    },
    /// Piecewise rate, intervals sorted and not overlapping.
    Intervals(Vec<RateInterval>),
    /// Explicit times [s], strictly increasing.
    Times(Vec<f64>),
}

impl Timing {
    /// Number of times within `[0, duration]` (for validating memory and output size).
    pub fn count(&self, duration: f64) -> f64 {
        match self {
            Timing::Rate { rate_hz, start_s } => {
                ((duration - start_s).max(0.0) * rate_hz).floor() + 1.0
            }
            Timing::Intervals(iv) => iv
                .iter()
                .map(|i| ((i.end_s.min(duration) - i.start_s).max(0.0) * i.rate_hz).ceil())
                .sum(),
            Timing::Times(t) => t.iter().filter(|&&t| t <= duration).count() as f64,
        }
    }

    /// Iterator over the times within `[0, duration]`, in increasing order.
    pub fn iter(&self, duration: f64) -> TimeIter<'_> {
        TimeIter {
            timing: self,
            duration,
            interval: 0,
            k: 0,
        }
    }
}

/// Iterator of [`Timing::iter`].
#[derive(Clone, Debug)]
pub struct TimeIter<'a> {
    timing: &'a Timing,
    duration: f64,
    interval: usize,
    k: u64,
}

impl Iterator for TimeIter<'_> {
    type Item = f64;
    fn next(&mut self) -> Option<f64> {
        match self.timing {
            Timing::Rate { rate_hz, start_s } => {
                let t = start_s + self.k as f64 / rate_hz;
                self.k += 1;
                (t <= self.duration).then_some(t)
            }
            Timing::Intervals(iv) => loop {
                let i = iv.get(self.interval)?;
                if i.rate_hz > 0.0 {
                    let t = i.start_s + self.k as f64 / i.rate_hz;
                    if t < i.end_s && t <= self.duration {
                        self.k += 1;
                        return Some(t);
                    }
                }
                self.interval += 1;
                self.k = 0;
            },
            Timing::Times(ts) => {
                let t = *ts.get(self.k as usize)?;
                self.k += 1;
                (t <= self.duration).then_some(t)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_rate_gives_exact_times() {
        let t: Vec<f64> = Timing::Rate {
            rate_hz: 10.0,
            start_s: 0.5,
        }
        .iter(1.0)
        .collect();
        assert_eq!(t, vec![0.5, 0.6, 0.7, 0.8, 0.9, 1.0]);
        // 3 Hz for an hour: the last time is exactly 3600 (no accumulated rounding).
        let t: Vec<f64> = Timing::Rate {
            rate_hz: 3.0,
            start_s: 0.0,
        }
        .iter(3600.0)
        .collect();
        assert_eq!(t.len(), 10801);
        assert_eq!(*t.last().unwrap(), 3600.0);
        assert_eq!(t[7], 7.0 / 3.0);
    }

    #[test]
    fn intervals_with_a_dropout() {
        let timing = Timing::Intervals(vec![
            RateInterval {
                start_s: 0.0,
                end_s: 2.0,
                rate_hz: 1.0,
            },
            RateInterval {
                start_s: 2.0,
                end_s: 100.0,
                rate_hz: 0.0,
            },
            RateInterval {
                start_s: 100.0,
                end_s: 101.0,
                rate_hz: 4.0,
            },
        ]);
        let t: Vec<f64> = timing.iter(1000.0).collect();
        assert_eq!(t, vec![0.0, 1.0, 100.0, 100.25, 100.5, 100.75]);
        assert_eq!(timing.count(1000.0), 6.0);
        // The dropout alone produces nothing.
        let only = Timing::Intervals(vec![RateInterval {
            start_s: 0.0,
            end_s: 50.0,
            rate_hz: 0.0,
        }]);
        assert_eq!(only.iter(100.0).count(), 0);
    }

    #[test]
    fn explicit_times_are_returned_unchanged() {
        let ts = vec![0.0, 0.123_456_789, 17.0, 99.999];
        let t: Vec<f64> = Timing::Times(ts.clone()).iter(100.0).collect();
        assert_eq!(t, ts);
        let t: Vec<f64> = Timing::Times(ts).iter(17.0).collect();
        assert_eq!(t, vec![0.0, 0.123_456_789, 17.0]);
    }
}
