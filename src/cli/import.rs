//! `aidnav import`: recorded data into the dataset format.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};

use aidnav_core::align::{AlignSettings, Alignment, align};
use aidnav_core::dataset::csv::TRUTH_HEADER;
use aidnav_core::dataset::{DatasetHeader, DatasetWriter};
use aidnav_core::import::mat::read_mat;
use aidnav_core::import::navego::{FixPlan, read_gnss, read_imu, records, shift_times};
use aidnav_core::manifest::Run;
use aidnav_core::nvector::Position;

#[derive(Debug, clap::Subcommand)]
pub enum Format {
    /// NaveGo MAT v5 files (an IMU struct with t, fb, wb and noise fields; a GNSS struct with
    /// t, lat, lon, h, vel, larm, stdm), e.g. the Canadian planetary rover set.
    Navego(NavegoArgs),
    /// KF-GINS / i2Nav text files: an IMU increments file (time, dtheta xyz [rad], dv xyz
    /// [m/s], forward-right-down), a GNSS file (time, lat, lon [deg], h [m], sigmas n e u [m])
    /// and optionally a `.nav` reference (week, time, lat, lon, h, v ned, roll pitch yaw [deg]).
    KfGins(KfGinsArgs),
    /// CSV files with a TOML mapping of columns, units (deg or rad, g or m/s^2, rates or
    /// increments, GPS week seconds) and sensor axes (frd, flu, rfu).
    Csv(CsvArgs),
}

#[derive(Debug, clap::Args)]
pub struct KfGinsArgs {
    /// The IMU increments file.
    #[arg(long)]
    imu: PathBuf,
    /// The GNSS position file.
    #[arg(long)]
    gnss: PathBuf,
    /// A `.nav` reference trajectory to write as truth.csv (`--reference`, as for NaveGo; the
    /// old spelling `--truth` is still taken).
    #[arg(long, alias = "truth")]
    reference: Option<PathBuf>,
    /// Output directory.
    #[arg(short, long)]
    output: PathBuf,
    /// Antenna lever arm in the body frame, forward right down [m].
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true, required = true)]
    lever_arm_b_m: Vec<f64>,
    #[command(flatten)]
    axes: AxesFlag,
    #[command(flatten)]
    common: CommonFlags,
}

/// The IMU's axes in the file (NaveGo and KF-GINS; a CSV mapping names them in `imu.axes`).
#[derive(Debug, clap::Args)]
pub struct AxesFlag {
    /// The IMU's axes in the file: frd (x forward, y right, z down), flu (x forward, y left,
    /// z up), rfu (x right, y forward, z up), or the body's forward,right,down axes as signed
    /// file axes (x,-y,-z is flu). Checked at import against the accelerometers over the first
    /// second: a tilt of 60 deg or more is an error naming what was found.
    #[arg(long, default_value = "frd", allow_hyphen_values = true)]
    axes: String,
}

/// What every importer takes: the IMU error model, the initial state, the land-vehicle
/// constraint, the GNSS clock offset and the alignment.
#[derive(Debug, clap::Args)]
pub struct CommonFlags {
    #[command(flatten)]
    model: ModelFlags,
    #[command(flatten)]
    initial: InitialFlags,
    #[command(flatten)]
    land: LandFlags,
    /// Added to every GNSS time (and to a NaveGo reference track's) to put it on the IMU's
    /// clock [s].
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    gnss_time_offset_s: f64,
    /// Import a GNSS velocity that disagrees with the track of its own fixes (the check
    /// then warns instead of refusing; for fixes much noisier than their stated sigma).
    #[arg(long)]
    no_velocity_check: bool,
    #[command(flatten)]
    align: AlignFlags,
}

/// The IMU error model the estimator assumes, per sensor: white noise, a random-constant bias,
/// a first-order Gauss-Markov bias with its own correlation time, a scale factor. Each flag
/// overrides `--imu-model`, which overrides what the data file itself states (NaveGo's `arw`,
/// `vrw`, `gb_sta`, `ab_sta`, `gb_dyn`, `ab_dyn`, `gb_corr`, `ab_corr`); the white noises must
/// come from one of them, the rest default to 0 (no such state).
#[derive(Debug, clap::Args)]
pub struct ModelFlags {
    /// A TOML file with an `[imu]` table of the keys below, spelt as the flags with `_`
    /// (gyro_arw_deg_per_sqrt_h = 0.2, accel_gm_tau_s = 1000, ...): a scenario's `[imu]` keys;
    /// or an IMU sensor specification (`kind = "imu"` and those keys at the top, as in
    /// config/sensors/), by its file or a ready-made one's name (`tactical-mems-imu`,
    /// `nav-grade-imu`: `aidnav simulate --list`).
    #[arg(long)]
    imu_model: Option<PathBuf>,
    /// Gyro angle random walk [deg/sqrt(h)].
    #[arg(long)]
    gyro_arw_deg_per_sqrt_h: Option<f64>,
    /// Accelerometer velocity random walk [m/s/sqrt(h)].
    #[arg(long)]
    accel_vrw_mps_per_sqrt_h: Option<f64>,
    /// Gyro random-constant bias sigma [deg/h].
    #[arg(long)]
    gyro_bias_sigma_deg_per_h: Option<f64>,
    /// Gyro Gauss-Markov bias sigma [deg/h].
    #[arg(long)]
    gyro_gm_sigma_deg_per_h: Option<f64>,
    /// Gyro Gauss-Markov correlation time [s].
    #[arg(long)]
    gyro_gm_tau_s: Option<f64>,
    /// Gyro scale-factor sigma [ppm].
    #[arg(long)]
    gyro_scale_factor_sigma_ppm: Option<f64>,
    /// Accelerometer random-constant bias sigma [mg].
    #[arg(long)]
    accel_bias_sigma_mg: Option<f64>,
    /// Accelerometer Gauss-Markov bias sigma [mg].
    #[arg(long)]
    accel_gm_sigma_mg: Option<f64>,
    /// Accelerometer Gauss-Markov correlation time [s].
    #[arg(long)]
    accel_gm_tau_s: Option<f64>,
    /// Accelerometer scale-factor sigma [ppm].
    #[arg(long)]
    accel_scale_factor_sigma_ppm: Option<f64>,
}

/// The initial state and its sigmas. The time, position, velocity and attitude come together
/// (one epoch), and the alignment is then not run; the heading alone and each sigma replace
/// the alignment's value at its own epoch. The same values are
/// the `[initial]` table (lat_deg, lon_deg, h_m, roll_deg, pitch_deg, heading_deg, v_n_mps)
/// and `[estimator]` keys (start_s, initial_*_sigma_*) of the estimator.toml that import
/// writes.
#[derive(Debug, clap::Args)]
pub struct InitialFlags {
    /// Epoch of the initial state, on the IMU's clock [s] (with --initial-llh-deg-m,
    /// --initial-v-n-mps and --initial-rph-deg).
    #[arg(long, requires_all = ["initial_llh_deg_m", "initial_v_n_mps", "initial_rph_deg"])]
    initial_t_s: Option<f64>,
    /// Initial latitude, longitude [deg] and height [m] (of the IMU).
    #[arg(long, num_args = 3, value_names = ["LAT", "LON", "H"], allow_hyphen_values = true, requires = "initial_t_s")]
    initial_llh_deg_m: Option<Vec<f64>>,
    /// Initial velocity north, east, down [m/s].
    #[arg(long, num_args = 3, value_names = ["VN", "VE", "VD"], allow_hyphen_values = true, requires = "initial_t_s")]
    initial_v_n_mps: Option<Vec<f64>>,
    /// Initial roll, pitch, heading [deg].
    #[arg(long, num_args = 3, value_names = ["ROLL", "PITCH", "HEADING"], allow_hyphen_values = true, conflicts_with = "initial_heading_deg", requires = "initial_t_s")]
    initial_rph_deg: Option<Vec<f64>>,
    /// Initial heading alone [deg] (roll and pitch from the alignment).
    #[arg(long, allow_hyphen_values = true)]
    initial_heading_deg: Option<f64>,
    /// Initial horizontal position sigma [m].
    #[arg(long)]
    initial_horizontal_sigma_m: Option<f64>,
    /// Initial vertical position sigma [m].
    #[arg(long)]
    initial_vertical_sigma_m: Option<f64>,
    /// Initial velocity sigma [m/s].
    #[arg(long)]
    initial_velocity_sigma_mps: Option<f64>,
    /// Initial roll and pitch sigma [deg].
    #[arg(long)]
    initial_level_sigma_deg: Option<f64>,
    /// Initial heading sigma [deg].
    #[arg(long)]
    initial_heading_sigma_deg: Option<f64>,
}

