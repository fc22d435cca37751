//! `aidnav import`: recorded data into the dataset format.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};

use aidnav_core::dataset::csv::TRUTH_HEADER;
use aidnav_core::dataset::{DatasetHeader, DatasetWriter};
use aidnav_core::import::mat::read_mat;
use aidnav_core::import::navego::{FixPlan, align, read_gnss, read_imu, records};
use aidnav_core::nvector::Position;

#[derive(Debug, clap::Subcommand)]
pub enum Format {
    /// NaveGo MAT v5 files (an IMU struct with t, fb, wb and noise fields; a GNSS struct with
    /// t, lat, lon, h, vel, larm, stdm), e.g. the Canadian planetary rover set.
    Navego(NavegoArgs),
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
}

fn load(p: &Path) -> Result<Vec<(String, aidnav_core::import::mat::MatValue)>> {
    let f = File::open(p).with_context(|| format!("opening {}", p.display()))?;
    read_mat(std::io::BufReader::new(f)).with_context(|| format!("reading {}", p.display()))
}

pub fn run(args: &Args) -> Result<ExitCode> {
    match &args.format {
        Format::Navego(a) => navego(a),
    }
}

fn navego(a: &NavegoArgs) -> Result<ExitCode> {
    let imu = read_imu(&load(&a.imu)?, &a.imu.display().to_string())?;
    let gnss = read_gnss(&load(&a.gnss)?, &a.gnss.display().to_string())?;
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
    let al = align(&imu, &gnss)?;
    let (sensors, recs) = records(&imu, &gnss, &plan);
    let duration = imu.t[imu.t.len() - 1] - imu.t[0];
    let rate = (imu.t.len() - 1) as f64 / duration;
    let d = f64::to_degrees;
    let dph = 180.0 / std::f64::consts::PI * 3600.0;
    let mg = 1.0 / 9.806_65e-3;
    // The scenario the estimator reads: the alignment as the initial state, NaveGo's noise
    // figures as the IMU model, the fixes as the one position sensor.
    let scenario = format!(
        "# Estimator settings for data imported from {imu} and {gnss} by `aidnav import navego`.\n\
# The initial state is the alignment found in the data (level from the accelerometers,\n\
# heading from the GNSS velocity); the IMU model is NaveGo's noise figures.\n\
name = \"navego-import\"\nseed = 1\nduration_s = {duration}\n\n[initial]\nlat_deg = {lat}\nlon_deg = {lon}\nh_m = {h}\nroll_deg = {roll}\npitch_deg = {pitch}\nheading_deg = {heading}\nv_n_mps = [{vn}, {ve}, {vd}]\n\n\
[imu]\nrate_hz = {rate}\ngyro_arw_deg_per_sqrt_h = {arw}\naccel_vrw_mps_per_sqrt_h = {vrw}\ngyro_bias_sigma_deg_per_h = {gb}\ngyro_gm_sigma_deg_per_h = {gd}\ngyro_gm_tau_s = {gt}\naccel_bias_sigma_mg = {ab}\naccel_gm_sigma_mg = {ad}\naccel_gm_tau_s = {at}\n\n\
[[sensor]]\nname = \"gnss\"\nkind = \"position\"\nsigma_m = {sigma}\nheight_sigma_m = {sigma}\nlever_arm_b_m = [{lx}, {ly}, {lz}]\ntiming = {{ rate_hz = {fr} }}\n\n\
[estimator]\ninitial_horizontal_sigma_m = {isig}\ninitial_vertical_sigma_m = {isig}\ninitial_velocity_sigma_mps = 0.1\ninitial_level_sigma_deg = 2.0\ninitial_heading_sigma_deg = 30.0\nperturb_initial = false\noutput_rate_hz = 10.0\n",
        imu = a.imu.display(),
        gnss = a.gnss.display(),
        lat = d(al.llh[0]),
        lon = d(al.llh[1]),
        h = al.llh[2],
        roll = d(al.roll),
        pitch = d(al.pitch),
        heading = d(al.heading),
        vn = al.vel[0],
        ve = al.vel[1],
        vd = al.vel[2],
        arw = a
            .arw_deg_per_sqrt_h
            .unwrap_or(imu.arw * 180.0 / std::f64::consts::PI * 60.0),
        vrw = a.vrw_mps_per_sqrt_h.unwrap_or(imu.vrw * 60.0),
        gb = imu.gb_sta * dph,
        gd = imu.gb_dyn.0 * dph,
        gt = imu.gb_dyn.1,
        ab = imu.ab_sta * mg,
        ad = imu.ab_dyn.0 * mg,
        at = imu.ab_dyn.1,
        lx = gnss.larm.x,
        ly = gnss.larm.y,
        lz = gnss.larm.z,
        fr = a.fix_rate_hz,
        isig = sigma.max(1.0),
    );
    fs::create_dir_all(&a.output).with_context(|| format!("creating {}", a.output.display()))?;
    fs::write(a.output.join("estimator.toml"), &scenario)?;
    let header = DatasetHeader {
        imu_rate_hz: rate,
        sensors,
        scenario_toml: Some(scenario),
    };
    let path = a.output.join("dataset.mcap");
    let mut w = DatasetWriter::new(
        BufWriter::new(
            File::create(&path).with_context(|| format!("creating {}", path.display()))?,
        ),
        &header,
    )?;
    let mut fixes = 0;
    for r in &recs {
        if matches!(r, aidnav_core::dataset::records::Record::Measurement(_)) {
            fixes += 1;
        }
        w.write(r)?;
    }
    w.finish()?.flush()?;
    // The reference track as truth.csv (attitude unknown: NaN).
    let mut t = BufWriter::new(File::create(a.output.join("truth.csv"))?);
    writeln!(t, "{TRUTH_HEADER}")?;
    for (i, &ti) in reference.t.iter().enumerate() {
        let [lat, lon, h] = reference.llh[i];
        let p = Position::from_lat_lon(lat, lon, h)?.ecef();
        let v = reference.vel[i];
        writeln!(
            t,
            "{ti:.6},{:.12},{:.12},{h:.6},{:.6},{:.6},{:.6},NaN,NaN,NaN,{:.4},{:.4},{:.4}",
            d(lat),
            d(lon),
            v[0],
            v[1],
            v[2],
            p.get(0),
            p.get(1),
            p.get(2)
        )?;
    }
    t.flush()?;
    println!(
        "imported {} IMU samples ({:.1} Hz, {:.1} s) and {fixes} fixes ({} Hz, sigma {sigma} m{}); alignment: roll {:.2} deg, pitch {:.2} deg, heading {:.2} deg from the GNSS velocity",
        imu.t.len() - 1,
        rate,
        duration,
        a.fix_rate_hz,
        outage.map_or(String::new(), |(p, l)| format!(
            ", {l} s outages every {p} s"
        )),
        d(al.roll),
        d(al.pitch),
        d(al.heading)
    );
    println!(
        "wrote {}, {} and {}",
        path.display(),
        a.output.join("truth.csv").display(),
        a.output.join("estimator.toml").display()
    );
    Ok(ExitCode::SUCCESS)
}
