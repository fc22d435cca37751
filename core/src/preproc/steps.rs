//! The steps, each a method of [`Run`] in the order [`preprocess`] runs them: units, time
//! offsets, misalignment, lever arms, wild points, decimation. Each checks its own fields
//! (errors name them) and adds its line to the report.

use super::*;

impl Run<'_> {
    /// Step 1, units: values and sigmas converted to SI.
    pub(super) fn units(&mut self) -> Result<(), PreprocError> {
        for &(i, s) in &self.sensors {
            let Some(unit) = &s.unit else { continue };
            let kind = self.header.sensors[i].kind;
            let f = unit_factor(unit, kind, &format!("sensor `{}`.unit", s.name))?;
            for r in self.records.iter_mut() {
                if let Record::Measurement(m) = r
                    && m.sensor as usize == i
                {
                    scale_value(&mut m.value, f);
                }
            }
            self.report.steps.push(format!(
                "units: {} values and sigmas from {unit} to SI (x {f}), {} measurements",
                s.name,
                count(&self.records, i)
            ));
        }
        Ok(())
    }

    /// Step 2, time offsets, then back into time order (the order within a time is kept).
    pub(super) fn time_offsets(&mut self) -> Result<(), PreprocError> {
        let mut shifted = false;
        for &(i, s) in &self.sensors {
            let Some(dt) = s.time_offset_s else { continue };
            if !dt.is_finite() || dt.abs() > 3600.0 {
                return Err(bad(
                    format!("sensor `{}`.time_offset_s", s.name),
                    "a finite offset within an hour expected",
                ));
            }
            for r in self.records.iter_mut() {
                if let Record::Measurement(m) = r
                    && m.sensor as usize == i
                {
                    m.t += dt;
                }
            }
            shifted = true;
            self.report.steps.push(format!(
                "time offset: {} stamps {dt:+} s, {} measurements",
                s.name,
                count(&self.records, i)
            ));
        }
        if shifted {
            self.records.sort_by(|a, b| a.t().total_cmp(&b.t()));
        }
        Ok(())
    }

    /// Step 3, misalignment: IMU increments, and DVL velocities, rotated into the body axes.
    pub(super) fn misalignment(&mut self, imu: &ImuSteps) -> Result<(), PreprocError> {
        if let Some(deg) = imu.misalignment_deg {
            let c_bi = rot_of(deg, "imu.misalignment_deg")?;
            let mut n = 0;
            for r in self.records.iter_mut() {
                if let Record::Imu(s) = r {
                    s.inc.dtheta_ib_b = Vec3::from_vector(c_bi * s.inc.dtheta_ib_b.vector());
                    s.inc.dv_ib_b = Vec3::from_vector(c_bi * s.inc.dv_ib_b.vector());
                    n += 1;
                }
            }
            self.report.steps.push(format!(
                "misalignment: IMU increments rotated into the body axes (roll {}, pitch {}, yaw {} deg), {n} samples",
                deg[0], deg[1], deg[2]
            ));
        }
        for &(i, s) in &self.sensors {
            let Some(deg) = s.misalignment_deg else {
                continue;
            };
            let field = format!("sensor `{}`.misalignment_deg", s.name);
            if self.header.sensors[i].kind != SensorKind::Dvl {
                return Err(bad(field, "applies to a DVL only"));
            }
            let c = rot_of(deg, &field)?;
            for r in self.records.iter_mut() {
                if let Record::Measurement(m) = r
                    && m.sensor as usize == i
                    && let MeasValue::Dvl { v_b, .. } = &mut m.value
                {
                    *v_b = c * *v_b;
                }
            }
            self.report.steps.push(format!(
                "misalignment: {} velocities rotated into the body axes (roll {}, pitch {}, yaw {} deg), {} measurements",
                s.name,
                deg[0],
                deg[1],
                deg[2],
                count(&self.records, i)
            ));
        }
        Ok(())
    }

    /// Step 4, lever arms, set in the model: the header's sensor and the stored scenario's.
    pub(super) fn lever_arms(&mut self) -> Result<(), PreprocError> {
        for &(i, s) in &self.sensors {
            let Some(l) = s.lever_arm_b_m else { continue };
            let field = format!("sensor `{}`.lever_arm_b_m", s.name);
            if l.iter().any(|x| !x.is_finite() || x.abs() > 1000.0) {
                return Err(bad(field, "three finite lengths within 1 km expected"));
            }
            let old = self.header.sensors[i].lever_arm_b;
            self.header.sensors[i].lever_arm_b = Vector3::from(l);
            if let Some(text) = &self.header.scenario_toml {
                self.header.scenario_toml = Some(set_scenario_lever_arm(text, &s.name, l, &field)?);
            }
            self.report.steps.push(format!(
                "lever arm: {} set to [{}, {}, {}] m in the model (was [{}, {}, {}])",
                s.name, l[0], l[1], l[2], old.x, old.y, old.z
            ));
        }
        Ok(())
    }

    /// Step 5, wild points: IMU spikes replaced, aiding wild points removed, each listed.
    pub(super) fn wild_points(&mut self, imu: &ImuSteps) -> Result<(), PreprocError> {
        if let Some(w) = imu.wild_points {
            check_wild(&w, "imu.wild_points")?;
            let n = imu_spikes(&mut self.records, &w, &mut self.report.changes);
            self.report.steps.push(format!(
                "wild points: IMU, window {}, threshold {}: {n} samples replaced by the local median",
                w.window, w.threshold
            ));
        }
        for &(i, s) in &self.sensors {
            let Some(w) = s.wild_points else { continue };
            check_wild(&w, &format!("sensor `{}`.wild_points", s.name))?;
            let before = count(&self.records, i);
            let drop = wild_measurements(&self.records, i, &w);
            for &(k, ref why) in &drop {
                self.report.changes.push(Change {
                    t: self.records[k].t(),
                    stream: s.name.clone(),
                    step: "wild points",
                    action: "removed",
                    why: why.clone(),
                });
            }
            let set: std::collections::HashSet<usize> = drop.iter().map(|d| d.0).collect();
            let mut k = 0;
            self.records.retain(|_| {
                k += 1;
                !set.contains(&(k - 1))
            });
            self.report.steps.push(format!(
                "wild points: {}, window {}, threshold {}: {} of {before} removed",
                s.name,
                w.window,
                w.threshold,
                drop.len()
            ));
        }
        Ok(())
    }

    /// Step 6, decimation: IMU increments summed in groups, aiding sensors thinned to a minimum
    /// interval, each removal listed.
    pub(super) fn decimation(&mut self, imu: &ImuSteps) -> Result<(), PreprocError> {
        if let Some(n) = imu.decimate {
            if n == 0 || n > 1000 {
                return Err(bad("imu.decimate", "a factor from 1 to 1000 expected"));
            }
            if n > 1 {
                let imu_count = |records: &[Record]| {
                    records
                        .iter()
                        .filter(|r| matches!(r, Record::Imu(_)))
                        .count()
                };
                let before = imu_count(&self.records);
                self.records = decimate_imu(std::mem::take(&mut self.records), n as usize);
                let after = imu_count(&self.records);
                self.header.imu_rate_hz /= n as f64;
                if let Some(text) = &self.header.scenario_toml {
                    self.header.scenario_toml =
                        Some(set_scenario_imu_rate(text, self.header.imu_rate_hz)?);
                }
                self.report.steps.push(format!(
                    "decimation: IMU by {n}, {before} samples summed into {after} ({} Hz); coning within each sum is not kept",
                    self.header.imu_rate_hz
                ));
            }
        }
        for &(i, s) in &self.sensors {
            let Some(dt) = s.min_interval_s else { continue };
            if !(dt.is_finite() && dt > 0.0) {
                return Err(bad(
                    format!("sensor `{}`.min_interval_s", s.name),
                    "a positive interval expected",
                ));
            }
            let before = count(&self.records, i);
            let mut last = f64::NEG_INFINITY;
            let mut changes = Vec::new();
            self.records.retain(|r| match r {
                Record::Measurement(m) if m.sensor as usize == i => {
                    if m.t - last >= dt - 1e-9 {
                        last = m.t;
                        true
                    } else {
                        changes.push(Change {
                            t: m.t,
                            stream: s.name.clone(),
                            step: "decimation",
                            action: "removed",
                            why: format!("{:.3} s after the last kept", m.t - last),
                        });
                        false
                    }
                }
                _ => true,
            });
            self.report.steps.push(format!(
                "decimation: {} to at least {dt} s apart, {} of {before} removed",
                s.name,
                changes.len()
            ));
            self.report.changes.extend(changes);
        }
        Ok(())
    }
}