/// A land vehicle's non-holonomic constraint: no lateral and no vertical velocity of a body
/// point (a wheel axle's middle), as pseudo-measurements at a fixed rate.
#[derive(Debug, clap::Args)]
pub struct LandFlags {
    /// Add the constraint with this sigma [m/s] (sideslip and bounce of the body point).
    #[arg(long)]
    nhc_sigma_mps: Option<f64>,
    /// Rate of the constraint's pseudo-measurements [Hz].
    #[arg(long, default_value_t = 10.0, requires = "nhc_sigma_mps")]
    nhc_rate_hz: f64,
    /// The body point the constraint holds at (forward, right, down from the IMU) [m].
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true, requires = "nhc_sigma_mps")]
    nhc_lever_arm_b_m: Option<Vec<f64>>,
    /// The sigma is widened in turns by this time times |yaw rate x forward speed| (wheel
    /// slip grows with the lateral acceleration) [s].
    #[arg(long, default_value_t = aidnav_core::filter::DEFAULT_SLIP_S, requires = "nhc_sigma_mps")]
    nhc_slip_s: f64,
    /// Estimate the mounting misalignment of the constraint's axes, with this sigma [deg]
    /// (0: not estimated).
    #[arg(long, default_value_t = 0.0, requires = "nhc_sigma_mps")]
    nhc_mounting_sigma_deg: f64,
}

/// How the alignment finds the initial attitude (see `aidnav_core::align`).
#[derive(Debug, clap::Args)]
pub struct AlignFlags {
    /// Shortest rest at the start that counts for levelling and gyrocompassing [s].
    #[arg(long, default_value_t = 2.0)]
    align_min_rest_s: f64,
    /// Largest heading sigma at which gyrocompassing is used [deg].
    #[arg(long, default_value_t = 5.0)]
    align_max_gyrocompass_sigma_deg: f64,
    /// Initial length of the in-motion alignment window, and its growth step [s].
    #[arg(long, default_value_t = 10.0)]
    align_window_s: f64,
    /// Longest in-motion alignment window [s].
    #[arg(long, default_value_t = 120.0)]
    align_max_window_s: f64,
    /// The in-motion window grows until the heading sigma is at most this [deg].
    #[arg(long, default_value_t = 5.0)]
    align_max_heading_sigma_deg: f64,
    /// A land vehicle: its lateral and vertical velocity in its own axes, 1 sigma (sideslip
    /// and climb relative to the body) [m/s]; lets the alignment take the heading from the
    /// course. Without it the heading must come from accelerations and turns.
    #[arg(long)]
    align_nhc_sigma_mps: Option<f64>,
}

impl AlignFlags {
    fn settings(&self, base: AlignSettings) -> Result<AlignSettings> {
        for (name, v) in [
            ("--align-min-rest-s", self.align_min_rest_s),
            (
                "--align-max-gyrocompass-sigma-deg",
                self.align_max_gyrocompass_sigma_deg,
            ),
            ("--align-window-s", self.align_window_s),
            ("--align-max-window-s", self.align_max_window_s),
            (
                "--align-max-heading-sigma-deg",
                self.align_max_heading_sigma_deg,
            ),
            (
                "--align-nhc-sigma-mps",
                self.align_nhc_sigma_mps.unwrap_or(1.0),
            ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("{name} must be a positive number, got {v}");
            }
        }
        if self.align_window_s > self.align_max_window_s {
            bail!("--align-window-s must not exceed --align-max-window-s");
        }
        Ok(AlignSettings {
            min_static_s: self.align_min_rest_s,
            max_gyrocompass_sigma_rad: self.align_max_gyrocompass_sigma_deg.to_radians(),
            window_s: self.align_window_s,
            max_window_s: self.align_max_window_s,
            max_heading_sigma_rad: self.align_max_heading_sigma_deg.to_radians(),
            nhc_sigma_mps: self.align_nhc_sigma_mps,
            ..base
        })
    }
}

#[derive(Debug, clap::Args)]
pub struct CsvArgs {
    /// The mapping file (TOML: columns, units, axes; see `aidnav_core::import::csv_map`).
    #[arg(long)]
    mapping: PathBuf,
    /// Output directory.
    #[arg(short, long)]
    output: PathBuf,
    /// Antenna lever arm in the body frame, forward right down [m], replacing the mapping's.
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true)]
    lever_arm_b_m: Option<Vec<f64>>,
    #[command(flatten)]
    common: CommonFlags,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    format: Format,
}

#[derive(Debug, clap::Args)]
pub struct NavegoArgs {
    /// The IMU MAT file.
    #[arg(long)]
    imu: PathBuf,
    /// The GNSS MAT file whose track gives the position fixes.
    #[arg(long)]
    gnss: PathBuf,
    /// A GNSS MAT file to write as the reference track (truth.csv); default: --gnss.
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Output directory: dataset.mcap, truth.csv (the reference) and estimator.toml.
    #[arg(short, long)]
    output: PathBuf,
    /// Largest rate of the fixes taken from the track [Hz] (after a gap in the track the
    /// period restarts at the first sample).
    #[arg(long, default_value_t = 1.0)]
    fix_rate_hz: f64,
    /// Sigma of each fix [m] (default: the file's stdm).
    #[arg(long)]
    fix_sigma_m: Option<f64>,
    /// Also the track's velocity (`vel`, NED) at each fix, as a GNSS velocity sensor.
    #[arg(long)]
    gnss_velocity: bool,
    /// Sigma of each GNSS velocity [m/s] (default: the file's stdv).
    #[arg(long, requires = "gnss_velocity")]
    velocity_sigma_mps: Option<f64>,
    /// Outages: no fixes in the last --outage-length-s of every --outage-period-s.
    #[arg(long, requires = "outage_length_s")]
    outage_period_s: Option<f64>,
    /// Length of each outage [s].
    #[arg(long, requires = "outage_period_s")]
    outage_length_s: Option<f64>,
    /// Antenna lever arm in body axes (forward, right, down, after --axes) [m], replacing the
    /// file's `larm` (which is in the file's IMU axes and turned with them).
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true)]
    lever_arm_b_m: Option<Vec<f64>>,
    #[command(flatten)]
    axes: AxesFlag,
    #[command(flatten)]
    common: CommonFlags,
}

fn load(p: &Path) -> Result<Vec<(String, aidnav_core::import::mat::MatValue)>> {
    let f = File::open(p).with_context(|| format!("opening {}", p.display()))?;
    read_mat(std::io::BufReader::new(f)).with_context(|| format!("reading {}", p.display()))
}

pub fn run(args: &Args) -> Result<ExitCode> {
    match &args.format {
        Format::Navego(a) => navego(a),
        Format::KfGins(a) => kfgins(a),
        Format::Csv(a) => csv(a),
    }
}

fn lever(v: &[f64], flag: &str) -> Result<nalgebra::Vector3<f64>> {
    if v.len() != 3 || !aidnav_core::policy::lever_arm_ok(&[v[0], v[1], v[2]]) {
        bail!(
            "{flag} must be three finite numbers within {} m (got {v:?})",
            aidnav_core::policy::MAX_LEVER_ARM_M
        );
    }
    Ok(nalgebra::Vector3::new(v[0], v[1], v[2]))
}

