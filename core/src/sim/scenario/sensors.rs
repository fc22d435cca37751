//! Validation of the IMU and aiding-sensor tables into their SI models, and of the initial
//! position.

use super::*;

pub(super) fn validate_imu_loss(imu: &Imu, duration: f64) -> Result<ImuLoss, ScenarioError> {
    let mut out = ImuLoss::default();
    if let Some(d) = &imu.dropouts {
        for (i, x) in d.v.iter().enumerate() {
            let key = format!("imu.dropouts[{i}]");
            if !(x.t_s.is_finite() && (0.0..=duration).contains(&x.t_s)) {
                return Err(d.at.err(
                    &format!("{key}.t_s"),
                    format!(
                        "must be within the mission [0, {duration}] s, got {}",
                        x.t_s
                    ),
                ));
            }
            if !(1..=10_000_000).contains(&x.samples) {
                return Err(d.at.err(
                    &format!("{key}.samples"),
                    format!("must be in 1..=10000000, got {}", x.samples),
                ));
            }
            out.dropouts.push((x.t_s, x.samples));
        }
    }
    if let Some(r) = &imu.loss_rate {
        let x = finite(r, "imu.loss_rate")?;
        if !(0.0..=0.5).contains(&x) {
            return Err(r
                .at
                .err("imu.loss_rate", format!("must be in [0, 0.5], got {x}")));
        }
        out.loss_rate = x;
    }
    Ok(out)
}

pub(super) fn load_spec(
    name: &str,
    key: &str,
    at: &Loc,
    resolve: &SpecResolver<'_>,
) -> Result<(String, String), ScenarioError> {
    resolve(name).ok_or_else(|| {
        at.err(
            key,
            format!(
                "no sensor specification named `{}` (see `aidnav simulate --list`)",
                crate::policy::clip(name)
            ),
        )
    })
}

pub(super) fn initial_position(
    ini: &RawInitial,
    src: &Source<'_>,
    at: &Loc,
) -> Result<Position, ScenarioError> {
    let h = lift(Some(ini.h_m.clone()), src).unwrap();
    let hv = finite(&h, "initial.h_m")?;
    let (lo, hi) = (MIN_HEIGHT + HEIGHT_MARGIN_M, MAX_HEIGHT - HEIGHT_MARGIN_M);
    if !(lo..=hi).contains(&hv) {
        return Err(h.at.err(
            "initial.h_m",
            format!(
                "must be within [{lo}, {hi}] m ({HEIGHT_MARGIN_M} m inside the supported range, which an estimate's vertical channel must not leave)"
            ),
        ));
    }
    match (&ini.lat_deg, &ini.lon_deg, &ini.n_vector) {
        (Some(lat), Some(lon), None) => {
            let lat = lift(Some(lat.clone()), src).unwrap();
            let lon = lift(Some(lon.clone()), src).unwrap();
            let la = finite(&lat, "initial.lat_deg")?;
            let lo = finite(&lon, "initial.lon_deg")?;
            if la.abs() > 90.0 {
                return Err(lat.at.err(
                    "initial.lat_deg",
                    format!("must be within [-90, 90], got {la}"),
                ));
            }
            if lo.abs() > 180.0 {
                return Err(lon.at.err(
                    "initial.lon_deg",
                    format!("must be within [-180, 180], got {lo}"),
                ));
            }
            Position::from_lat_lon(la.to_radians(), lo.to_radians(), hv)
                .map_err(|e| at.err("initial", e.to_string()))
        }
        (None, None, Some(n)) => {
            let n = lift(Some(n.clone()), src).unwrap();
            let v = finite3(&n, "initial.n_vector")?;
            Position::from_n(v, hv).map_err(|e| n.at.err("initial.n_vector", e.to_string()))
        }
        _ => Err(at.err(
            "initial",
            "give either `lat_deg` and `lon_deg`, or `n_vector`",
        )),
    }
}

