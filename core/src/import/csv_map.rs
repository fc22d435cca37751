//! Import of CSV files with a column, unit and axis mapping in a TOML file:
//!
//! ```toml
//! [imu]
//! file = "imu.csv"                     # relative to the mapping file
//! time_column = "time"
//! week_column = "week"                 # optional: time = week * 604800 + time (GPS week seconds)
//! kind = "rate"                        # "rate" (per second) or "increment" (per sample)
//! gyro_columns = ["gx", "gy", "gz"]
//! gyro_unit = "deg_per_s"              # rate: rad_per_s, deg_per_s; increment: rad, deg
//! accel_columns = ["ax", "ay", "az"]
//! accel_unit = "g"                     # rate: mps2, g; increment: mps
//! axes = "flu"                         # the sensor axes: frd, flu (z up), rfu, or x,-y,-z
//!
//! [gnss]
//! file = "gnss.csv"
//! time_column = "time"
//! lat_column = "lat"
//! lon_column = "lon"
//! height_column = "h"
//! angle_unit = "deg"                   # deg or rad
//! sigma_horizontal_m = 1.0             # or sigma_horizontal_column = "sn"
//! sigma_vertical_m = 2.0               # or sigma_vertical_column = "su"
//! lever_arm_b_m = [0.0, 0.0, 0.0]      # antenna, forward right down
//! # optional: the receiver's velocity, as a GNSS velocity sensor (`gnss-velocity`)
//! velocity_columns = ["vn", "ve", "vd"]  # in the order of velocity_frame
//! velocity_frame = "ned"               # ned (north, east, down) or enu (east, north, up)
//! velocity_sigma_mps = 0.05            # or velocity_sigma_column = "sv"
//! ```
//!
//! Times are counted from the first IMU row (the GNSS file uses the same origin). Lines that
//! begin with `#` or `%` are comments, before the header or between rows.
//! The rows come out in the KF-GINS layout of [`super::kfgins`] (time, dtheta, dv in
//! forward-right-down; time, lat, lon [deg], h, sigmas, and with velocity columns the NED
//! velocity and its sigma), so alignment and records are shared.

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;
use toml::Spanned;

use super::navego::ImportError;
use crate::policy::clip;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMapping {
    imu: RawImu,
    gnss: RawGnss,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawImu {
    file: String,
    time_column: Spanned<String>,
    week_column: Option<Spanned<String>>,
    kind: Spanned<String>,
    gyro_columns: Spanned<[String; 3]>,
    gyro_unit: Spanned<String>,
    accel_columns: Spanned<[String; 3]>,
    accel_unit: Spanned<String>,
    axes: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGnss {
    file: String,
    time_column: Spanned<String>,
    week_column: Option<Spanned<String>>,
    lat_column: Spanned<String>,
    lon_column: Spanned<String>,
    height_column: Spanned<String>,
    angle_unit: Spanned<String>,
    sigma_horizontal_m: Option<Spanned<f64>>,
    sigma_horizontal_column: Option<Spanned<String>>,
    sigma_vertical_m: Option<Spanned<f64>>,
    sigma_vertical_column: Option<Spanned<String>>,
    lever_arm_b_m: [f64; 3],
    velocity_columns: Option<Spanned<[String; 3]>>,
    velocity_frame: Option<Spanned<String>>,
    velocity_sigma_mps: Option<Spanned<f64>>,
    velocity_sigma_column: Option<Spanned<String>>,
}

/// What an import by mapping produced.
#[derive(Clone, Debug)]
pub struct Mapped {
    /// IMU rows: time, dtheta (3) [rad], dv (3) [m/s], forward-right-down.
    pub imu: Vec<Vec<f64>>,
    /// GNSS rows: time, lat [deg], lon [deg], h [m], sigma n, e, vertical [m]; with velocity
    /// columns also v north, east, down [m/s] and its sigma [m/s]
    /// ([`super::kfgins::VELOCITY_ROW`] values).
    pub gnss: Vec<Vec<f64>>,
    /// Antenna lever arm [m].
    pub lever_arm_b: Vector3<f64>,
    /// The data files read (role, path), for the run manifest.
    pub files: Vec<(String, std::path::PathBuf)>,
    /// The mapping's `imu.axes` as written.
    pub axes: String,
    /// With velocity columns: how the velocity was read, and the key that would read it in
    /// the other frame (for the importer's check of the velocity against the track).
    pub velocity: Option<(String, String)>,
}

struct Ctx<'a> {
    file: &'a str,
    text: &'a str,
}

impl Ctx<'_> {
    fn err<T>(&self, s: &Spanned<T>, key: &str, what: impl Into<String>) -> ImportError {
        let line = self.text[..s.span().start.min(self.text.len())]
            .matches('\n')
            .count()
            + 1;
        ImportError {
            file: format!("{}:{line}", self.file),
            what: format!("`{key}`: {}", what.into()),
        }
    }
}