fn axes(a: &AxesFlag) -> Result<nalgebra::Matrix3<f64>> {
    aidnav_core::import::common::parse_axes(&a.axes).map_err(|e| anyhow::anyhow!("--axes: {e}"))
}

impl CommonFlags {
    /// Every import setting given, for the run manifest.
    fn record(&self, run: &mut Run) {
        run.setting("gnss_time_offset_s", self.gnss_time_offset_s);
        if self.no_velocity_check {
            run.setting("no_velocity_check", true);
        }
        let m = &self.model;
        if let Some(p) = &m.imu_model {
            run.setting("imu_model", p.display());
        }
        for ((key, _), v) in MODEL_KEYS.iter().zip(m.flags()) {
            if let Some(v) = v {
                run.setting(key, v);
            }
        }
        let l = &self.land;
        if let Some(s) = l.nhc_sigma_mps {
            run.setting("nhc_sigma_mps", s);
            run.setting("nhc_rate_hz", l.nhc_rate_hz);
            run.setting("nhc_slip_s", l.nhc_slip_s);
            run.setting("nhc_mounting_sigma_deg", l.nhc_mounting_sigma_deg);
            if let Some(v) = &l.nhc_lever_arm_b_m {
                run.setting("nhc_lever_arm_b_m", format!("{v:?}"));
            }
        }
        let i = &self.initial;
        for (key, v) in [
            ("initial_llh_deg_m", &i.initial_llh_deg_m),
            ("initial_v_n_mps", &i.initial_v_n_mps),
            ("initial_rph_deg", &i.initial_rph_deg),
        ] {
            if let Some(v) = v {
                run.setting(key, format!("{v:?}"));
            }
        }
        // The one-number flags, written as a list of one like the others.
        for (key, x) in [
            ("initial_t_s", i.initial_t_s),
            ("initial_heading_deg", i.initial_heading_deg),
            ("initial_horizontal_sigma_m", i.initial_horizontal_sigma_m),
            ("initial_vertical_sigma_m", i.initial_vertical_sigma_m),
            ("initial_velocity_sigma_mps", i.initial_velocity_sigma_mps),
            ("initial_level_sigma_deg", i.initial_level_sigma_deg),
            ("initial_heading_sigma_deg", i.initial_heading_sigma_deg),
        ] {
            if let Some(x) = x {
                run.setting(key, format!("{:?}", [x]));
            }
        }
    }
}

fn time_offset(c: &CommonFlags) -> Result<f64> {
    let o = c.gnss_time_offset_s;
    if !(o.is_finite() && o.abs() <= 1.0e7) {
        bail!("--gnss-time-offset-s must be a finite number of seconds within 1e7 (got {o})");
    }
    Ok(o)
}

fn navego(a: &NavegoArgs) -> Result<ExitCode> {
    let mut imu = read_imu(&load(&a.imu)?, &a.imu.display().to_string())?;
    let rot = axes(&a.axes)?;
    for v in imu.fb.iter_mut().chain(imu.wb.iter_mut()) {
        *v = rot * *v;
    }
    let mut gnss = read_gnss(&load(&a.gnss)?, &a.gnss.display().to_string())?;
    // The file's `larm` is in the IMU's axes, as its rates are.
    gnss.larm = rot * gnss.larm;
    if let Some(l) = &a.lever_arm_b_m {
        gnss.larm = lever(l, "--lever-arm-b-m")?;
    }
    let mut reference = match &a.reference {
        Some(p) => read_gnss(&load(p)?, &p.display().to_string())?,
        None => gnss.clone(),
    };
    let offset = time_offset(&a.common)?;
    shift_times(&mut gnss, offset);
    shift_times(&mut reference, offset);
    if !(a.fix_rate_hz > 0.0 && a.fix_rate_hz <= 1000.0) {
        bail!("--fix-rate-hz must be in (0, 1000]");
    }
    let sigma = a.fix_sigma_m.unwrap_or(gnss.stdm);
    if !(sigma > 0.0 && sigma.is_finite() && sigma <= 1.0e7) {
        bail!("--fix-sigma-m (or the file's stdm) must be in (0, 1e7] m (got {sigma:e})");
    }
    let velocity_sigma_mps = if a.gnss_velocity {
        if gnss.vel.is_none() {
            bail!(
                "{}: no field `vel` (the NED velocity): --gnss-velocity needs it",
                a.gnss.display()
            );
        }
        let v = a.velocity_sigma_mps.or(gnss.stdv).ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no field `stdv`; give --velocity-sigma-mps",
                a.gnss.display()
            )
        })?;
        if !aidnav_core::policy::velocity_sigma_ok(v) {
            bail!(
                "--velocity-sigma-mps (or the file's stdv) must be {} .. {} m/s (got {})",
                aidnav_core::policy::MIN_VELOCITY_SIGMA_MPS,
                aidnav_core::policy::MAX_VELOCITY_SIGMA_MPS,
                aidnav_core::policy::show_number(v)
            );
        }
        Some(v)
    } else {
        None
    };
    let outage = match (a.outage_period_s, a.outage_length_s) {
        (Some(p), Some(l)) if p > 0.0 && l > 0.0 && l < p && p.is_finite() => Some((p, l)),
        (Some(_), Some(_)) => {
            bail!("the outage length must be positive and shorter than its period")
        }
        _ => None,
    };
    let plan = FixPlan {
        rate_hz: a.fix_rate_hz,
        sigma_m: sigma,
        outage,
        velocity_sigma_mps,
    };
    let (sensors, recs) = records(&imu, &gnss, &plan);
    let dph = DEG_PER_H_PER_RAD_S;
    let mg = MG_PER_MPS2;
    // What the file states of its IMU (NaveGo's units: rad/sqrt(s), m/s/sqrt(s), rad/s,
    // m/s^2, s).
    let data_model = [
        Some(imu.arw.to_degrees() * 60.0),
        Some(imu.vrw * 60.0),
        Some(imu.gb_sta * dph),
        Some(imu.gb_dyn.0 * dph),
        Some(imu.gb_dyn.1),
        None,
        Some(imu.ab_sta * mg),
        Some(imu.ab_dyn.0 * mg),
        Some(imu.ab_dyn.1),
        None,
    ];
    let mut sensor_toml = format!(
        "[[sensor]]\nname = \"gnss\"\nkind = \"position\"\nsigma_m = {sigma}\nheight_sigma_m = {sigma}\nlever_arm_b_m = [{}, {}, {}]\ntiming = {{ rate_hz = {} }}\n\n",
        gnss.larm.x, gnss.larm.y, gnss.larm.z, a.fix_rate_hz
    );
    if let Some(v) = velocity_sigma_mps {
        sensor_toml.push_str(&velocity_sensor_toml(v, &gnss.larm, a.fix_rate_hz));
    }
    let source = format!("{} and {}", a.imu.display(), a.gnss.display());
    let built = build(
        Imported {
            source: &source,
            axes: ("--axes", &a.axes.axes),
            imu_file: &a.imu.display().to_string(),
            gnss_file: &a.gnss.display().to_string(),
            sensors,
            recs,
            lever: gnss.larm,
            sensor_toml,
            data_model,
            dropped: 0,
            velocity: velocity_sigma_mps.map(|_| {
                (
                    format!("field `vel` of {}, north-east-down", a.gnss.display()),
                    "NaveGo's `vel` is north, east, down; was this file's written east, north, up?"
                        .to_owned(),
                )
            }),
        },
        &a.common,
    )?;
    // One run at a time writes the directory (the lock goes to the run's manifest below).
    let lock = aidnav_core::manifest::lock_dir(&a.output)?;
    write_import(&a.output, &built)?;
    // The reference track as truth.csv (attitude unknown: NaN).
    let mut t = BufWriter::new(File::create(a.output.join("truth.csv.partial"))?);
    writeln!(t, "{TRUTH_HEADER}")?;
    for (i, &ti) in reference.t.iter().enumerate() {
        let [lat, lon, h] = reference.llh[i];
        truth_row(
            &mut t,
            ti,
            [lat.to_degrees(), lon.to_degrees(), h],
            // A track without `vel`: its velocity unknown (NaN), as its attitude is.
            reference.vel.as_ref().map_or([f64::NAN; 3], |v| v[i]),
            [f64::NAN; 3],
        )?;
    }
    t.flush()?;
    drop(t);
    let mut run = Run::with_lock("import", &a.output, lock);
    run.input("imu", &a.imu)?;
    run.input("gnss", &a.gnss)?;
    if let Some(r) = &a.reference {
        run.input("reference", r)?;
    }
    run.setting("format", "navego");
    run.setting("axes", &a.axes.axes);
    run.setting("fix_rate_hz", a.fix_rate_hz);
    run.setting("fix_sigma_m", sigma);
    if let Some((p, l)) = outage {
        run.setting("outage_period_s", p);
        run.setting("outage_length_s", l);
    }
    if let Some(v) = velocity_sigma_mps {
        run.setting("velocity_sigma_mps", v);
    }
    a.common.record(&mut run);
    commit(&a.output, run, true)?;
    outln!(
        "imported {} (fix sigma {sigma} m{}); alignment: {}",
        built.counts,
        outage.map_or(String::new(), |(p, l)| format!(
            ", {l} s outages every {p} s"
        )),
        built.start.describe
    );
    outln!(
        "wrote {}, {} and {}",
        a.output.join("dataset.mcap").display(),
        a.output.join("truth.csv").display(),
        a.output.join("estimator.toml").display()
    );
    Ok(ExitCode::SUCCESS)
}