pub(super) fn triad(imu: &Imu, gyro: bool) -> Result<TriadErrors, ScenarioError> {
    let scale_sigma = if gyro {
        (
            &imu.gyro_scale_factor_sigma_ppm,
            "imu.gyro_scale_factor_sigma_ppm",
        )
    } else {
        (
            &imu.accel_scale_factor_sigma_ppm,
            "imu.accel_scale_factor_sigma_ppm",
        )
    };
    let (bias, bias_sigma, gm_sigma, gm_tau, white, scale, mis, unit, white_unit, names) = if gyro {
        (
            &imu.gyro_bias_deg_per_h,
            &imu.gyro_bias_sigma_deg_per_h,
            &imu.gyro_gm_sigma_deg_per_h,
            &imu.gyro_gm_tau_s,
            &imu.gyro_arw_deg_per_sqrt_h,
            &imu.gyro_scale_factor_ppm,
            &imu.gyro_misalignment_mrad,
            DEG_PER_H,
            // deg/sqrt(h) -> rad/sqrt(s)
            core::f64::consts::PI / 180.0 / 60.0,
            [
                "imu.gyro_bias_deg_per_h",
                "imu.gyro_bias_sigma_deg_per_h",
                "imu.gyro_gm_sigma_deg_per_h",
                "imu.gyro_gm_tau_s",
                "imu.gyro_arw_deg_per_sqrt_h",
                "imu.gyro_scale_factor_ppm",
                "imu.gyro_misalignment_mrad",
            ],
        )
    } else {
        (
            &imu.accel_bias_mg,
            &imu.accel_bias_sigma_mg,
            &imu.accel_gm_sigma_mg,
            &imu.accel_gm_tau_s,
            &imu.accel_vrw_mps_per_sqrt_h,
            &imu.accel_scale_factor_ppm,
            &imu.accel_misalignment_mrad,
            MG,
            // m/s/sqrt(h) -> m/s/sqrt(s)
            1.0 / 60.0,
            [
                "imu.accel_bias_mg",
                "imu.accel_bias_sigma_mg",
                "imu.accel_gm_sigma_mg",
                "imu.accel_gm_tau_s",
                "imu.accel_vrw_mps_per_sqrt_h",
                "imu.accel_scale_factor_ppm",
                "imu.accel_misalignment_mrad",
            ],
        )
    };
    let mut e = TriadErrors::none();
    if let Some(b) = bias {
        e.bias = finite3(b, names[0])? * unit;
    }
    if let Some(s) = bias_sigma {
        e.bias_sigma = non_negative(s, names[1])? * unit;
    }
    match (gm_sigma, gm_tau) {
        (Some(s), Some(t)) => {
            e.gm_sigma = non_negative(s, names[2])? * unit;
            e.gm_tau = positive(t, names[3])?;
        }
        (None, None) => {}
        (Some(s), None) => {
            return Err(s
                .at
                .err(names[3], format!("is required with `{}`", names[2])));
        }
        (None, Some(t)) => {
            return Err(t
                .at
                .err(names[2], format!("is required with `{}`", names[3])));
        }
    }
    if let Some(w) = white {
        e.white = non_negative(w, names[4])? * white_unit;
    }
    if let Some(s) = scale {
        e.scale = finite3(s, names[5])? * 1e-6;
    }
    if let Some(m) = mis {
        e.misalignment = finite3(m, names[6])? * 1e-3;
    }
    if let Some(v) = scale_sigma.0 {
        e.scale_sigma = non_negative(v, scale_sigma.1)? * 1e-6;
    }
    Ok(e)
}

pub(super) fn validate_imu(imu: &Imu, at: &Loc) -> Result<(f64, ImuModel), ScenarioError> {
    if let Some(k) = &imu.kind
        && k.v != "imu"
    {
        return Err(k.at.err(
            "imu.kind",
            format!(
                "an IMU specification must have kind = \"imu\", got \"{}\"",
                crate::policy::clip(&k.v)
            ),
        ));
    }
    let rate = required(&imu.rate_hz, "imu.rate_hz", at, "the IMU")?;
    let r = positive(rate, "imu.rate_hz")?;
    let min = crate::policy::MIN_IMU_RATE_HZ;
    if !(min..=MAX_RATE_HZ).contains(&r) {
        return Err(rate.at.err(
            "imu.rate_hz",
            format!(
                "must be within [{min}, {MAX_RATE_HZ}] Hz (the strapdown refuses IMU intervals above {} s)",
                crate::strapdown::MAX_DT
            ),
        ));
    }
    Ok((
        r,
        ImuModel {
            gyro: triad(imu, true)?,
            accel: triad(imu, false)?,
        },
    ))
}