pub(super) fn rot_of(deg: [f64; 3], field: &str) -> Result<Matrix3<f64>, PreprocError> {
    if deg.iter().any(|x| !x.is_finite() || x.abs() > 360.0) {
        return Err(bad(field, "three finite angles within 360 deg expected"));
    }
    Ok(Euler::from_deg(deg[0], deg[1], deg[2]).to_dcm())
}

pub(super) fn unit_factor(unit: &str, kind: SensorKind, field: &str) -> Result<f64, PreprocError> {
    let length = match unit {
        "m" => Some(1.0),
        "ft" => Some(0.3048),
        "cm" => Some(0.01),
        "mm" => Some(0.001),
        "km" => Some(1000.0),
        _ => None,
    };
    let speed = match unit {
        "m/s" => Some(1.0),
        "knot" => Some(1852.0 / 3600.0),
        "ft/s" => Some(0.3048),
        "cm/s" => Some(0.01),
        _ => None,
    };
    let angle = match unit {
        "rad" => Some(1.0),
        "deg" => Some(std::f64::consts::PI / 180.0),
        _ => None,
    };
    let f = match kind {
        SensorKind::Depth | SensorKind::Height | SensorKind::Range | SensorKind::Position => length,
        SensorKind::Dvl | SensorKind::Velocity | SensorKind::Nhc | SensorKind::Odometer => speed,
        SensorKind::Heading => angle,
        SensorKind::Zupt | SensorKind::Zaru => None,
    };
    f.ok_or_else(|| {
        bad(
            field,
            format!(
                "unit `{}` does not apply to a {} sensor (lengths: m, ft, cm, mm, km; DVL, velocity, NHC, odometer: m/s, knot, ft/s, cm/s; heading: rad, deg)",
                crate::policy::clip(unit),
                kind.name()
            ),
        )
    })
}