const DEG_PER_H_PER_RAD_S: f64 = 180.0 / std::f64::consts::PI * 3600.0;
const MG_PER_MPS2: f64 = 1.0 / 9.806_65e-3;

/// The IMU model keys, as in a scenario's `[imu]` table and as the flags (with `-`), with the
/// largest value each accepts (in its unit).
const MODEL_KEYS: [(&str, f64); 10] = [
    ("gyro_arw_deg_per_sqrt_h", 1.0e4),
    ("accel_vrw_mps_per_sqrt_h", 1.0e4),
    ("gyro_bias_sigma_deg_per_h", 1.0e7),
    ("gyro_gm_sigma_deg_per_h", 1.0e7),
    ("gyro_gm_tau_s", 1.0e9),
    ("gyro_scale_factor_sigma_ppm", 1.0e6),
    ("accel_bias_sigma_mg", 1.0e6),
    ("accel_gm_sigma_mg", 1.0e6),
    ("accel_gm_tau_s", 1.0e9),
    ("accel_scale_factor_sigma_ppm", 1.0e6),
];

/// The keys of an IMU sensor specification that are not the estimator's model: what only
/// the simulator uses (the truth's own biases, scale factors and misalignments, dropouts,
/// losses, the rate) and the labels. `--imu-model` with a specification passes them over.
const SPEC_ONLY_KEYS: [&str; 11] = [
    "kind",
    "description",
    "rate_hz",
    "gyro_bias_deg_per_h",
    "gyro_scale_factor_ppm",
    "gyro_misalignment_mrad",
    "accel_bias_mg",
    "accel_scale_factor_ppm",
    "accel_misalignment_mrad",
    "dropouts",
    "loss_rate",
];

/// The IMU model the estimator is told, in the scenario file's units.
#[derive(Clone, Copy, Debug)]
struct ImuModelFigures {
    arw_deg_per_sqrt_h: f64,
    vrw_mps_per_sqrt_h: f64,
    gyro_bias_sigma_deg_per_h: f64,
    gyro_gm: (f64, f64),
    gyro_scale_sigma_ppm: f64,
    accel_bias_sigma_mg: f64,
    accel_gm: (f64, f64),
    accel_scale_sigma_ppm: f64,
}

impl ModelFlags {
    fn flags(&self) -> [Option<f64>; 10] {
        [
            self.gyro_arw_deg_per_sqrt_h,
            self.accel_vrw_mps_per_sqrt_h,
            self.gyro_bias_sigma_deg_per_h,
            self.gyro_gm_sigma_deg_per_h,
            self.gyro_gm_tau_s,
            self.gyro_scale_factor_sigma_ppm,
            self.accel_bias_sigma_mg,
            self.accel_gm_sigma_mg,
            self.accel_gm_tau_s,
            self.accel_scale_factor_sigma_ppm,
        ]
    }

    /// The `[imu]` table of `--imu-model`: known keys, numbers.
    fn file(&self) -> Result<[Option<f64>; 10]> {
        let mut out = [None; 10];
        let Some(p) = &self.imu_model else {
            return Ok(out);
        };
        // A file, else a ready-made specification's name.
        let builtin = (!p.is_file())
            .then(|| p.to_str().and_then(aidnav_core::sim::builtin::sensor_spec))
            .flatten();
        let (shown, text) = match builtin {
            Some((file, text)) => (format!("{} (ready-made {file})", p.display()), text),
            None => (
                p.display().to_string(),
                fs::read_to_string(p).with_context(|| {
                    format!(
                        "reading {} (neither a file nor a ready-made IMU specification)",
                        p.display()
                    )
                })?,
            ),
        };
        let doc: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let line = e.span().map_or(0, |r| {
                text[..r.start.min(text.len())].matches('\n').count() + 1
            });
            anyhow::anyhow!("{shown}:{line}: {}", e.message())
        })?;
        let spec = doc.get("kind").is_some();
        let imu = if spec {
            // A sensor specification: the model's keys at the top, beside what only the
            // simulator uses (the truth's own biases and scale factors, dropouts, the rate).
            match doc.get("kind").and_then(toml::Value::as_str) {
                Some("imu") => {}
                other => bail!(
                    "{shown}: a sensor specification of kind {}, not an IMU",
                    other.map_or("(not a string)".into(), |k| format!("`{k}`"))
                ),
            }
            &doc
        } else {
            for k in doc.keys() {
                if k != "imu" {
                    bail!(
                        "{shown}: unknown table or key `{k}` (expected [imu], or kind = \"imu\" for a sensor specification)"
                    );
                }
            }
            doc.get("imu")
                .and_then(toml::Value::as_table)
                .ok_or_else(|| anyhow::anyhow!("{shown}: no [imu] table"))?
        };
        let prefix = if spec { "" } else { "imu." };
        for (k, v) in imu {
            if spec && SPEC_ONLY_KEYS.contains(&k.as_str()) {
                continue;
            }
            let i = MODEL_KEYS.iter().position(|(n, _)| n == k).ok_or_else(|| {
                anyhow::anyhow!(
                    "{shown}: {prefix}{k} is not an IMU model key (known: {})",
                    MODEL_KEYS.map(|(n, _)| n).join(", ")
                )
            })?;
            out[i] = Some(
                v.as_float()
                    .or_else(|| v.as_integer().map(|x| x as f64))
                    .ok_or_else(|| anyhow::anyhow!("{shown}: {prefix}{k} is not a number"))?,
            );
        }
        Ok(out)
    }

    /// Flags over `--imu-model` over the data file's own figures; white noises required,
    /// every value finite, non-negative and within its unit's range.
    fn resolve(&self, data: [Option<f64>; 10]) -> Result<ImuModelFigures> {
        let (flags, file) = (self.flags(), self.file()?);
        let mut v = [0.0; 10];
        for (i, (key, max)) in MODEL_KEYS.iter().enumerate() {
            let (x, from) = match (flags[i], file[i], data[i]) {
                (Some(x), _, _) => (x, format!("--{}", key.replace('_', "-"))),
                (None, Some(x), _) => (
                    x,
                    format!(
                        "imu.{key} in {}",
                        self.imu_model.as_deref().unwrap_or(Path::new("")).display()
                    ),
                ),
                (None, None, Some(x)) => (x, format!("{key} from the data file")),
                (None, None, None) if i < 2 => bail!(
                    "no {}: give --{} or {key} in the [imu] table of --imu-model",
                    if i == 0 {
                        "gyro angle random walk"
                    } else {
                        "accelerometer velocity random walk"
                    },
                    key.replace('_', "-")
                ),
                _ => (0.0, String::new()),
            };
            // NaveGo states static biases with their sign; the sigma is the magnitude.
            let x = if from.ends_with("data file") {
                x.abs()
            } else {
                x
            };
            if !(x.is_finite() && (0.0..=*max).contains(&x)) {
                bail!("{from} must be a number in [0, {max}] (got {x})");
            }
            v[i] = x;
        }
        for (sigma, tau) in [(3, 4), (7, 8)] {
            if v[sigma] > 0.0 && v[tau] <= 0.0 {
                bail!(
                    "{} is given without a correlation time {}",
                    MODEL_KEYS[sigma].0,
                    MODEL_KEYS[tau].0
                );
            }
            // A bias that decorrelates within a second is sensor noise, not a bias; and a
            // Gauss-Markov process much faster than the IMU interval makes the discrete model
            // meaningless (the estimator then refused the increments it predicted).
            if v[sigma] > 0.0 && v[tau] < 1.0 {
                bail!(
                    "{} = {} s: a Gauss-Markov bias needs a correlation time of at least 1 s",
                    MODEL_KEYS[tau].0,
                    v[tau]
                );
            }
        }
        Ok(ImuModelFigures {
            arw_deg_per_sqrt_h: v[0],
            vrw_mps_per_sqrt_h: v[1],
            gyro_bias_sigma_deg_per_h: v[2],
            gyro_gm: (v[3], v[4]),
            gyro_scale_sigma_ppm: v[5],
            accel_bias_sigma_mg: v[6],
            accel_gm: (v[7], v[8]),
            accel_scale_sigma_ppm: v[9],
        })
    }
}