/// A CSV file's header and rows; errors name the file and line. A cell that is not a finite
/// number is NaN here: only the columns the mapping uses are held to numbers
/// ([`Csv::numbers`]), so a column it does not read may hold text or gaps.
struct Csv {
    file: String,
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
    /// The file line (1-based) of each row (blank lines are skipped).
    lines: Vec<usize>,
    /// The file's text, and each row's byte range in it (for a cell's text in an error).
    text: String,
    spans: Vec<std::ops::Range<usize>>,
}

fn read_csv(path: &std::path::Path) -> Result<Csv, ImportError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ImportError {
        file: file.clone(),
        what: e.to_string(),
    })?;
    // Blank lines skipped (a byte-order mark alone on a line is blank too), and comment lines,
    // beginning with `#` or `%` (a receiver's or RTKLIB's header notes), which no row of
    // numbers does.
    let mut lines = text.lines().enumerate().filter(|(_, l)| {
        let l = l.trim_start_matches('\u{feff}').trim();
        !(l.is_empty() || l.starts_with('#') || l.starts_with('%'))
    });
    let (_, h) = lines.next().ok_or_else(|| ImportError {
        file: file.clone(),
        what: "empty file".into(),
    })?;
    // A byte-order mark (spreadsheets write one) is not part of the first column's name.
    let h = h.strip_prefix('\u{feff}').unwrap_or(h);
    let header: Vec<String> = h.split(',').map(|c| c.trim().to_owned()).collect();
    let mut rows = Vec::new();
    let mut at = Vec::new();
    let mut spans = Vec::new();
    for (i, l) in lines {
        let f: Vec<&str> = l.split(',').collect();
        if f.len() != header.len() {
            return Err(ImportError {
                file: format!("{file}:{}", i + 1),
                what: format!(
                    "{} fields, the header has {} (a truncated line?)",
                    f.len(),
                    header.len()
                ),
            });
        }
        let v: Vec<f64> = f
            .iter()
            .map(|s| {
                s.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .unwrap_or(f64::NAN)
            })
            .collect();
        rows.push(v);
        at.push(i + 1);
        let start = l.as_ptr() as usize - text.as_ptr() as usize;
        spans.push(start..start + l.len());
    }
    Ok(Csv {
        file,
        header,
        rows,
        lines: at,
        text,
        spans,
    })
}

impl Csv {
    /// The text of row `k`'s cell in column `c`.
    fn cell(&self, k: usize, c: usize) -> &str {
        self.text[self.spans[k].clone()]
            .split(',')
            .nth(c)
            .unwrap_or("")
            .trim()
    }

    /// Every row's cells in `columns` are finite numbers; else the first that is not, at its
    /// line.
    fn numbers(&self, columns: &[usize]) -> Result<(), ImportError> {
        for (k, r) in self.rows.iter().enumerate() {
            if let Some(&c) = columns.iter().find(|&&c| r[c].is_nan()) {
                return Err(ImportError {
                    file: format!("{}:{}", self.file, self.lines[k]),
                    what: format!(
                        "column `{}`: `{}` is not a finite number",
                        clip(&self.header[c]),
                        clip(self.cell(k, c))
                    ),
                });
            }
        }
        Ok(())
    }

    /// The index of column `name`, every row holding a number there; an error located at
    /// `at` under `key` when there is none, or when the header has it twice (which of the two
    /// was meant is not known).
    fn column<T>(
        &self,
        ctx: &Ctx<'_>,
        at: &Spanned<T>,
        key: &str,
        name: &str,
    ) -> Result<usize, ImportError> {
        let i = self.column_with_gaps(ctx, at, key, name)?;
        self.numbers(&[i])?;
        Ok(i)
    }

