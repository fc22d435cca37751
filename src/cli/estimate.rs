//! `aidnav estimate`: dataset -> `filter.csv` + `summary.txt`.

use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use aidnav_core::dataset::records::Record;
use aidnav_core::dataset::{DatasetError, DatasetReader};
use aidnav_core::filter::estimator::{Estimator, Event};
use aidnav_core::filter::output::{header, state_columns, write_row, write_state_row};
use aidnav_core::filter::settings::EstimatorSettings;
use aidnav_core::filter::{Filter, FilterConfig, draw_initial_error, perturb};
use aidnav_core::sim::builtin;
use aidnav_core::sim::scenario::{Scenario, Source};
use aidnav_core::sim::trajectory::TrajectorySimulator;
use aidnav_core::smoother::{ReverseLines, Smoother};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset (MCAP, as written by `aidnav simulate`).
    dataset: PathBuf,
    /// Estimator settings: a scenario file (its [estimator] table and, with [imu], its model)
    /// or a file with only an [estimator] table. Default: the scenario stored in the dataset.
    #[arg(short, long)]
    config: Option<PathBuf>,
    /// Output directory: filter.csv, smoothed.csv and summary.txt.
    #[arg(short, long)]
    output: PathBuf,
    /// Run the filter only (no smoothed.csv).
    #[arg(long)]
    no_smooth: bool,
}

/// Everything an estimation run needs.
pub struct Setup {
    pub scenario: Scenario,
    pub settings: EstimatorSettings,
    pub config_file: String,
}

/// Resolve the model and settings for a dataset whose header holds `stored` (a scenario text).
pub fn setup(stored: Option<&str>, config: Option<&Path>) -> Result<Setup> {
    let config_text = match config {
        Some(p) => Some((
            p.display().to_string(),
            fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )),
        None => None,
    };
    // The model comes from a full scenario: the config file if it is one, else the dataset's.
    let scenario = match &config_text {
        Some((file, text)) if text.contains("[imu]") => super::simulate::load(file)?.scenario,
        _ => {
            let text = stored.context(
                "the dataset stores no scenario, so the sensor and error models must come from a scenario file: pass -c SCENARIO.toml",
            )?;
            Scenario::parse(
                Source {
                    file: "dataset scenario",
                    text,
                },
                &builtin::sensor_spec,
            )
            .context("the scenario stored in the dataset")?
        }
    };
    let base = FilterConfig::matching(&scenario, aidnav_core::filter::settings::DEFAULT_INITIAL);
    let (file, text) = match &config_text {
        Some((f, t)) => (f.clone(), t.clone()),
        None => (
            "dataset scenario".to_owned(),
            stored.unwrap_or_default().to_owned(),
        ),
    };
    let settings = EstimatorSettings::parse(
        Source {
            file: &file,
            text: &text,
        },
        &base,
    )?;
    Ok(Setup {
        scenario,
        settings,
        config_file: file,
    })
}

/// The initial estimate: the scenario's initial state, perturbed by an error drawn from the
/// initial sigmas when `perturb_initial` is set (stream 1000 of the scenario's seed, as in the
/// Monte Carlo runs).
pub fn initial_state(s: &Setup) -> aidnav_core::strapdown::NavState {
    let truth0 = TrajectorySimulator::new(s.scenario.trajectory.clone(), s.scenario.max_substep_s)
        .truth()
        .nav_state();
    if !s.settings.perturb_initial {
        return truth0;
    }
    let [dp, dv, psi] = draw_initial_error(s.scenario.seed, &s.settings.filter.initial);
    perturb(&truth0, &-dp, &-dv, &-psi)
}

pub fn run(args: &Args) -> Result<ExitCode> {
    estimate(
        &args.dataset,
        args.config.as_deref(),
        &args.output,
        !args.no_smooth,
    )?;
    Ok(ExitCode::SUCCESS)
}