impl ImuModelFigures {
    /// What the alignment assumes of this IMU: bias sigmas of the constant and the
    /// Gauss-Markov parts combined, noise densities per second.
    fn align_base(&self) -> AlignSettings {
        AlignSettings {
            gyro_bias_sigma_rad_s: self.gyro_bias_sigma_deg_per_h.hypot(self.gyro_gm.0)
                / DEG_PER_H_PER_RAD_S,
            gyro_arw_rad_per_sqrt_s: self.arw_deg_per_sqrt_h.to_radians() / 60.0,
            accel_bias_sigma_mps2: self.accel_bias_sigma_mg.hypot(self.accel_gm.0) / MG_PER_MPS2,
            accel_vrw_mps_per_sqrt_s: self.vrw_mps_per_sqrt_h / 60.0,
            ..AlignSettings::default()
        }
    }
}

/// Where the estimator starts: the alignment's state or the one given, in the estimator
/// file's units (deg, m, m/s).
struct Start {
    t: f64,
    llh: [f64; 3],
    vel: [f64; 3],
    rph: [f64; 3],
    sigmas: [f64; 5],
    describe: String,
}

impl InitialFlags {
    fn full(&self) -> bool {
        self.initial_t_s.is_some()
            && self.initial_llh_deg_m.is_some()
            && self.initial_v_n_mps.is_some()
            && self.initial_rph_deg.is_some()
    }

    /// The start: the alignment's (when it ran) with every given value in its place.
    fn start(&self, al: Option<&Alignment>, span: (f64, f64)) -> Result<Start> {
        let d = f64::to_degrees;
        let d0 = aidnav_core::filter::settings::DEFAULT_INITIAL;
        let mut st = match al {
            Some(al) => Start {
                t: al.t,
                llh: [d(al.llh[0]), d(al.llh[1]), al.llh[2]],
                vel: al.vel,
                rph: [d(al.roll), d(al.pitch), d(al.heading)],
                sigmas: [
                    al.pos_sigma_m[0].max(al.pos_sigma_m[1]),
                    al.pos_sigma_m[2],
                    al.vel_sigma_mps.iter().copied().fold(0.0, f64::max),
                    d(al.level_sigma_rad),
                    d(al.heading_sigma_rad),
                ],
                describe: al.describe(),
            },
            None => Start {
                t: 0.0,
                llh: [0.0; 3],
                vel: [0.0; 3],
                rph: [0.0; 3],
                sigmas: [
                    d0.horizontal_m,
                    d0.vertical_m,
                    d0.velocity_mps,
                    d(d0.level_rad),
                    d(d0.heading_rad),
                ],
                describe: "the initial state given on the command line".into(),
            },
        };
        let mut given = Vec::new();
        if let Some(t) = self.initial_t_s {
            if !(t.is_finite() && t >= span.0 && t < span.1) {
                bail!(
                    "--initial-t-s {t} is outside the IMU's time span [{}, {}) s",
                    span.0,
                    span.1
                );
            }
            st.t = t;
            given.push("time");
        }
        if let Some(v) = &self.initial_llh_deg_m {
            use aidnav_core::earth::{MAX_HEIGHT, MIN_HEIGHT};
            if !(v[0].abs() <= 90.0
                && v[1].abs() <= 360.0
                && (MIN_HEIGHT..=MAX_HEIGHT).contains(&v[2]))
            {
                bail!(
                    "--initial-llh-deg-m: latitude within 90 deg, longitude within 360 deg, height within [{MIN_HEIGHT}, {MAX_HEIGHT}] m (got {v:?})"
                );
            }
            st.llh = [v[0], v[1], v[2]];
            given.push("position");
        }
        if let Some(v) = &self.initial_v_n_mps {
            if !v.iter().all(|x| x.is_finite())
                || v.iter().map(|x| x * x).sum::<f64>().sqrt() > aidnav_core::policy::MAX_SPEED_MPS
            {
                bail!(
                    "--initial-v-n-mps must be finite and below {} m/s (got {v:?})",
                    aidnav_core::policy::MAX_SPEED_MPS
                );
            }
            st.vel = [v[0], v[1], v[2]];
            given.push("velocity");
        }
        if let Some(v) = &self.initial_rph_deg {
            if !(v[0].abs() <= 180.0 && v[1].abs() <= 90.0 && v[2].abs() <= 360.0) {
                bail!(
                    "--initial-rph-deg: roll within 180 deg, pitch within 90 deg, heading within 360 deg (got {v:?})"
                );
            }
            st.rph = [v[0], v[1], v[2]];
            given.push("attitude");
        }
        if let Some(h) = self.initial_heading_deg {
            if h.is_nan() || h.abs() > 360.0 {
                bail!("--initial-heading-deg must be within 360 deg (got {h:e})");
            }
            st.rph[2] = h;
            given.push("heading");
        }
        for (i, (flag, v, max)) in [
            (
                "--initial-horizontal-sigma-m",
                self.initial_horizontal_sigma_m,
                1.0e7,
            ),
            (
                "--initial-vertical-sigma-m",
                self.initial_vertical_sigma_m,
                1.0e7,
            ),
            (
                "--initial-velocity-sigma-mps",
                self.initial_velocity_sigma_mps,
                1.0e4,
            ),
            (
                "--initial-level-sigma-deg",
                self.initial_level_sigma_deg,
                90.0,
            ),
            (
                "--initial-heading-sigma-deg",
                self.initial_heading_sigma_deg,
                180.0,
            ),
        ]
        .into_iter()
        .enumerate()
        {
            if let Some(x) = v {
                if !(x.is_finite() && x > 0.0 && x <= max) {
                    bail!("{flag} must be in (0, {max}] (got {x})");
                }
                st.sigmas[i] = x;
                given.push(&flag[10..]);
            }
        }
        if al.is_some() && !given.is_empty() {
            st.describe = format!("{}; given: {}", st.describe, given.join(", "));
        }
        Ok(st)
    }
}