pub(super) fn scale_value(v: &mut MeasValue, f: f64) {
    match v {
        MeasValue::Position {
            h,
            sigma_horizontal_m,
            sigma_height_m,
            ..
        } => {
            // The n-vector has no unit; the height and the sigmas do.
            *h *= f;
            *sigma_horizontal_m *= f;
            if let Some(s) = sigma_height_m {
                *s *= f;
            }
        }
        MeasValue::Depth { depth_m, sigma_m } => {
            *depth_m *= f;
            *sigma_m *= f;
        }
        MeasValue::Height { h_m, sigma_m } => {
            *h_m *= f;
            *sigma_m *= f;
        }
        MeasValue::Range { range_m, sigma_m } => {
            *range_m *= f;
            *sigma_m *= f;
        }
        MeasValue::Dvl { v_b, sigma_mps } => {
            *v_b *= f;
            *sigma_mps *= f;
        }
        MeasValue::Heading {
            heading_rad,
            sigma_rad,
        } => {
            *heading_rad = wrap_pi(*heading_rad * f);
            *sigma_rad *= f;
        }
        MeasValue::Velocity {
            v_n,
            sigma_horizontal_mps,
            sigma_vertical_mps,
        } => {
            *v_n *= f;
            *sigma_horizontal_mps *= f;
            *sigma_vertical_mps *= f;
        }
        MeasValue::Nhc {
            lateral_mps,
            vertical_mps,
            sigma_mps,
        } => {
            *lateral_mps *= f;
            *vertical_mps *= f;
            *sigma_mps *= f;
        }
        MeasValue::Odometer {
            speed_mps,
            sigma_mps,
        } => {
            *speed_mps *= f;
            *sigma_mps *= f;
        }
        MeasValue::Zupt { .. } | MeasValue::Zaru { .. } => {}
    }
}

/// Sum every `n` IMU increments into one (a trailing partial group is summed too); other
/// records keep their place. The records must be in time order.
pub(super) fn decimate_imu(records: Vec<Record>, n: usize) -> Vec<Record> {
    let mut out = Vec::with_capacity(records.len() / n + 16);
    let mut acc: Option<(ImuSample, usize)> = None;
    for r in records {
        match r {
            Record::Imu(s) => {
                let (a, k) = acc.take().map_or((s, 1), |(mut a, k)| {
                    a.inc.dtheta_ib_b =
                        Vec3::from_vector(a.inc.dtheta_ib_b.vector() + s.inc.dtheta_ib_b.vector());
                    a.inc.dv_ib_b =
                        Vec3::from_vector(a.inc.dv_ib_b.vector() + s.inc.dv_ib_b.vector());
                    a.inc.dt += s.inc.dt;
                    a.t = s.t;
                    (a, k + 1)
                });
                if k == n {
                    out.push(Record::Imu(a));
                } else {
                    acc = Some((a, k));
                }
            }
            // A record inside a group comes out before the group's sum, which ends at the
            // group's last sample: time order is kept.
            other => out.push(other),
        }
    }
    if let Some((a, _)) = acc {
        out.push(Record::Imu(a));
    }
    out
}

pub(super) fn scenario_table(text: &str) -> Result<toml::Table, PreprocError> {
    text.parse::<toml::Table>()
        .map_err(|e| bad("the dataset's stored scenario", e.message().to_owned()))
}

pub(super) fn set_scenario_lever_arm(
    text: &str,
    name: &str,
    l: [f64; 3],
    field: &str,
) -> Result<String, PreprocError> {
    let mut t = scenario_table(text)?;
    let sensors = t
        .get_mut("sensor")
        .and_then(|s| s.as_array_mut())
        .ok_or_else(|| bad(field, "the stored scenario has no [[sensor]] list"))?;
    let s = sensors
        .iter_mut()
        .filter_map(|s| s.as_table_mut())
        .find(|s| s.get("name").and_then(|n| n.as_str()) == Some(name))
        .ok_or_else(|| bad(field, format!("the stored scenario has no sensor `{name}`")))?;
    s.insert(
        "lever_arm_b_m".into(),
        toml::Value::Array(l.iter().map(|&x| toml::Value::Float(x)).collect()),
    );
    Ok(toml::to_string(&t).expect("a table serialises"))
}

pub(super) fn set_scenario_imu_rate(text: &str, rate: f64) -> Result<String, PreprocError> {
    let mut t = scenario_table(text)?;
    if let Some(imu) = t.get_mut("imu").and_then(|s| s.as_table_mut()) {
        imu.insert("rate_hz".into(), toml::Value::Float(rate));
    }
    Ok(toml::to_string(&t).expect("a table serialises"))
}