    /// [`Csv::column`] for a column whose cells may be gaps (NaN here).
    fn column_with_gaps<T>(
        &self,
        ctx: &Ctx<'_>,
        at: &Spanned<T>,
        key: &str,
        name: &str,
    ) -> Result<usize, ImportError> {
        let i = self.header.iter().position(|h| h == name).ok_or_else(|| {
            ctx.err(
                at,
                key,
                format!(
                    "{} has no column `{}` (it has: {})",
                    self.file,
                    clip(name),
                    clip(&self.header.join(", "))
                ),
            )
        })?;
        if self.header.iter().filter(|h| *h == name).count() > 1 {
            return Err(ctx.err(
                at,
                key,
                format!("{} has two columns named `{}`", self.file, clip(name)),
            ));
        }
        Ok(i)
    }
    fn col(&self, ctx: &Ctx<'_>, name: &Spanned<String>, key: &str) -> Result<usize, ImportError> {
        self.column(ctx, name, key, name.get_ref())
    }
    /// The indices of a list of columns (an IMU triad).
    fn cols<C: AsRef<[String]>>(
        &self,
        ctx: &Ctx<'_>,
        names: &Spanned<C>,
        key: &str,
    ) -> Result<Vec<usize>, ImportError> {
        names
            .get_ref()
            .as_ref()
            .iter()
            .map(|c| self.column(ctx, names, key, c))
            .collect()
    }
    /// Times relative to `reference` (week, seconds), which is set from the first row when
    /// `None`: GPS week seconds (about 1.3e9 s in all) would otherwise lose the sub-microsecond
    /// resolution that 5 ms sample intervals need.
    fn time(
        &self,
        ctx: &Ctx<'_>,
        t: &Spanned<String>,
        week: &Option<Spanned<String>>,
        key: &str,
        reference: &mut Option<(f64, f64)>,
    ) -> Result<Vec<f64>, ImportError> {
        let tc = self.col(ctx, t, &format!("{key}.time_column"))?;
        let wc = week
            .as_ref()
            .map(|w| self.col(ctx, w, &format!("{key}.week_column")))
            .transpose()?;
        let week_of = |r: &Vec<f64>| wc.map_or(0.0, |w| r[w]);
        let (w0, s0) = *reference.get_or_insert_with(|| {
            self.rows
                .first()
                .map_or((0.0, 0.0), |r| (week_of(r), r[tc]))
        });
        let out: Vec<f64> = self
            .rows
            .iter()
            .map(|r| (week_of(r) - w0) * 604_800.0 + (r[tc] - s0))
            .collect();
        if let Some(k) = out.windows(2).position(|w| w[1] <= w[0]) {
            return Err(ImportError {
                file: format!("{}:{}", self.file, self.lines[k + 1]),
                what: format!(
                    "time {} does not increase (previous {})",
                    out[k + 1],
                    out[k]
                ),
            });
        }
        Ok(out)
    }
}

/// The sensor axes' rotation to forward-right-down ([`super::common::parse_axes`]: a name or a
/// mapping, the same spelling as the other importers' `--axes`).
fn axes(ctx: &Ctx<'_>, a: &Spanned<String>) -> Result<Matrix3<f64>, ImportError> {
    super::common::parse_axes(a.get_ref()).map_err(|e| ctx.err(a, "imu.axes", e))
}

/// The GNSS velocity columns of a mapping: their indices, the frame's turn to NED and the
/// sigma (fixed or a column).
struct VelocitySpec {
    columns: [usize; 3],
    enu: bool,
    sigma: Result<f64, usize>,
}

impl VelocitySpec {
    /// Row `k`'s v north, east, down and sigma; `None` where the receiver gave no velocity
    /// (all three cells empty or `NaN`); what is wrong with them otherwise.
    fn row(&self, csv: &Csv, k: usize) -> Result<Option<[f64; 4]>, String> {
        let (r, header) = (&csv.rows[k], &csv.header);
        let gap = |c: usize| {
            r[c].is_nan() && {
                let t = csv.cell(k, c);
                t.is_empty() || t.eq_ignore_ascii_case("nan")
            }
        };
        if self.columns.iter().all(|&c| gap(c)) {
            return Ok(None);
        }
        let sigma_column = self.sigma.err();
        if let Some(&c) = self
            .columns
            .iter()
            .chain(sigma_column.as_ref())
            .find(|&&c| r[c].is_nan())
        {
            return Err(format!(
                "column `{}`: `{}` is not a finite number (a velocity is three numbers and its sigma, or three empty cells)",
                clip(&header[c]),
                clip(csv.cell(k, c))
            ));
        }
        let [a, b, c] = self.columns.map(|k| r[k]);
        let v = if self.enu { [b, a, -c] } else { [a, b, c] };
        let speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if speed > crate::policy::MAX_SPEED_MPS {
            return Err(format!(
                "velocity columns: a speed of {speed:e} m/s beyond {} m/s",
                crate::policy::MAX_SPEED_MPS
            ));
        }
        let s = self.sigma.unwrap_or_else(|k| r[k]);
        if !velocity_sigma_ok(s) {
            let name = self.sigma.err().map_or("velocity_sigma_mps".into(), |k| {
                format!("column `{}`", clip(&header[k]))
            });
            return Err(format!(
                "{name}: a velocity sigma of {s:e} m/s (must be {MIN_VELOCITY_SIGMA_MPS} .. {MAX_VELOCITY_SIGMA_MPS} m/s)"
            ));
        }
        Ok(Some([v[0], v[1], v[2], s]))
    }
}