/// What an importer read, before the shared steps.
struct Imported<'a> {
    source: &'a str,
    /// The axis option and its value, for the level check's hint.
    axes: (&'a str, &'a str),
    imu_file: &'a str,
    gnss_file: &'a str,
    sensors: Vec<aidnav_core::dataset::records::SensorInfo>,
    recs: Vec<aidnav_core::dataset::records::Record>,
    /// The alignment's lever arm (the position sensor's).
    lever: nalgebra::Vector3<f64>,
    /// The `[[sensor]]` tables of the sensors read (the constraint's is added here).
    sensor_toml: String,
    /// What the data file states of its IMU ([`MODEL_KEYS`] order).
    data_model: [Option<f64>; 10],
    /// Fixes the reader left out (before the IMU's first sample).
    dropped: usize,
    /// With a GNSS velocity: how it was read, and what would read it in the other frame (for
    /// the check against the track).
    velocity: Option<(String, String)>,
}

/// The GNSS velocity against the track of its own fixes
/// ([`aidnav_core::import::common::velocity_against_track`] and its
/// [`verdict`](aidnav_core::import::common::VelocityTrack::verdict)): refused, warned of, or
/// passed; `force` (`--no-velocity-check`) warns instead of refusing.
fn check_velocity(imp: &Imported<'_>, force: bool) -> Result<()> {
    use aidnav_core::dataset::records::SensorKind;
    use aidnav_core::import::common::{
        VELOCITY_MISS_WARNED, VelocityVerdict, velocity_against_track,
    };
    let index = |kind| {
        imp.sensors
            .iter()
            .position(|s| s.kind == kind)
            .map(|i| u16::try_from(i).expect("few sensors"))
    };
    let (Some((what, other)), Some(p), Some(v)) = (
        &imp.velocity,
        index(SensorKind::Position),
        index(SensorKind::Velocity),
    ) else {
        return Ok(());
    };
    let Some(c) = velocity_against_track(&imp.recs, p, v) else {
        tracing::info!(
            "{}: the GNSS velocity is not checked against the track (fewer than three stretches of fixes with velocity, no more than {} s apart, that move {} m and 10 sigmas of the position change)",
            imp.gnss_file,
            aidnav_core::import::common::VELOCITY_CHECK_MAX_GAP_S,
            aidnav_core::import::common::VELOCITY_CHECK_MIN_M
        );
        return Ok(());
    };
    tracing::info!(
        "{}: the GNSS velocity against the track over {} stretches: median miss {:.1} %, length ratio {:.3} (in the other frame {:.1} %)",
        imp.gnss_file,
        c.stretches,
        100.0 * c.median_miss,
        c.median_ratio,
        100.0 * c.other_frame_miss
    );
    let refuse = match c.verdict() {
        VelocityVerdict::Agrees => return Ok(()),
        VelocityVerdict::EitherFrame => {
            tracing::warn!(
                "{}: the track cannot tell its GNSS velocity's frame: read either way ({what}, or {other}) it fits (misses {:.0} % and {:.0} %); the track runs along the north-east diagonal",
                imp.gnss_file,
                100.0 * c.median_miss,
                100.0 * c.other_frame_miss
            );
            return Ok(());
        }
        VelocityVerdict::Disagrees { refuse } => refuse,
    };
    let mut found = format!(
        "{}: the GNSS velocity ({what}) disagrees with the track of its own fixes: over {} stretches of the track its integral misses the position change by a median {:.0} % of it, and its length is {} times the track's",
        imp.gnss_file,
        c.stretches,
        100.0 * c.median_miss,
        aidnav_core::policy::show_number((c.median_ratio * 1000.0).round() / 1000.0)
    );
    if c.other_frame_miss <= VELOCITY_MISS_WARNED {
        found.push_str(&format!(
            "; read in the other frame (north and east swapped, the vertical negated) it misses by {:.0} %: {other}",
            100.0 * c.other_frame_miss
        ));
    } else if let Some(unit) = c.unit_hint() {
        found.push_str(&format!("; {unit} where m/s belong?"));
    }
    if !refuse {
        tracing::warn!("{found}");
    } else if force {
        tracing::warn!("{found}; imported as --no-velocity-check asks");
    } else {
        bail!(
            "{found}; refused (a wrong frame, unit or column; --no-velocity-check imports it, for fixes much noisier than their stated sigma)"
        );
    }
    Ok(())
}

/// An import ready to write.
struct Built {
    header: DatasetHeader,
    recs: Vec<aidnav_core::dataset::records::Record>,
    scenario: String,
    start: Start,
    /// The counts, for the summary line.
    counts: String,
}

/// The steps every importer shares: the axes checked against the accelerometers, fixes outside
/// the IMU's span left out (all of them: an error), the constraint added, the IMU model
/// resolved, the alignment (unless the whole initial state is given), estimator.toml.
fn build(mut imp: Imported<'_>, c: &CommonFlags) -> Result<Built> {
    use aidnav_core::dataset::records::{MeasValue, Record, SensorInfo, SensorKind};
    use aidnav_core::import::common::{add_nhc, check_level, outside_imu_span};
    let level = check_level(&imp.recs, imp.imu_file, imp.axes)?;
    if let Some(w) = &level.warning {
        tracing::warn!("{}: {w}", imp.imu_file);
    }
    let (span, inside, outside) = outside_imu_span(&imp.recs);
    let outside = outside + imp.dropped;
    if inside == 0 {
        bail!(
            "{}: none of its {outside} measurements falls within the IMU's time span [{:.3}, {:.3}] s of {} (different clocks? --gnss-time-offset-s)",
            imp.gnss_file,
            span.0,
            span.1,
            imp.imu_file
        );
    }
    if outside > 0 {
        tracing::warn!(
            "{}: {outside} of {} measurements fall outside the IMU's time span [{:.3}, {:.3}] s and are left out",
            imp.gnss_file,
            inside + outside,
            span.0,
            span.1
        );
        imp.recs.retain(|r| match r {
            Record::Measurement(m) => m.t >= span.0 && m.t <= span.1,
            _ => true,
        });
    }
    check_velocity(&imp, c.no_velocity_check)?;
    let l = &c.land;
    let mut extra = String::new();
    let mut nhc_count = 0;
    if let Some(sigma) = l.nhc_sigma_mps {
        if !(sigma.is_finite() && sigma > 0.0 && sigma <= 100.0) {
            bail!("--nhc-sigma-mps must be in (0, 100] (got {sigma})");
        }
        if !(l.nhc_rate_hz > 0.0 && l.nhc_rate_hz <= 1000.0) {
            bail!("--nhc-rate-hz must be in (0, 1000] (got {})", l.nhc_rate_hz);
        }
        if !(l.nhc_slip_s.is_finite() && (0.0..=10.0).contains(&l.nhc_slip_s)) {
            bail!("--nhc-slip-s must be in [0, 10] (got {})", l.nhc_slip_s);
        }
        if !(l.nhc_mounting_sigma_deg.is_finite()
            && (0.0..=45.0).contains(&l.nhc_mounting_sigma_deg))
        {
            bail!(
                "--nhc-mounting-sigma-deg must be in [0, 45] (got {})",
                l.nhc_mounting_sigma_deg
            );
        }
        let arm = match &l.nhc_lever_arm_b_m {
            Some(v) => lever(v, "--nhc-lever-arm-b-m")?,
            None => nalgebra::Vector3::zeros(),
        };
        let index = u16::try_from(imp.sensors.len()).expect("few sensors");
        imp.sensors.push(SensorInfo {
            name: "nhc".into(),
            kind: SensorKind::Nhc,
            lever_arm_b: arm,
            transponder_e: None,
        });
        nhc_count = add_nhc(&mut imp.recs, index, l.nhc_rate_hz, sigma);
        imp.sensor_toml.push_str(&format!(
            "[[sensor]]\nname = \"nhc\"\nkind = \"nhc\"\nsigma_mps = {sigma}\nlever_arm_b_m = [{}, {}, {}]\ntiming = {{ rate_hz = {} }}\n\n",
            arm.x, arm.y, arm.z, l.nhc_rate_hz
        ));
        extra.push_str(&format!(
            "\n[estimator.sensors.nhc]\n# Widened in turns by slip_s * |yaw rate x speed|.\nslip_s = {}\nmounting_sigma_deg = {}\n",
            l.nhc_slip_s, l.nhc_mounting_sigma_deg
        ));
    }
    let model = c.model.resolve(imp.data_model)?;
    // Checked even when the whole start is given and the alignment does not run.
    c.align.settings(model.align_base())?;
    let al = if c.initial.full() {
        None
    } else {
        Some(
            align(
                &imp.recs,
                &imp.lever,
                &c.align.settings(model.align_base())?,
            )
            .with_context(|| format!("aligning {}", imp.source))?,
        )
    };
    let start = c.initial.start(al.as_ref(), span)?;
    let after = imp
        .recs
        .iter()
        .filter(|r| matches!(r, Record::Measurement(m) if m.t > start.t && matches!(m.value, MeasValue::Position { .. })))
        .count();
    if after == 0 {
        bail!(
            "{}: no fix after the start at {:.3} s: the estimate would have no position aiding",
            imp.gnss_file,
            start.t
        );
    }
    let duration = span.1 - span.0;
    let n_imu = imp
        .recs
        .iter()
        .filter(|r| matches!(r, Record::Imu(_)))
        .count();
    let rate = n_imu as f64 / duration;
    let (mut fixes, mut vels, mut t_fix) = (0usize, 0usize, (f64::INFINITY, f64::NEG_INFINITY));
    for r in &imp.recs {
        if let Record::Measurement(m) = r {
            match m.value {
                MeasValue::Position { .. } => {
                    fixes += 1;
                    t_fix = (t_fix.0.min(m.t), t_fix.1.max(m.t));
                }
                MeasValue::Velocity { .. } => vels += 1,
                _ => {}
            }
        }
    }
    let fix_rate = if fixes > 1 {
        format!("{:.2} Hz mean", (fixes - 1) as f64 / (t_fix.1 - t_fix.0))
    } else {
        "one".into()
    };
    let mut counts =
        format!("{n_imu} IMU samples ({rate:.1} Hz, {duration:.1} s), {fixes} fixes ({fix_rate})");
    if vels > 0 {
        counts.push_str(&format!(", {vels} GNSS velocities"));
    }
    if nhc_count > 0 {
        counts.push_str(&format!(", {nhc_count} constraint epochs"));
    }
    let scenario =
        estimator_toml(imp.source, &start, duration, rate, &model, &imp.sensor_toml) + &extra;
    Ok(Built {
        header: DatasetHeader {
            imu_rate_hz: rate,
            sensors: imp.sensors,
            scenario_toml: Some(scenario.clone()),
            preprocessing: Vec::new(),
        },
        recs: imp.recs,
        scenario,
        start,
        counts,
    })
}

