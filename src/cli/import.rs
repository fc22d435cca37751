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
use aidnav_core::import::navego::{FixPlan, read_gnss, read_imu, records};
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
    /// A `.nav` reference trajectory to write as truth.csv.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Output directory.
    #[arg(short, long)]
    output: PathBuf,
    /// Antenna lever arm in the body frame, forward right down [m].
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_hyphen_values = true, required = true)]
    lever_arm_b_m: Vec<f64>,
    #[command(flatten)]
    model: ModelFlags,
    #[command(flatten)]
    align: AlignFlags,
}

/// The IMU model the estimator assumes, for formats that do not carry one.
#[derive(Debug, clap::Args)]
pub struct ModelFlags {
    /// Gyro angle random walk [deg/sqrt(h)].
    #[arg(long)]
    arw_deg_per_sqrt_h: f64,
    /// Accelerometer velocity random walk [m/s/sqrt(h)].
    #[arg(long)]
    vrw_mps_per_sqrt_h: f64,
    /// Gyro bias sigma (Gauss-Markov) [deg/h].
    #[arg(long)]
    gyro_bias_sigma_deg_per_h: f64,
    /// Accelerometer bias sigma (Gauss-Markov) [mg].
    #[arg(long)]
    accel_bias_sigma_mg: f64,
    /// Correlation time of both biases [s].
    #[arg(long)]
    bias_corr_time_s: f64,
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
    #[command(flatten)]
    model: ModelFlags,
    #[command(flatten)]
    align: AlignFlags,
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
    /// Rate of the fixes taken from the track [Hz].
    #[arg(long, default_value_t = 1.0)]
    fix_rate_hz: f64,
    /// Sigma of each fix [m] (default: the file's stdm).
    #[arg(long)]
    fix_sigma_m: Option<f64>,
    /// Outages: no fixes in the last --outage-length-s of every --outage-period-s.
    #[arg(long, requires = "outage_length_s")]
    outage_period_s: Option<f64>,
    /// Length of each outage [s].
    #[arg(long, requires = "outage_period_s")]
    outage_length_s: Option<f64>,
    /// Gyro angle random walk the estimator assumes [deg/sqrt(h)] (default: the file's arw).
    #[arg(long)]
    arw_deg_per_sqrt_h: Option<f64>,
    /// Accelerometer velocity random walk the estimator assumes [m/s/sqrt(h)] (default: the
    /// file's vrw).
    #[arg(long)]
    vrw_mps_per_sqrt_h: Option<f64>,
    /// Antenna lever arm in body axes (forward, right, down) [m], replacing the file's `larm`.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    lever_arm_m: Option<Vec<f64>>,
    #[command(flatten)]
    align: AlignFlags,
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

fn navego(a: &NavegoArgs) -> Result<ExitCode> {
    let imu = read_imu(&load(&a.imu)?, &a.imu.display().to_string())?;
    let mut gnss = read_gnss(&load(&a.gnss)?, &a.gnss.display().to_string())?;
    if let Some(l) = &a.lever_arm_m {
        if l.len() != 3 || l.iter().any(|x| !x.is_finite() || x.abs() > 100.0) {
            bail!("--lever-arm-m must be three finite numbers within 100 m (got {l:?})");
        }
        gnss.larm = nalgebra::Vector3::new(l[0], l[1], l[2]);
    }
    let reference = match &a.reference {
        Some(p) => read_gnss(&load(p)?, &p.display().to_string())?,
        None => gnss.clone(),
    };
    if !(a.fix_rate_hz > 0.0 && a.fix_rate_hz <= 1000.0) {
        bail!("--fix-rate-hz must be in (0, 1000]");
    }
    let sigma = a.fix_sigma_m.unwrap_or(gnss.stdm);
    if !(sigma > 0.0 && sigma.is_finite()) {
        bail!("the fix sigma must be positive (got {sigma} m)");
    }
    let outage = match (a.outage_period_s, a.outage_length_s) {
        (Some(p), Some(l)) if p > 0.0 && l > 0.0 && l < p => Some((p, l)),
        (Some(_), Some(_)) => {
            bail!("the outage length must be positive and shorter than its period")
        }
        _ => None,
    };
    for (name, v) in [
        ("--arw-deg-per-sqrt-h", a.arw_deg_per_sqrt_h),
        ("--vrw-mps-per-sqrt-h", a.vrw_mps_per_sqrt_h),
    ] {
        if v.is_some_and(|x| !(x >= 0.0 && x.is_finite())) {
            bail!("{name} must be a non-negative number");
        }
    }
    let plan = FixPlan {
        rate_hz: a.fix_rate_hz,
        sigma_m: sigma,
        outage,
    };
    let (sensors, recs) = records(&imu, &gnss, &plan);
    let dph = DEG_PER_H_PER_RAD_S;
    let mg = MG_PER_MPS2;
    let figures = ImuModelFigures {
        arw_deg_per_sqrt_h: a.arw_deg_per_sqrt_h.unwrap_or(imu.arw.to_degrees() * 60.0),
        vrw_mps_per_sqrt_h: a.vrw_mps_per_sqrt_h.unwrap_or(imu.vrw * 60.0),
        gyro_bias_sigma_deg_per_h: imu.gb_sta * dph,
        gyro_gm: (imu.gb_dyn.0 * dph, imu.gb_dyn.1),
        accel_bias_sigma_mg: imu.ab_sta * mg,
        accel_gm: (imu.ab_dyn.0 * mg, imu.ab_dyn.1),
    };
    let al = align(&recs, &gnss.larm, &a.align.settings(figures.align_base())?)
        .with_context(|| format!("aligning {} and {}", a.imu.display(), a.gnss.display()))?;
    let duration = imu.t[imu.t.len() - 1] - imu.t[0];
    let rate = (imu.t.len() - 1) as f64 / duration;
    let scenario = estimator_toml(
        &format!("{} and {}", a.imu.display(), a.gnss.display()),
        &al,
        duration,
        rate,
        &figures,
        sigma,
        gnss.larm,
        a.fix_rate_hz,
    );
    let fixes = write_import(&a.output, &scenario, rate, sensors, &recs)?;
    let path = a.output.join("dataset.mcap");
    // The reference track as truth.csv (attitude unknown: NaN).
    let mut t = BufWriter::new(File::create(a.output.join("truth.csv.partial"))?);
    writeln!(t, "{TRUTH_HEADER}")?;
    for (i, &ti) in reference.t.iter().enumerate() {
        let [lat, lon, h] = reference.llh[i];
        truth_row(
            &mut t,
            ti,
            [lat.to_degrees(), lon.to_degrees(), h],
            reference.vel[i],
            [f64::NAN; 3],
        )?;
    }
    t.flush()?;
    drop(t);
    let mut run = Run::new("import", &a.output);
    run.input("imu", &a.imu)?;
    run.input("gnss", &a.gnss)?;
    if let Some(r) = &a.reference {
        run.input("reference", r)?;
    }
    run.setting("format", "navego");
    run.setting("fix_rate_hz", a.fix_rate_hz);
    run.setting("fix_sigma_m", sigma);
    commit(&a.output, run, true)?;
    outln!(
        "imported {} IMU samples ({:.1} Hz, {:.1} s) and {fixes} fixes ({} Hz, sigma {sigma} m{}); alignment: {}",
        imu.t.len() - 1,
        rate,
        duration,
        a.fix_rate_hz,
        outage.map_or(String::new(), |(p, l)| format!(
            ", {l} s outages every {p} s"
        )),
        al.describe()
    );
    outln!(
        "wrote {}, {} and {}",
        path.display(),
        a.output.join("truth.csv").display(),
        a.output.join("estimator.toml").display()
    );
    Ok(ExitCode::SUCCESS)
}

const DEG_PER_H_PER_RAD_S: f64 = 180.0 / std::f64::consts::PI * 3600.0;
const MG_PER_MPS2: f64 = 1.0 / 9.806_65e-3;

/// The IMU model the estimator is told, in the scenario file's units.
struct ImuModelFigures {
    arw_deg_per_sqrt_h: f64,
    vrw_mps_per_sqrt_h: f64,
    gyro_bias_sigma_deg_per_h: f64,
    gyro_gm: (f64, f64),
    accel_bias_sigma_mg: f64,
    accel_gm: (f64, f64),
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

/// The estimator scenario for imported data: the alignment as the initial state, the IMU model,
/// the fixes as the one position sensor.
#[allow(clippy::too_many_arguments)]
fn estimator_toml(
    source: &str,
    al: &Alignment,
    duration: f64,
    rate: f64,
    m: &ImuModelFigures,
    sigma: f64,
    larm: nalgebra::Vector3<f64>,
    fix_rate_hz: f64,
) -> String {
    let d = f64::to_degrees;
    let gm = |key: &str, unit: &str, (s, tau): (f64, f64)| {
        if s > 0.0 && tau > 0.0 {
            format!("{key}_gm_sigma_{unit} = {s}\n{key}_gm_tau_s = {tau}\n")
        } else {
            String::new()
        }
    };
    let constant = |key: &str, unit: &str, s: f64| {
        if s > 0.0 {
            format!("{key}_bias_sigma_{unit} = {s}\n")
        } else {
            String::new()
        }
    };
    format!(
        "# Estimator settings for data imported from {source} by `aidnav import`.\n\
# The initial state is the alignment found in the data (level from the accelerometers,\n\
# heading from the GNSS track); edit [estimator] or [imu] to change the assumed models.\n\
name = \"import\"\nseed = 1\nduration_s = {duration}\n\n[initial]\nlat_deg = {lat}\nlon_deg = {lon}\nh_m = {h}\nroll_deg = {roll}\npitch_deg = {pitch}\nheading_deg = {heading}\nv_n_mps = [{vn}, {ve}, {vd}]\n\n\
[imu]\nrate_hz = {rate}\ngyro_arw_deg_per_sqrt_h = {arw}\naccel_vrw_mps_per_sqrt_h = {vrw}\n{gb}{gg}{ab}{ag}\n\
[[sensor]]\nname = \"gnss\"\nkind = \"position\"\nsigma_m = {sigma}\nheight_sigma_m = {sigma}\nlever_arm_b_m = [{lx}, {ly}, {lz}]\ntiming = {{ rate_hz = {fix_rate_hz} }}\n\n\
[estimator]\n# The alignment's epoch and sigmas ({describe}).\nstart_s = {start}\ninitial_horizontal_sigma_m = {hpos}\ninitial_vertical_sigma_m = {vpos}\ninitial_velocity_sigma_mps = {vel}\ninitial_level_sigma_deg = {lsig}\ninitial_heading_sigma_deg = {hsig}\nperturb_initial = false\noutput_rate_hz = 10.0\n",
        lat = d(al.llh[0]),
        lon = d(al.llh[1]),
        h = al.llh[2],
        roll = d(al.roll),
        pitch = d(al.pitch),
        heading = d(al.heading),
        vn = al.vel[0],
        ve = al.vel[1],
        vd = al.vel[2],
        arw = m.arw_deg_per_sqrt_h,
        vrw = m.vrw_mps_per_sqrt_h,
        gb = constant("gyro", "deg_per_h", m.gyro_bias_sigma_deg_per_h),
        gg = gm("gyro", "deg_per_h", m.gyro_gm),
        ab = constant("accel", "mg", m.accel_bias_sigma_mg),
        ag = gm("accel", "mg", m.accel_gm),
        lx = larm.x,
        ly = larm.y,
        lz = larm.z,
        describe = al.describe(),
        start = al.t,
        hpos = al.pos_sigma_m[0].max(al.pos_sigma_m[1]),
        vpos = al.pos_sigma_m[2],
        vel = al.vel_sigma_mps.iter().copied().fold(0.0, f64::max),
        lsig = d(al.level_sigma_rad),
        hsig = d(al.heading_sigma_rad),
    )
}

/// Write dataset.mcap (with the scenario in its header) and estimator.toml as `*.partial`
/// files; returns the fix count. [`commit`] renames them into place with truth.csv.
fn write_import(
    out: &Path,
    scenario: &str,
    rate: f64,
    sensors: Vec<aidnav_core::dataset::records::SensorInfo>,
    recs: &[aidnav_core::dataset::records::Record],
) -> Result<usize> {
    fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    fs::write(out.join("estimator.toml.partial"), scenario)?;
    let header = DatasetHeader {
        imu_rate_hz: rate,
        sensors,
        scenario_toml: Some(scenario.to_owned()),
        preprocessing: Vec::new(),
    };
    let path = out.join("dataset.mcap.partial");
    let mut w = DatasetWriter::new(
        BufWriter::new(
            File::create(&path).with_context(|| format!("creating {}", path.display()))?,
        ),
        &header,
    )?;
    let mut fixes = 0;
    for r in recs {
        if matches!(r, aidnav_core::dataset::records::Record::Measurement(_)) {
            fixes += 1;
        }
        w.write(r)?;
    }
    w.finish()?.flush()?;
    Ok(fixes)
}

/// Rename the `*.partial` outputs of an import into place and write its manifest (an earlier
/// import's files are replaced only now, when every new one is complete).
fn commit(out: &Path, run: Run, truth: bool) -> Result<()> {
    let mut names = vec!["dataset.mcap", "estimator.toml"];
    if truth {
        names.push("truth.csv");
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
    let imu = kfgins::read_imu(&read(&a.imu)?, &a.imu.display().to_string())?;
    let gnss = kfgins::read_gnss(&read(&a.gnss)?, &a.gnss.display().to_string())?;
    let truth = match &a.truth {
        Some(p) => Some(kfgins::read_nav(&read(p)?, &p.display().to_string())?),
        None => None,
    };
    let lever = nalgebra::Vector3::new(a.lever_arm_b_m[0], a.lever_arm_b_m[1], a.lever_arm_b_m[2]);
    let source = format!("{} and {}", a.imu.display(), a.gnss.display());
    let mut run = Run::new("import", &a.output);
    run.input("imu", &a.imu)?;
    run.input("gnss", &a.gnss)?;
    if let Some(t) = &a.truth {
        run.input("truth", t)?;
    }
    run.setting("format", "kf-gins");
    finish_rows(
        run,
        &imu,
        &gnss,
        truth.as_deref(),
        lever,
        &a.model,
        &a.align,
        &a.output,
        &source,
    )
}

fn csv(a: &CsvArgs) -> Result<ExitCode> {
    let text = fs::read_to_string(&a.mapping)
        .with_context(|| format!("reading {}", a.mapping.display()))?;
    let m = aidnav_core::import::csv_map::import(&text, &a.mapping)?;
    let mut run = Run::new("import", &a.output);
    run.input("mapping", &a.mapping)?;
    for (role, p) in &m.files {
        run.input(role, p)?;
    }
    run.setting("format", "csv");
    finish_rows(
        run,
        &m.imu,
        &m.gnss,
        None,
        m.lever_arm_b,
        &a.model,
        &a.align,
        &a.output,
        &a.mapping.display().to_string(),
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
    model: &ModelFlags,
    align_flags: &AlignFlags,
    output: &Path,
    source: &str,
) -> Result<ExitCode> {
    use aidnav_core::import::kfgins;
    for (name, v) in [
        ("--arw-deg-per-sqrt-h", model.arw_deg_per_sqrt_h),
        ("--vrw-mps-per-sqrt-h", model.vrw_mps_per_sqrt_h),
        (
            "--gyro-bias-sigma-deg-per-h",
            model.gyro_bias_sigma_deg_per_h,
        ),
        ("--accel-bias-sigma-mg", model.accel_bias_sigma_mg),
        ("--bias-corr-time-s", model.bias_corr_time_s),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            bail!("{name} must be a non-negative number, got {v}");
        }
    }
    if imu.len() < 2 {
        bail!("{source}: fewer than two IMU samples");
    }
    let (sensors, recs) = kfgins::records(imu, gnss, lever);
    let figures = ImuModelFigures {
        arw_deg_per_sqrt_h: model.arw_deg_per_sqrt_h,
        vrw_mps_per_sqrt_h: model.vrw_mps_per_sqrt_h,
        gyro_bias_sigma_deg_per_h: 0.0,
        gyro_gm: (model.gyro_bias_sigma_deg_per_h, model.bias_corr_time_s),
        accel_bias_sigma_mg: 0.0,
        accel_gm: (model.accel_bias_sigma_mg, model.bias_corr_time_s),
    };
    let al = align(&recs, &lever, &align_flags.settings(figures.align_base())?)
        .with_context(|| format!("aligning {source}"))?;
    let duration = imu[imu.len() - 1][0] - imu[0][0];
    let rate = (imu.len() - 1) as f64 / duration;
    let sigma = gnss.iter().map(|r| r[4].max(r[5])).fold(0.0, f64::max);
    let scenario = estimator_toml(source, &al, duration, rate, &figures, sigma, lever, 1.0);
    let fixes = write_import(output, &scenario, rate, sensors, &recs)?;
    if let Some(rows) = truth {
        let t0 = imu[0][0];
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
        "imported {} IMU samples ({rate:.1} Hz, {duration:.1} s) and {fixes} fixes; alignment: {}",
        imu.len() - 1,
        al.describe()
    );
    outln!("wrote {}", output.join("dataset.mcap").display());
    Ok(ExitCode::SUCCESS)
}
