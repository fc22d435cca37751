//! Checks of single located values: finite, signed, required, piecewise parameters, profiles
//! and timing tables, each error naming its key.

use super::*;

pub(super) fn finite(v: &Val<f64>, key: &str) -> Result<f64, ScenarioError> {
    if v.v.is_finite() {
        Ok(v.v)
    } else {
        Err(v.at.err(key, "must be a finite number"))
    }
}

pub(super) fn non_negative(v: &Val<f64>, key: &str) -> Result<f64, ScenarioError> {
    let x = finite(v, key)?;
    if x < 0.0 {
        return Err(v.at.err(key, format!("must be >= 0, got {x}")));
    }
    Ok(x)
}

pub(super) fn positive(v: &Val<f64>, key: &str) -> Result<f64, ScenarioError> {
    let x = finite(v, key)?;
    if x <= 0.0 {
        return Err(v.at.err(key, format!("must be > 0, got {x}")));
    }
    Ok(x)
}

pub(super) fn finite3(v: &Val<[f64; 3]>, key: &str) -> Result<Vector3<f64>, ScenarioError> {
    if v.v.iter().all(|x| x.is_finite()) {
        Ok(Vector3::from(v.v))
    } else {
        Err(v.at.err(key, "must be three finite numbers"))
    }
}

pub(super) fn required<'a, T>(
    v: &'a Option<Val<T>>,
    key: &str,
    owner: &Loc,
    what: &str,
) -> Result<&'a Val<T>, ScenarioError> {
    v.as_ref()
        .ok_or_else(|| owner.err(key, format!("is required for {what}")))
}

pub(super) fn param(
    v: &Val<RawParam>,
    key: &str,
    scale: f64,
    duration: f64,
    sign: Sign,
) -> Result<Param, ScenarioError> {
    let check = |x: f64| -> Result<f64, ScenarioError> {
        if !x.is_finite() {
            return Err(v.at.err(key, "values must be finite"));
        }
        if sign == Sign::NonNegative && x < 0.0 {
            return Err(v.at.err(key, format!("must be >= 0, got {x}")));
        }
        if sign == Sign::Positive && x <= 0.0 {
            return Err(v.at.err(
                key,
                format!(
                    "must be > 0, got {x} (the estimator refuses a measurement with a sigma <= 0)"
                ),
            ));
        }
        Ok(x * scale)
    };
    match &v.v {
        RawParam::Constant(x) => Ok(Param::Constant(check(*x)?)),
        RawParam::Steps { t_s, value } => {
            if t_s.is_empty() || t_s.len() != value.len() {
                return Err(v.at.err(
                    key,
                    "`t_s` and `value` must be non-empty and of equal length",
                ));
            }
            check_times(t_s, duration, &v.at, key)?;
            Ok(Param::Steps {
                t_s: t_s.clone(),
                value: value.iter().map(|&x| check(x)).collect::<Result<_, _>>()?,
            })
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
pub(super) enum Sign {
    Any,
    NonNegative,
    /// A sigma: the estimator refuses a measurement whose sigma is not positive.
    Positive,
}

pub(super) fn check_times(
    t: &[f64],
    duration: f64,
    at: &Loc,
    key: &str,
) -> Result<(), ScenarioError> {
    for w in t.windows(2) {
        if w[1] <= w[0] {
            return Err(at.err(
                key,
                format!("times must increase strictly ({} then {})", w[0], w[1]),
            ));
        }
    }
    if let Some(&bad) = t
        .iter()
        .find(|&&x| !x.is_finite() || x < 0.0 || x > duration)
    {
        return Err(at.err(
            key,
            format!("time {bad} s is outside the mission [0, {duration}] s"),
        ));
    }
    Ok(())
}

pub(super) fn profile(
    v: &Val<RawProfile>,
    key: &str,
    scale: f64,
    duration: f64,
) -> Result<Profile, ScenarioError> {
    match &v.v {
        RawProfile::Constant(x) => {
            if !x.iter().all(|x| x.is_finite()) {
                return Err(v.at.err(key, "must be three finite numbers"));
            }
            Ok(Profile::Constant(Vector3::from(*x) * scale))
        }
        RawProfile::Piecewise { t_s, value } => {
            if t_s.len() < 2 || t_s.len() != value.len() {
                return Err(v.at.err(
                    key,
                    "`t_s` and `value` need at least two knots, as many of each",
                ));
            }
            check_times(t_s, duration, &v.at, key)?;
            if !value.iter().flatten().all(|x| x.is_finite()) {
                return Err(v.at.err(key, "values must be finite"));
            }
            Ok(Profile::PiecewiseLinear {
                t_s: t_s.clone(),
                value: value.iter().map(|x| Vector3::from(*x) * scale).collect(),
            })
        }
    }
}

pub(super) fn timing(
    v: &Val<RawTiming>,
    key: &str,
    duration: f64,
) -> Result<Timing, ScenarioError> {
    let r = &v.v;
    let given = [
        r.rate_hz.is_some(),
        r.intervals.is_some(),
        r.times_s.is_some(),
    ];
    if given.iter().filter(|&&g| g).count() != 1 {
        return Err(v.at.err(
            key,
            "give exactly one of `rate_hz`, `intervals` or `times_s`",
        ));
    }
    let rate_ok = |rate: f64, allow_zero: bool| -> Result<(), ScenarioError> {
        if !rate.is_finite() || rate < 0.0 || (!allow_zero && rate == 0.0) || rate > MAX_RATE_HZ {
            return Err(v.at.err(
                key,
                format!(
                    "rate {rate} Hz must be in {}(0, {MAX_RATE_HZ}] Hz",
                    if allow_zero { "{0} or " } else { "" }
                ),
            ));
        }
        Ok(())
    };
    if let Some(rate) = r.rate_hz {
        rate_ok(rate, false)?;
        let start_s = r.start_s.unwrap_or(0.0);
        if !(0.0..=duration).contains(&start_s) {
            return Err(v
                .at
                .err(key, format!("start_s {start_s} is outside the mission")));
        }
        return Ok(Timing::Rate {
            rate_hz: rate,
            start_s,
        });
    }
    if r.start_s.is_some() {
        return Err(v.at.err(key, "`start_s` goes with `rate_hz` only"));
    }
    if let Some(iv) = &r.intervals {
        let mut out = Vec::new();
        let mut prev_end = 0.0f64;
        for (i, x) in iv.iter().enumerate() {
            rate_ok(x.rate_hz, true)?;
            if !(x.start_s.is_finite() && x.end_s.is_finite())
                || x.end_s <= x.start_s
                || x.start_s < prev_end
            {
                return Err(v.at.err(
                    key,
                    format!("interval {i} [{}, {}) must have start < end and not overlap the previous one", x.start_s, x.end_s),
                ));
            }
            prev_end = x.end_s;
            out.push(RateInterval {
                start_s: x.start_s,
                end_s: x.end_s,
                rate_hz: x.rate_hz,
            });
        }
        return Ok(Timing::Intervals(out));
    }
    let t = r.times_s.clone().unwrap_or_default();
    check_times(&t, duration, &v.at, key)?;
    Ok(Timing::Times(t))
}