/// One truth.csv row: latitude, longitude [deg], height [m]; NED velocity [m/s]; roll, pitch,
/// heading [deg] (NaN when unknown); ECEF [m] computed from the position.
fn truth_row(
    w: &mut impl Write,
    t: f64,
    [lat, lon, h]: [f64; 3],
    v: [f64; 3],
    att: [f64; 3],
) -> Result<()> {
    let p = Position::from_lat_lon(lat.to_radians(), lon.to_radians(), h)?.ecef();
    writeln!(
        w,
        "{t:.6},{lat:.12},{lon:.12},{h:.6},{:.6},{:.6},{:.6},{:.9},{:.9},{:.9},{:.4},{:.4},{:.4}",
        v[0],
        v[1],
        v[2],
        att[0],
        att[1],
        att[2],
        p.get(0),
        p.get(1),
        p.get(2)
    )?;
    Ok(())
}

/// The estimator scenario for imported data: the start, the IMU model, the sensors.
fn estimator_toml(
    source: &str,
    st: &Start,
    duration: f64,
    rate: f64,
    m: &ImuModelFigures,
    sensor_toml: &str,
) -> String {
    // The paths go into a comment: no line breaks or control characters, clipped.
    let source: String = aidnav_core::policy::clip(source)
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    let source = source.as_str();
    let gm = |key: &str, unit: &str, (s, tau): (f64, f64)| {
        if s > 0.0 && tau > 0.0 {
            format!("{key}_gm_sigma_{unit} = {s}\n{key}_gm_tau_s = {tau}\n")
        } else {
            String::new()
        }
    };
    let positive = |key: &str, s: f64| {
        if s > 0.0 {
            format!("{key} = {s}\n")
        } else {
            String::new()
        }
    };
    format!(
        "# Estimator settings for data imported from {source} by `aidnav import`.\n\
# The initial state is the alignment found in the data (level from the accelerometers,\n\
# heading from the GNSS track) or the one given. `aidnav estimate` uses the copy stored in\n\
# the dataset; to change the start or the models, edit this file and pass it with -c.\n\
name = \"import\"\nseed = 1\nduration_s = {duration}\n\n[initial]\nlat_deg = {lat}\nlon_deg = {lon}\nh_m = {h}\nroll_deg = {roll}\npitch_deg = {pitch}\nheading_deg = {heading}\nv_n_mps = [{vn}, {ve}, {vd}]\n\n\
[imu]\nrate_hz = {rate}\ngyro_arw_deg_per_sqrt_h = {arw}\naccel_vrw_mps_per_sqrt_h = {vrw}\n{gb}{gg}{gs}{ab}{ag}{as_}\n\
{sensor_toml}\
[estimator]\n# The start ({describe}).\nstart_s = {start}\ninitial_horizontal_sigma_m = {hpos}\ninitial_vertical_sigma_m = {vpos}\ninitial_velocity_sigma_mps = {vel}\ninitial_level_sigma_deg = {lsig}\ninitial_heading_sigma_deg = {hsig}\nperturb_initial = false\noutput_rate_hz = 10.0\n",
        lat = st.llh[0],
        lon = st.llh[1],
        h = st.llh[2],
        roll = st.rph[0],
        pitch = st.rph[1],
        heading = st.rph[2],
        vn = st.vel[0],
        ve = st.vel[1],
        vd = st.vel[2],
        arw = m.arw_deg_per_sqrt_h,
        vrw = m.vrw_mps_per_sqrt_h,
        gb = positive("gyro_bias_sigma_deg_per_h", m.gyro_bias_sigma_deg_per_h),
        gg = gm("gyro", "deg_per_h", m.gyro_gm),
        gs = positive("gyro_scale_factor_sigma_ppm", m.gyro_scale_sigma_ppm),
        ab = positive("accel_bias_sigma_mg", m.accel_bias_sigma_mg),
        ag = gm("accel", "mg", m.accel_gm),
        as_ = positive("accel_scale_factor_sigma_ppm", m.accel_scale_sigma_ppm),
        describe = st.describe.replace('\n', " "),
        start = st.t,
        hpos = st.sigmas[0],
        vpos = st.sigmas[1],
        vel = st.sigmas[2],
        lsig = st.sigmas[3],
        hsig = st.sigmas[4],
    )
}

/// Write dataset.mcap (with the scenario in its header) and estimator.toml as `*.partial`
/// files. [`commit`] renames them into place with truth.csv.
fn write_import(out: &Path, b: &Built) -> Result<()> {
    fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    fs::write(out.join("estimator.toml.partial"), &b.scenario)?;
    let path = out.join("dataset.mcap.partial");
    let mut w = DatasetWriter::new(
        BufWriter::new(
            File::create(&path).with_context(|| format!("creating {}", path.display()))?,
        ),
        &b.header,
    )?;
    for r in &b.recs {
        w.write(r)?;
    }
    w.finish()?.flush()?;
    Ok(())
}