pub(super) fn validate_sensor(
    s: &Sensor,
    i: usize,
    at: &Loc,
    duration: f64,
) -> Result<AidingSpec, ScenarioError> {
    let key = |k: &str| format!("sensor[{i}].{k}");
    let name = required(&s.name, &key("name"), at, "every sensor")?
        .v
        .clone();
    let kind_v = required(&s.kind, &key("kind"), at, "every sensor")?;
    let kind = SensorKind::from_name(&kind_v.v).ok_or_else(|| {
        kind_v.at.err(
            &key("kind"),
            format!(
                "unknown sensor kind `{}`; one of {}",
                crate::policy::clip(&kind_v.v),
                SensorKind::ALL.map(|k| k.name()).join(", ")
            ),
        )
    })?;
    let what = format!("a {} sensor", kind.name());
    // Keys each kind may have, beyond name/kind/spec/description/timing.
    let allowed: &[&str] = match kind {
        SensorKind::Position => &[
            "lever_arm_b_m",
            "sigma_m",
            "gm_sigma_m",
            "gm_tau_s",
            "height_sigma_m",
            "wild_points",
        ],
        SensorKind::Depth | SensorKind::Height => &["lever_arm_b_m", "sigma_m", "bias_m"],
        SensorKind::Dvl => &[
            "lever_arm_b_m",
            "sigma_mps",
            "scale_factor_ppm",
            "bias_mps",
            "misalignment_deg",
            "bottom_lock_loss_s",
        ],
        SensorKind::Heading => &["sigma_deg", "bias_deg"],
        SensorKind::Zupt => &["sigma_mps"],
        SensorKind::Range => &["lever_arm_b_m", "sigma_m", "bias_m", "transponder"],
        SensorKind::Velocity => &["lever_arm_b_m", "sigma_mps", "vertical_sigma_mps"],
        SensorKind::Nhc => &["lever_arm_b_m", "sigma_mps"],
        SensorKind::Odometer => &["lever_arm_b_m", "sigma_mps", "scale_factor_ppm"],
        SensorKind::Zaru => &["sigma_deg_per_s"],
    };
    for (k, loc) in s.set_keys() {
        if ![
            "name",
            "kind",
            "spec",
            "description",
            "timing",
            "delivery_delay_s",
        ]
        .contains(&k)
            && !allowed.contains(&k)
        {
            return Err(loc.err(
                &key(k),
                format!(
                    "does not apply to {what} (it takes: {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    let timing = timing(
        required(&s.timing, &key("timing"), at, &what)?,
        &key("timing"),
        duration,
    )?;
    let lever_arm_b = match &s.lever_arm_b_m {
        Some(l) => {
            let v = finite3(l, &key("lever_arm_b_m"))?;
            if !crate::policy::lever_arm_ok(&l.v) {
                return Err(l.at.err(
                    &key("lever_arm_b_m"),
                    format!(
                        "is {:.3e} m long, more than {} m (a unit mistake?)",
                        v.norm(),
                        crate::policy::MAX_LEVER_ARM_M
                    ),
                ));
            }
            v
        }
        None => Vector3::zeros(),
    };
    if let Err(why) = crate::policy::check_name(&name) {
        let loc = s.name.as_ref().map_or(at, |n| &n.at);
        return Err(loc.err(&key("name"), why));
    }
    let p = |v: &Option<Val<RawParam>>,
             k: &str,
             scale: f64,
             sign: Sign|
     -> Result<Option<Param>, ScenarioError> {
        v.as_ref()
            .map(|v| param(v, &key(k), scale, duration, sign))
            .transpose()
    };
    // A scale factor [ppm] as a fraction (0 when absent), and a triple (zeros when absent).
    let scale_factor = || -> Result<f64, ScenarioError> {
        let ppm = s.scale_factor_ppm.as_ref();
        Ok(ppm
            .map(|v| finite(v, &key("scale_factor_ppm")))
            .transpose()?
            .unwrap_or(0.0)
            * 1e-6)
    };
    let triple = |v: &Option<Val<[f64; 3]>>, k: &str| -> Result<Vector3<f64>, ScenarioError> {
        let v = v.as_ref().map(|v| finite3(v, &key(k))).transpose()?;
        Ok(v.unwrap_or_else(Vector3::zeros))
    };
    let need = |v: &Option<Val<RawParam>>, k: &str, scale: f64| -> Result<Param, ScenarioError> {
        let v = required(v, &key(k), at, &what)?;
        param(v, &key(k), scale, duration, Sign::Positive)
    };
    let zero = Param::Constant(0.0);
    let mut transponder_e = None;
    let model = match kind {
        SensorKind::Position => {
            let (gm_sigma_m, gm_tau_s) = match (&s.gm_sigma_m, &s.gm_tau_s) {
                (Some(a), Some(b)) => (
                    non_negative(a, &key("gm_sigma_m"))?,
                    positive(b, &key("gm_tau_s"))?,
                ),
                (None, None) => (0.0, 1.0),
                (Some(a), None) => {
                    return Err(a.at.err(&key("gm_tau_s"), "is required with `gm_sigma_m`"));
                }
                (None, Some(b)) => {
                    return Err(b.at.err(&key("gm_sigma_m"), "is required with `gm_tau_s`"));
                }
            };
            let mut wild_points = Vec::new();
            if let Some(w) = &s.wild_points {
                let mut prev = -1.0;
                for x in &w.v {
                    if !(x.t_s.is_finite() && x.north_m.is_finite() && x.east_m.is_finite())
                        || x.t_s <= prev
                        || x.t_s > duration
                    {
                        return Err(w.at.err(
                            &key("wild_points"),
                            "times must be finite, increasing and within the mission",
                        ));
                    }
                    prev = x.t_s;
                    wild_points.push(WildPoint {
                        t_s: x.t_s,
                        north_m: x.north_m,
                        east_m: x.east_m,
                    });
                }
            }
            AidingModel::Position {
                sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
                gm_sigma_m,
                gm_tau_s,
                height_sigma_m: p(&s.height_sigma_m, "height_sigma_m", 1.0, Sign::Positive)?,
                wild_points,
            }
        }
        SensorKind::Depth => AidingModel::Depth {
            sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
            bias_m: p(&s.bias_m, "bias_m", 1.0, Sign::Any)?.unwrap_or(zero),
        },
        SensorKind::Height => AidingModel::Height {
            sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
            bias_m: p(&s.bias_m, "bias_m", 1.0, Sign::Any)?.unwrap_or(zero),
        },
        SensorKind::Dvl => {
            let mut lock_loss = Vec::new();
            if let Some(l) = &s.bottom_lock_loss_s {
                for iv in &l.v {
                    if !(iv[0].is_finite() && iv[1].is_finite()) || iv[1] <= iv[0] {
                        return Err(l.at.err(
                            &key("bottom_lock_loss_s"),
                            "each interval is [start, end] with start < end",
                        ));
                    }
                    lock_loss.push((iv[0], iv[1]));
                }
            }
            AidingModel::Dvl {
                sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
                scale: scale_factor()?,
                bias_mps: triple(&s.bias_mps, "bias_mps")?,
                misalignment: triple(&s.misalignment_deg, "misalignment_deg")?.map(f64::to_radians),
                lock_loss,
            }
        }
        SensorKind::Heading => AidingModel::Heading {
            sigma_rad: need(&s.sigma_deg, "sigma_deg", core::f64::consts::PI / 180.0)?,
            bias_rad: p(
                &s.bias_deg,
                "bias_deg",
                core::f64::consts::PI / 180.0,
                Sign::Any,
            )?
            .unwrap_or(zero),
        },
        SensorKind::Zupt => AidingModel::Zupt {
            sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
        },
        SensorKind::Velocity => {
            let sigma_mps = need(&s.sigma_mps, "sigma_mps", 1.0)?;
            AidingModel::Velocity {
                vertical_sigma_mps: p(
                    &s.vertical_sigma_mps,
                    "vertical_sigma_mps",
                    1.0,
                    Sign::Positive,
                )?
                .unwrap_or_else(|| sigma_mps.clone()),
                sigma_mps,
            }
        }
        SensorKind::Nhc => AidingModel::Nhc {
            sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
        },
        SensorKind::Odometer => AidingModel::Odometer {
            sigma_mps: need(&s.sigma_mps, "sigma_mps", 1.0)?,
            scale: scale_factor()?,
        },
        SensorKind::Zaru => AidingModel::Zaru {
            sigma_rad_s: need(
                &s.sigma_deg_per_s,
                "sigma_deg_per_s",
                core::f64::consts::PI / 180.0,
            )?,
        },
        SensorKind::Range => {
            let t = required(&s.transponder, &key("transponder"), at, &what)?;
            let tr = &t.v;
            if !(tr.lat_deg.abs() <= 90.0 && tr.lon_deg.abs() <= 180.0 && tr.h_m.is_finite()) {
                return Err(t.at.err(
                    &key("transponder"),
                    "lat_deg within [-90, 90], lon_deg within [-180, 180], finite h_m",
                ));
            }
            let pos =
                Position::from_lat_lon(tr.lat_deg.to_radians(), tr.lon_deg.to_radians(), tr.h_m)
                    .map_err(|e| t.at.err(&key("transponder"), e.to_string()))?;
            transponder_e = Some(pos.ecef().into_vector());
            AidingModel::Range {
                sigma_m: need(&s.sigma_m, "sigma_m", 1.0)?,
                bias_m: p(&s.bias_m, "bias_m", 1.0, Sign::Any)?.unwrap_or(zero),
            }
        }
    };
    let delivery_delay_s = match &s.delivery_delay_s {
        Some(d) => {
            let x = non_negative(d, &key("delivery_delay_s"))?;
            if x > 3600.0 {
                return Err(d.at.err(&key("delivery_delay_s"), "must be at most 3600 s"));
            }
            x
        }
        None => 0.0,
    };
    Ok(AidingSpec {
        info: SensorInfo {
            name,
            kind,
            lever_arm_b,
            transponder_e,
        },
        timing,
        model,
        delivery_delay_s,
    })
}