use crate::policy::{MAX_VELOCITY_SIGMA_MPS, MIN_VELOCITY_SIGMA_MPS, velocity_sigma_ok};

/// The mapping's velocity keys: all absent, or the columns with their frame and one sigma.
fn velocity_spec(
    ctx: &Ctx<'_>,
    csv: &Csv,
    g: &RawGnss,
    mfile: &str,
) -> Result<Option<VelocitySpec>, ImportError> {
    let Some(cols) = &g.velocity_columns else {
        if g.velocity_frame.is_some()
            || g.velocity_sigma_mps.is_some()
            || g.velocity_sigma_column.is_some()
        {
            return Err(ImportError {
                file: mfile.into(),
                what: "`gnss.velocity_frame` and the velocity sigma go with `gnss.velocity_columns`, which is missing".into(),
            });
        }
        return Ok(None);
    };
    let idx = cols
        .get_ref()
        .iter()
        .map(|c| csv.column_with_gaps(ctx, cols, "gnss.velocity_columns", c))
        .collect::<Result<Vec<_>, _>>()?;
    if idx[0] == idx[1] || idx[1] == idx[2] || idx[0] == idx[2] {
        return Err(ctx.err(
            cols,
            "gnss.velocity_columns",
            "three different columns, one per axis",
        ));
    }
    let enu = match &g.velocity_frame {
        Some(f) if f.get_ref() == "ned" => false,
        Some(f) if f.get_ref() == "enu" => true,
        Some(f) => {
            return Err(ctx.err(
                f,
                "gnss.velocity_frame",
                format!("`{}`: ned or enu", clip(f.get_ref())),
            ));
        }
        None => {
            return Err(ctx.err(
                cols,
                "gnss.velocity_columns",
                "give `gnss.velocity_frame` (ned or enu): the columns' order and the vertical's sign depend on it",
            ));
        }
    };
    let sigma = match (&g.velocity_sigma_mps, &g.velocity_sigma_column) {
        (Some(v), None) if velocity_sigma_ok(*v.get_ref()) => Ok(*v.get_ref()),
        (Some(v), None) => {
            return Err(ctx.err(
                v,
                "gnss.velocity_sigma_mps",
                format!("must be {MIN_VELOCITY_SIGMA_MPS} .. {MAX_VELOCITY_SIGMA_MPS} m/s"),
            ));
        }
        (None, Some(c)) => {
            let k = csv.column_with_gaps(ctx, c, "gnss.velocity_sigma_column", c.get_ref())?;
            if idx.contains(&k) {
                return Err(ctx.err(
                    c,
                    "gnss.velocity_sigma_column",
                    "one of the velocity columns: the sigma needs its own",
                ));
            }
            Err(k)
        }
        _ => {
            return Err(ImportError {
                file: mfile.into(),
                what:
                    "give exactly one of `gnss.velocity_sigma_mps` and `gnss.velocity_sigma_column`"
                        .into(),
            });
        }
    };
    Ok(Some(VelocitySpec {
        columns: [idx[0], idx[1], idx[2]],
        enu,
        sigma,
    }))
}