/// Rename the `*.partial` outputs of an import into place and write its manifest (an earlier
/// import's files are replaced only now, when every new one is complete).
fn commit(out: &Path, run: Run, truth: bool) -> Result<()> {
    let mut names = vec!["dataset.mcap", "estimator.toml"];
    if truth {
        names.push("truth.csv");
    }
    // Every target checked before the first rename: a directory in a target's place fails the
    // import with nothing replaced (not two new files beside an old one).
    for n in &names {
        if out.join(n).is_dir() {
            bail!("{} is a directory: nothing replaced", out.join(n).display());
        }
    }
    for n in &names {
        fs::rename(out.join(format!("{n}.partial")), out.join(n))
            .with_context(|| format!("renaming {}.partial", out.join(n).display()))?;
    }
    let moved = run.finish(&names, &["dataset.mcap", "estimator.toml", "truth.csv"])?;
    super::moved_aside(&moved)
}

fn kfgins(a: &KfGinsArgs) -> Result<ExitCode> {
    use aidnav_core::import::kfgins;
    let read = |p: &Path| fs::read_to_string(p).with_context(|| format!("reading {}", p.display()));
    let mut imu = kfgins::read_imu(&read(&a.imu)?, &a.imu.display().to_string())?;
    let rot = axes(&a.axes)?;
    rotate_rows(&mut imu, &rot);
    let mut gnss = kfgins::read_gnss(&read(&a.gnss)?, &a.gnss.display().to_string())?;
    shift_rows(&mut gnss, time_offset(&a.common)?);
    let truth = match &a.reference {
        Some(p) => Some(kfgins::read_nav(&read(p)?, &p.display().to_string())?),
        None => None,
    };
    let lever = lever(&a.lever_arm_b_m, "--lever-arm-b-m")?;
    let source = format!("{} and {}", a.imu.display(), a.gnss.display());
    let mut run = Run::new("import", &a.output)?;
    run.input("imu", &a.imu)?;
    run.input("gnss", &a.gnss)?;
    if let Some(t) = &a.reference {
        run.input("truth", t)?;
    }
    run.setting("format", "kf-gins");
    run.setting("axes", &a.axes.axes);
    a.common.record(&mut run);
    finish_rows(
        run,
        &imu,
        &gnss,
        truth.as_deref(),
        lever,
        &a.common,
        &a.output,
        (
            &source,
            &a.imu.display().to_string(),
            &a.gnss.display().to_string(),
        ),
        ("--axes", &a.axes.axes),
        None,
    )
}

/// Turn the increments (columns 1-3 and 4-6) of KF-GINS-layout rows into body axes.
fn rotate_rows(rows: &mut [Vec<f64>], rot: &nalgebra::Matrix3<f64>) {
    for r in rows {
        for c in [1, 4] {
            let v = rot * nalgebra::Vector3::new(r[c], r[c + 1], r[c + 2]);
            r[c..c + 3].copy_from_slice(v.as_slice());
        }
    }
}

/// Add the GNSS clock offset to the time column of GNSS rows.
fn shift_rows(rows: &mut [Vec<f64>], offset: f64) {
    for r in rows {
        r[0] += offset;
    }
}

fn csv(a: &CsvArgs) -> Result<ExitCode> {
    let text = fs::read_to_string(&a.mapping)
        .with_context(|| format!("reading {}", a.mapping.display()))?;
    let mut m = aidnav_core::import::csv_map::import(&text, &a.mapping)?;
    shift_rows(&mut m.gnss, time_offset(&a.common)?);
    let lever = match &a.lever_arm_b_m {
        Some(v) => lever(v, "--lever-arm-b-m")?,
        None => m.lever_arm_b,
    };
    let mut run = Run::new("import", &a.output)?;
    run.input("mapping", &a.mapping)?;
    for (role, p) in &m.files {
        run.input(role, p)?;
    }
    run.setting("format", "csv");
    a.common.record(&mut run);
    let imu_file = m
        .files
        .iter()
        .find(|(r, _)| r == "imu")
        .map_or(a.mapping.display().to_string(), |(_, p)| {
            p.display().to_string()
        });
    let gnss_file = m
        .files
        .iter()
        .find(|(r, _)| r == "gnss")
        .map_or(a.mapping.display().to_string(), |(_, p)| {
            p.display().to_string()
        });
    finish_rows(
        run,
        &m.imu,
        &m.gnss,
        None,
        lever,
        &a.common,
        &a.output,
        (&a.mapping.display().to_string(), &imu_file, &gnss_file),
        ("the mapping's imu.axes", &m.axes),
        m.velocity,
    )
}

/// The `[[sensor]]` table of the GNSS velocity an importer adds: NED at the antenna, sigma
/// `v` [m/s] on each axis.
fn velocity_sensor_toml(v: f64, lever: &nalgebra::Vector3<f64>, rate_hz: f64) -> String {
    format!(
        "[[sensor]]\nname = \"gnss-velocity\"\nkind = \"velocity\"\nsigma_mps = {v}\nvertical_sigma_mps = {v}\nlever_arm_b_m = [{}, {}, {}]\ntiming = {{ rate_hz = {rate_hz:?} }}\n\n",
        lever.x, lever.y, lever.z
    )
}

/// IMU and GNSS rows in the KF-GINS layout to a dataset, estimator.toml and truth.csv.
#[allow(clippy::too_many_arguments)]
fn finish_rows(
    run: Run,
    imu: &[Vec<f64>],
    gnss: &[Vec<f64>],
    truth: Option<&[Vec<f64>]>,
    lever: nalgebra::Vector3<f64>,
    common: &CommonFlags,
    output: &Path,
    (source, imu_file, gnss_file): (&str, &str, &str),
    axes: (&str, &str),
    velocity: Option<(String, String)>,
) -> Result<ExitCode> {
    use aidnav_core::import::kfgins;
    if imu.len() < 2 {
        bail!("{imu_file}: fewer than two IMU samples");
    }
    let t0 = imu[0][0];
    let (sensors, recs) = kfgins::records(imu, gnss, lever);
    let sigma = gnss.iter().map(|r| r[4].max(r[5])).fold(0.0, f64::max);
    let mut sensor_toml = format!(
        "[[sensor]]\nname = \"gnss\"\nkind = \"position\"\nsigma_m = {sigma}\nheight_sigma_m = {sigma}\nlever_arm_b_m = [{}, {}, {}]\ntiming = {{ rate_hz = 1.0 }}\n\n",
        lever.x, lever.y, lever.z
    );
    // The nominal sigma of the velocity sensor (each measurement carries its own).
    let velocity_sigma = gnss
        .iter()
        .filter(|r| r.len() >= kfgins::VELOCITY_ROW)
        .map(|r| r[10])
        .reduce(f64::max);
    if let Some(v) = velocity_sigma {
        sensor_toml.push_str(&velocity_sensor_toml(v, &lever, 1.0));
    }
    let built = build(
        Imported {
            source,
            axes,
            imu_file,
            gnss_file,
            sensors,
            recs,
            lever,
            sensor_toml,
            data_model: [None; 10],
            // Measurements, not rows: a row with velocity is two.
            dropped: gnss
                .iter()
                .filter(|r| r[0] < t0)
                .map(|r| 1 + usize::from(r.len() >= kfgins::VELOCITY_ROW))
                .sum(),
            velocity,
        },
        common,
    )?;
    write_import(output, &built)?;
    if let Some(rows) = truth {
        let mut t = BufWriter::new(File::create(output.join("truth.csv.partial"))?);
        writeln!(t, "{TRUTH_HEADER}")?;
        for r in rows.iter().filter(|r| r[1] >= t0) {
            truth_row(
                &mut t,
                r[1] - t0,
                [r[2], r[3], r[4]],
                [r[5], r[6], r[7]],
                [r[8], r[9], r[10]],
            )?;
        }
        t.flush()?;
    }
    commit(output, run, truth.is_some())?;
    outln!(
        "imported {}; alignment: {}",
        built.counts,
        built.start.describe
    );
    outln!("wrote {}", output.join("dataset.mcap").display());
    Ok(ExitCode::SUCCESS)
}