/// Estimate `dataset` into `output` (see [`Args`]).
pub fn estimate(dataset: &Path, config: Option<&Path>, output: &Path, smooth: bool) -> Result<()> {
    let args = Args {
        no_smooth: !smooth,
        dataset: dataset.to_path_buf(),
        config: config.map(Path::to_path_buf),
        output: output.to_path_buf(),
    };
    let file =
        File::open(&args.dataset).with_context(|| format!("opening {}", args.dataset.display()))?;
    let mut reader = DatasetReader::new(BufReader::new(file))
        .with_context(|| format!("reading {}", args.dataset.display()))?;
    let s = setup(
        reader.header().scenario_toml.as_deref(),
        args.config.as_deref(),
    )?;
    if !s.settings.from_file {
        eprintln!(
            "aidnav: warning: {} has no [estimator] table; using the default initial uncertainty (2 m, 0.5 m, 0.05 m/s, 0.5 deg, 2 deg)",
            s.config_file
        );
    }
    if reader.header().sensors.len() != s.settings.filter.sensors.len()
        || reader
            .header()
            .sensors
            .iter()
            .zip(&s.settings.filter.sensors)
            .any(|(a, b)| a.name != b.info.name)
    {
        bail!(
            "the scenario's sensors do not match the dataset's ({} in the dataset)",
            reader.header().sensors.len()
        );
    }
    fs::create_dir_all(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let csv_tmp = args.output.join("filter.csv.partial");
    let mut csv = BufWriter::new(
        File::create(&csv_tmp).with_context(|| format!("creating {}", csv_tmp.display()))?,
    );
    let mut filter = Filter::new(initial_state(&s), s.settings.filter.clone());
    let mut smoother = if smooth {
        filter.enable_log();
        Some(Smoother::new(
            filter.layout().n,
            filter.nav().t,
            filter.covariance(),
            Some(&args.output),
        )?)
    } else {
        None
    };
    let mut est = Estimator::new(filter, s.settings.filter.gate_probability.is_some());
    let columns = state_columns(est.filter());
    writeln!(csv, "{}", header(&columns))?;
    // innovations.csv: every measurement's NIS against its gate, and the refused ones.
    let innov_tmp = args.output.join("innovations.csv.partial");
    let mut innov = BufWriter::new(
        File::create(&innov_tmp).with_context(|| format!("creating {}", innov_tmp.display()))?,
    );
    writeln!(innov, "t,sensor,nis,dim,gate,rejected,refused")?;
    let names: Vec<String> = s
        .settings
        .filter
        .sensors
        .iter()
        .map(|m| m.info.name.clone())
        .collect();
    let gate_p = s.settings.filter.gate_probability;
    let gate_of = |dim: usize| {
        gate_p.map_or(f64::NAN, |p| {
            aidnav_core::stats::chi2_quantile(p, dim.max(1))
        })
    };
    let duration = s.scenario.trajectory.duration;
    let bar = if duration > 600.0 {
        let b = ProgressBar::new(1000);
        b.set_style(
            ProgressStyle::with_template("filtering  {bar:40} {percent:>3}% eta {eta}")
                .expect("template"),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let out_dt = 1.0 / s.settings.output_rate_hz;
    let mut next_out = 0.0;
    let mut truncated = None;
    let mut rows = 0u64;
    let write_out = |est: &Estimator,
                     csv: &mut BufWriter<File>,
                     smoother: &mut Option<Smoother>|
     -> Result<()> {
        let mut f = est.filter().clone();
        f.disable_log();
        f.flush_covariance()?;
        write_row(csv, &f, &columns)?;
        if let Some(sm) = smoother {
            sm.output_flushed(&f)?;
        }
        Ok(())
    };
    if est.filter().nav().t >= next_out - 1e-9 {
        write_out(&est, &mut csv, &mut smoother)?;
        rows += 1;
        next_out += out_dt;
    }
    loop {
        let rec = match reader.next_record() {
            None => break,
            Some(Ok(r)) => r,
            Some(Err(e @ DatasetError::Truncated { .. })) => {
                truncated = Some(e.to_string());
                break;
            }
            Some(Err(e)) => {
                return Err(e).with_context(|| format!("reading {}", args.dataset.display()));
            }
        };
        if let Record::Measurement(m) = &rec
            && s.settings
                .ignored
                .get(m.sensor as usize)
                .copied()
                .unwrap_or(false)
        {
            continue;
        }
        let events = est
            .feed(&rec)
            .with_context(|| format!("estimating at t = {} s", rec.t()))?;
        for e in events {
            match e {
                Event::Update { sensor, t, outcome } => writeln!(
                    innov,
                    "{t:.6},{},{:.6},{},{:.6},{},",
                    names[sensor as usize],
                    outcome.nis,
                    outcome.dim,
                    gate_of(outcome.dim),
                    u8::from(outcome.rejected)
                )?,
                Event::Refused { sensor, t, reason } => writeln!(
                    innov,
                    "{t:.6},{},nan,0,nan,0,{}",
                    names[sensor as usize],
                    reason.name()
                )?,
            }
        }
        if let Some(sm) = &mut smoother {
            sm.record(est.filter_mut().take_log())?;
        }
        if matches!(rec, Record::Imu(_)) && est.filter().nav().t >= next_out - 1e-9 {
            write_out(&est, &mut csv, &mut smoother)?;
            rows += 1;
            next_out += out_dt;
            bar.set_position((est.filter().nav().t / duration * 1000.0) as u64);
        }
    }
    bar.finish_and_clear();
    if let Some(t) = &truncated {
        eprintln!(
            "aidnav: warning: {}: {t}; estimated up to the cut",
            args.dataset.display()
        );
    }
    if est.imu_samples == 0 {
        drop(csv);
        drop(innov);
        let _ = fs::remove_file(&csv_tmp);
        let _ = fs::remove_file(&innov_tmp);
        bail!("{} has no IMU data", args.dataset.display());
    }
    csv.flush()?;
    drop(csv);
    fs::rename(&csv_tmp, args.output.join("filter.csv"))?;
    innov.flush()?;
    drop(innov);
    fs::rename(&innov_tmp, args.output.join("innovations.csv"))?;
    let mut smoothed_rows = 0u64;
    if let Some(mut sm) = smoother {
        est.filter_mut().flush_covariance()?;
        sm.record(est.filter_mut().take_log())?;
        let filter = est.filter().clone();
        let bar = if duration > 600.0 {
            let b = ProgressBar::new(rows);
            b.set_style(
                ProgressStyle::with_template("smoothing  {bar:40} {percent:>3}% eta {eta}")
                    .expect("template"),
            );
            b
        } else {
            ProgressBar::hidden()
        };
        let mut lines = ReverseLines::new(Some(&args.output))?;
        let mut line = Vec::new();
        sm.finish(&filter, |p| {
            line.clear();
            write_state_row(&mut line, &p.nav, &p.est, &p.p, &columns)?;
            lines.push(&line)?;
            smoothed_rows += 1;
            bar.inc(1);
            Ok(())
        })?;
        bar.finish_and_clear();
        let tmp = args.output.join("smoothed.csv.partial");
        let mut out = BufWriter::new(
            File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?,
        );
        writeln!(out, "{}", header(&columns))?;
        lines.write_forward(&mut out)?;
        out.flush()?;
        drop(out);
        fs::rename(&tmp, args.output.join("smoothed.csv"))?;
    }
    let mut summary = summary_text(&args.dataset, &s, &est, rows, truncated.as_deref());
    if smoothed_rows > 0 {
        summary.push_str(&format!("smoothed           {smoothed_rows} rows\n"));
    }
    fs::write(args.output.join("summary.txt"), &summary)?;
    print!("{summary}");
    if smoothed_rows > 0 {
        println!(
            "wrote {}, {} and {}",
            args.output.join("filter.csv").display(),
            args.output.join("smoothed.csv").display(),
            args.output.join("summary.txt").display()
        );
    } else {
        println!(
            "wrote {} and {}",
            args.output.join("filter.csv").display(),
            args.output.join("summary.txt").display()
        );
    }
    Ok(())
}

/// The human-readable summary.
pub fn summary_text(
    dataset: &Path,
    s: &Setup,
    est: &Estimator,
    rows: u64,
    truncated: Option<&str>,
) -> String {
    let mut o = String::new();
    let f = est.filter();
    o.push_str(&format!("dataset            {}\n", dataset.display()));
    o.push_str(&format!("settings           {}\n", s.config_file));
    o.push_str(&format!("states             {}\n", f.layout().n));
    o.push_str(&format!(
        "imu samples        {} ({} refused)\n",
        est.imu_samples, est.imu_refused
    ));
    o.push_str(&format!("end time           {:.3} s\n", f.nav().t));
    o.push_str(&format!("rows               {rows}\n"));
    o.push_str(&format!(
        "gating             {}\n",
        match f.config().gate_probability {
            Some(p) => format!("on, chi-square probability {p}"),
            None => "off".into(),
        }
    ));
    o.push_str(&format!("iterations         {}\n", f.config().iterations));
    if let Some(t) = truncated {
        o.push_str(&format!("truncated          {t}\n"));
    }
    o.push_str("sensor             kind      used  refused  NIS/dim  refusals\n");
    for (st, m) in est.stats.iter().zip(&f.config().sensors) {
        let mut reasons: Vec<String> = st
            .refused
            .iter()
            .map(|(r, n)| format!("{}: {n}", r.name()))
            .collect();
        if !st.gate_resets.is_empty() {
            reasons.push(format!(
                "gate reset after {} rejections: {}",
                aidnav_core::filter::estimator::GATE_RESET_AFTER,
                st.gate_resets.len()
            ));
        }
        o.push_str(&format!(
            "{:<18} {:<8} {:>5} {:>8} {:>8.3}  {}\n",
            m.info.name,
            m.info.kind.name(),
            st.used,
            st.refused_total(),
            st.normalized_nis(),
            reasons.join(", ")
        ));
    }
    let sig = f.nav_sigmas();
    o.push_str(&format!(
        "final sigma        north {:.3} m, east {:.3} m, down {:.3} m, heading {:.4} deg\n",
        sig[0],
        sig[1],
        sig[2],
        sig[8].to_degrees()
    ));
    o
}