/// Import by mapping: `mapping_file` names the mapping (for errors and relative paths).
pub fn import(mapping_text: &str, mapping_file: &std::path::Path) -> Result<Mapped, ImportError> {
    let mfile = mapping_file.display().to_string();
    let ctx = Ctx {
        file: &mfile,
        text: mapping_text,
    };
    let raw: RawMapping = toml::from_str(mapping_text).map_err(|e| {
        let line = e
            .span()
            .map(|s| mapping_text[..s.start].matches('\n').count() + 1)
            .unwrap_or(0);
        ImportError {
            file: format!("{mfile}:{line}"),
            what: e.message().to_owned(),
        }
    })?;
    let dir = mapping_file
        .parent()
        .unwrap_or_else(|| std::path::Path::new("."));
    // IMU.
    let i = &raw.imu;
    let csv = read_csv(&dir.join(&i.file))?;
    let mut reference = None;
    let t = csv.time(&ctx, &i.time_column, &i.week_column, "imu", &mut reference)?;
    let rate = match i.kind.get_ref().as_str() {
        "rate" => true,
        "increment" => false,
        other => return Err(ctx.err(&i.kind, "imu.kind", format!("`{other}`: rate or increment"))),
    };
    let deg = std::f64::consts::PI / 180.0;
    let gscale = match (rate, i.gyro_unit.get_ref().as_str()) {
        (true, "rad_per_s") | (false, "rad") => 1.0,
        (true, "deg_per_s") | (false, "deg") => deg,
        (_, other) => {
            let want = if rate {
                "rad_per_s or deg_per_s"
            } else {
                "rad or deg"
            };
            return Err(ctx.err(
                &i.gyro_unit,
                "imu.gyro_unit",
                format!(
                    "`{other}` does not go with kind = {}: {want}",
                    i.kind.get_ref()
                ),
            ));
        }
    };
    let ascale = match (rate, i.accel_unit.get_ref().as_str()) {
        (true, "mps2") | (false, "mps") => 1.0,
        (true, "g") => 9.806_65,
        (_, other) => {
            let want = if rate { "mps2 or g" } else { "mps" };
            return Err(ctx.err(
                &i.accel_unit,
                "imu.accel_unit",
                format!(
                    "`{other}` does not go with kind = {}: {want}",
                    i.kind.get_ref()
                ),
            ));
        }
    };
    let rot = axes(&ctx, &i.axes)?;
    let gc = csv.cols(&ctx, &i.gyro_columns, "imu.gyro_columns")?;
    let ac = csv.cols(&ctx, &i.accel_columns, "imu.accel_columns")?;
    let mut imu = Vec::with_capacity(csv.rows.len());
    for (k, r) in csv.rows.iter().enumerate() {
        let dt = if k == 0 { 0.0 } else { t[k] - t[k - 1] };
        let per = if rate { dt } else { 1.0 };
        let w = rot * Vector3::new(r[gc[0]], r[gc[1]], r[gc[2]]) * (gscale * per);
        let f = rot * Vector3::new(r[ac[0]], r[ac[1]], r[ac[2]]) * (ascale * per);
        imu.push(vec![t[k], w.x, w.y, w.z, f.x, f.y, f.z]);
    }
    // GNSS.
    let g = &raw.gnss;
    let csv = read_csv(&dir.join(&g.file))?;
    let t = csv.time(&ctx, &g.time_column, &g.week_column, "gnss", &mut reference)?;
    let ascale = match g.angle_unit.get_ref().as_str() {
        "deg" => 1.0,
        "rad" => 1.0 / deg,
        other => {
            return Err(ctx.err(
                &g.angle_unit,
                "gnss.angle_unit",
                format!("`{other}`: deg or rad"),
            ));
        }
    };
    let (la, lo, hc) = (
        csv.col(&ctx, &g.lat_column, "gnss.lat_column")?,
        csv.col(&ctx, &g.lon_column, "gnss.lon_column")?,
        csv.col(&ctx, &g.height_column, "gnss.height_column")?,
    );
    let sigma = |fixed: &Option<Spanned<f64>>,
                 column: &Option<Spanned<String>>,
                 key: &str|
     -> Result<Result<f64, usize>, ImportError> {
        match (fixed, column) {
            (Some(v), None) if super::kfgins::fix_sigma_ok(*v.get_ref()) => Ok(Ok(*v.get_ref())),
            (Some(v), None) => Err(ctx.err(
                v,
                &format!("gnss.{key}_m"),
                format!(
                    "must be {} .. {} m",
                    super::kfgins::MIN_FIX_SIGMA_M,
                    super::kfgins::MAX_FIX_SIGMA_M
                ),
            )),
            (None, Some(c)) => Ok(Err(csv.col(&ctx, c, &format!("gnss.{key}_column"))?)),
            _ => Err(ImportError {
                file: mfile.clone(),
                what: format!("give exactly one of `gnss.{key}_m` and `gnss.{key}_column`"),
            }),
        }
    };
    let sh = sigma(
        &g.sigma_horizontal_m,
        &g.sigma_horizontal_column,
        "sigma_horizontal",
    )?;
    let sv = sigma(
        &g.sigma_vertical_m,
        &g.sigma_vertical_column,
        "sigma_vertical",
    )?;
    let velocity = velocity_spec(&ctx, &csv, g, &mfile)?;
    if let (Some(v), Some(cols)) = (&velocity, &g.velocity_columns) {
        for (c, which) in [
            (la, "gnss.lat_column"),
            (lo, "gnss.lon_column"),
            (hc, "gnss.height_column"),
        ] {
            if v.columns.contains(&c) {
                return Err(ctx.err(
                    cols,
                    "gnss.velocity_columns",
                    format!(
                        "column `{}` is also `{which}`: a velocity needs its own columns",
                        clip(&csv.header[c])
                    ),
                ));
            }
        }
    }
    let mut gnss = Vec::with_capacity(csv.rows.len());
    for (k, r) in csv.rows.iter().enumerate() {
        let s = |x: Result<f64, usize>| x.unwrap_or_else(|c| r[c]);
        let (lat, lon) = (r[la] * ascale, r[lo] * ascale);
        let bad = |what: String| ImportError {
            file: format!("{}:{}", csv.file, csv.lines[k]),
            what,
        };
        if lat.abs() > 90.0 {
            return Err(bad(format!("latitude {lat} deg beyond +-90 (angle_unit?)")));
        }
        if lon.abs() > 360.0 {
            return Err(bad(format!(
                "longitude {lon} deg beyond +-360 (angle_unit?)"
            )));
        }
        if !(crate::earth::MIN_HEIGHT..=crate::earth::MAX_HEIGHT).contains(&r[hc]) {
            return Err(bad(format!(
                "column `{}`: height {} m outside [{}, {}] m",
                clip(&csv.header[hc]),
                r[hc],
                crate::earth::MIN_HEIGHT,
                crate::earth::MAX_HEIGHT
            )));
        }
        for (x, c) in [
            (sh, &g.sigma_horizontal_column),
            (sv, &g.sigma_vertical_column),
        ] {
            if let (Err(col), Some(_)) = (x, c)
                && !super::kfgins::fix_sigma_ok(r[col])
            {
                let x = r[col];
                let shown = crate::policy::show_number(x);
                return Err(bad(format!(
                    "column `{}`: a fix sigma of {shown} m (must be {} .. {} m)",
                    clip(&csv.header[col]),
                    super::kfgins::MIN_FIX_SIGMA_M,
                    super::kfgins::MAX_FIX_SIGMA_M
                )));
            }
        }
        let mut row = vec![t[k], lat, lon, r[hc], s(sh), s(sh), s(sv)];
        if let Some(v) = &velocity
            && let Some(x) = v.row(&csv, k).map_err(bad)?
        {
            row.extend(x);
        }
        gnss.push(row);
    }
    if let Some(cols) = &g.velocity_columns
        && !gnss.iter().any(|r| r.len() >= super::kfgins::VELOCITY_ROW)
    {
        return Err(ctx.err(
            cols,
            "gnss.velocity_columns",
            format!("every fix's velocity in {} is empty", csv.file),
        ));
    }
    if !crate::policy::lever_arm_ok(&g.lever_arm_b_m) {
        return Err(ImportError {
            file: mfile.clone(),
            what: format!(
                "`gnss.lever_arm_b_m` {:?} is not finite or longer than {} m",
                g.lever_arm_b_m,
                crate::policy::MAX_LEVER_ARM_M
            ),
        });
    }
    Ok(Mapped {
        imu,
        gnss,
        lever_arm_b: Vector3::from(g.lever_arm_b_m),
        files: vec![
            ("imu".into(), dir.join(&i.file)),
            ("gnss".into(), dir.join(&g.file)),
        ],
        axes: i.axes.get_ref().clone(),
        velocity: velocity.map(|v| {
            let (given, other) = if v.enu { ("enu", "ned") } else { ("ned", "enu") };
            (
                format!("`gnss.velocity_columns` read with `gnss.velocity_frame = \"{given}\"` in {mfile}"),
                format!("`gnss.velocity_frame = \"{other}\"`"),
            )
        }),
    })
}
