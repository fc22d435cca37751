//! Offline runs as the CLI and the services share them: loading a scenario, resolving the
//! estimator settings of a dataset, the initial estimate, and the forward filter + smoother
//! over a record stream into the CSV outputs.

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::dataset::DatasetError;
use crate::dataset::records::Record;
use crate::filter::estimator::{
    Estimator, EstimatorOptions, Event, Final, MeasurementVerdict, Verdict,
};
use crate::filter::output::{header, state_columns, write_state_row};
use crate::filter::settings::EstimatorSettings;
use crate::filter::{Filter, FilterConfig, FilterError, with_error};
use crate::montecarlo::harness::draw_initial_error;
use crate::sim::builtin;
use crate::sim::scenario::{Scenario, ScenarioError, Source};
use crate::sim::trajectory::TrajectorySimulator;
use crate::smoother::{ReverseLines, Smoother, SmootherError};

/// Why an offline run could not be done. Each names the file or the time it concerns; the
/// cause's text is part of the message (not also a `source`, so that a chain printed whole says
/// it once).
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    /// A file could not be read.
    #[error("reading {}: {error}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        error: io::Error,
    },
    /// An output could not be created or written.
    #[error("writing {}: {error}", path.display())]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// What failed.
        error: io::Error,
    },
    /// Neither a file nor a ready-made scenario of that name.
    #[error(
        "no scenario file `{0}`, and no ready-made scenario of that name (see `aidnav simulate --list`)"
    )]
    NoScenario(String),
    /// A scenario or settings file is invalid (the error names file, line and key).
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The dataset stores no scenario and no scenario file was given.
    #[error(
        "the dataset stores no scenario, so the sensor and error models must come from a scenario file: pass -c SCENARIO.toml"
    )]
    NoStoredScenario,
    /// The scenario stored in the dataset is invalid.
    #[error("the scenario stored in the dataset: {0}")]
    StoredScenario(ScenarioError),
    /// The settings' sensors are not the dataset's.
    #[error("the scenario's sensors do not match the dataset's ({0} in the dataset)")]
    SensorMismatch(usize),
    /// The dataset could not be read.
    #[error("reading {name}: {error}")]
    Dataset {
        /// The dataset's name.
        name: String,
        /// What failed.
        error: DatasetError,
    },
    /// The filter broke down on a record.
    #[error("estimating at t = {t} s: {error}")]
    Filter {
        /// The record's time [s].
        t: f64,
        /// What failed.
        error: FilterError,
    },
    /// The filter broke down at the end of the records.
    #[error("estimating at the end: {0}")]
    FilterEnd(FilterError),
    /// Nothing to estimate from.
    #[error("{0} has no IMU data after the estimator's start")]
    NoImu(String),
    /// The smoother failed.
    #[error(transparent)]
    Smoother(#[from] SmootherError),
}

/// The result of an offline step.
pub type Result<T, E = OfflineError> = std::result::Result<T, E>;

fn read(path: &Path) -> Result<String> {
    fs::read_to_string(path).map_err(|error| OfflineError::Read {
        path: path.to_path_buf(),
        error,
    })
}

/// A scenario loaded from a file or a ready-made name, with its text.
#[derive(Clone, Debug)]
pub struct Loaded {
    /// The parsed scenario.
    pub scenario: Scenario,
    /// Its TOML text (stored in datasets).
    pub text: String,
    /// Where it came from (the file, or the ready-made scenario's name), for errors.
    pub file: String,
}

/// Load a scenario: a path to a TOML file, or a ready-made name. Sensor specifications are
/// looked up beside the file (`../sensors/NAME.toml`, then `NAME.toml` in the same folder),
/// then among the ready-made ones. A directory named like a ready-made scenario (the output
/// directory of `aidnav simulate car-gnss -o car-gnss`, run again) is not taken for a file.
pub fn load(arg: &str) -> Result<Loaded> {
    let path = Path::new(arg);
    if path.exists() && !(path.is_dir() && builtin::scenario(arg).is_some()) {
        let text = read(path)?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let resolve = |name: &str| -> Option<(String, String)> {
            for candidate in [
                dir.join("../sensors").join(format!("{name}.toml")),
                dir.join(format!("{name}.toml")),
            ] {
                if let Ok(t) = fs::read_to_string(&candidate) {
                    return Some((candidate.display().to_string(), t));
                }
            }
            builtin::sensor_spec(name)
        };
        let file = path.display().to_string();
        let scenario = Scenario::parse(Source::new(&file, &text), &resolve)?;
        return Ok(Loaded {
            scenario,
            text,
            file,
        });
    }
    match builtin::scenario(arg) {
        Some((file, text)) => {
            let scenario = Scenario::parse(Source::new(&file, text), &builtin::sensor_spec)?;
            Ok(Loaded {
                scenario,
                text: text.to_owned(),
                file,
            })
        }
        None => Err(OfflineError::NoScenario(arg.to_owned())),
    }
}

/// Everything an estimation run needs.
#[derive(Clone, Debug)]
pub struct Setup {
    /// The scenario that supplies the sensor and error models.
    pub scenario: Scenario,
    /// The estimator settings.
    pub settings: EstimatorSettings,
    /// Where the settings came from.
    pub config_file: String,
}

/// Resolve the model and settings for a dataset whose header holds `stored` (where it is
/// from, for errors, and its scenario text).
pub fn setup(stored: Option<(&str, &str)>, config: Option<&Path>) -> Result<Setup> {
    let config_text = match config {
        Some(p) => Some((p.display().to_string(), read(p)?)),
        None => None,
    };
    // The model comes from a full scenario: the config file if it is one, else the dataset's.
    let scenario = match &config_text {
        Some((file, text)) if text.contains("[imu]") => load(file)?.scenario,
        _ => {
            let (name, text) = stored.ok_or(OfflineError::NoStoredScenario)?;
            Scenario::parse(Source::new(name, text), &builtin::sensor_spec)
                .map_err(OfflineError::StoredScenario)?
        }
    };
    let (file, text) = match &config_text {
        Some((f, t)) => (f.clone(), t.clone()),
        None => {
            let (name, text) = stored.unwrap_or_default();
            (name.to_owned(), text.to_owned())
        }
    };
    let settings = settings_of(&scenario, &file, &text)?;
    Ok(Setup {
        scenario,
        settings,
        config_file: file,
    })
}

/// The setup of a loaded scenario file (`aidnav simulate`, `aidnav live`): its own models,
/// with the sensor specifications found beside it, and its `[estimator]` settings.
pub fn setup_loaded(loaded: &Loaded) -> Result<Setup> {
    let settings = settings_of(&loaded.scenario, &loaded.file, &loaded.text)?;
    Ok(Setup {
        scenario: loaded.scenario.clone(),
        settings,
        config_file: loaded.file.clone(),
    })
}

/// The estimator settings in `text` (from `file`) for `scenario`'s models, `[estimator.rest]`
/// resolved against its sensors.
fn settings_of(scenario: &Scenario, file: &str, text: &str) -> Result<EstimatorSettings> {
    let base = FilterConfig::matching(scenario, crate::filter::settings::DEFAULT_INITIAL);
    let mut settings = EstimatorSettings::parse(Source::new(file, text), &base)?;
    settings.resolve_rest(scenario)?;
    Ok(settings)
}

/// The initial estimate: the scenario's initial state, perturbed by an error drawn from the
/// initial sigmas when `perturb_initial` is set (stream 1000 of the scenario's seed, as in the
/// Monte Carlo runs).
pub fn initial_state(s: &Setup) -> crate::strapdown::NavState {
    let mut truth0 =
        TrajectorySimulator::new(s.scenario.trajectory.clone(), s.scenario.max_substep_s)
            .truth()
            .nav_state();
    if let Some(t) = s.settings.start_s {
        truth0.t = t;
    }
    if !s.settings.perturb_initial {
        return truth0;
    }
    let err = draw_initial_error(s.scenario.seed, &s.settings.filter.initial);
    with_error(&truth0, &err)
}

/// Where an offline estimation reads its records from and reports its progress to.
#[allow(missing_debug_implementations)]
pub struct Input<'a> {
    /// The dataset's name for messages and the summary.
    pub name: String,
    /// The sensors the dataset holds (checked against the settings).
    pub sensors: &'a [crate::dataset::records::SensorInfo],
    /// The next record; `None` at the end.
    pub next: &'a mut dyn FnMut() -> Option<Result<Record, DatasetError>>,
    /// Called with the stage ("filtering", "smoothing") and the fraction done.
    pub progress: &'a mut dyn FnMut(&str, f64),
    /// Called with each warning, when it arises (the library prints nothing: a command-line
    /// caller prints it, a service logs it).
    pub warn: &'a mut dyn FnMut(String),
}

/// What [`estimate`] wrote and found.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// The summary text (also in `summary.txt`).
    pub summary: String,
    /// Rows of `filter.csv`.
    pub rows: u64,
    /// Rows of `smoothed.csv` (0 without smoothing).
    pub smoothed_rows: u64,
    /// The filter's sensors, names and kinds (the data's and any the settings added, as the
    /// `[estimator.rest]` detector's ZARU), for the run manifest ([`record_sensor_kinds`]).
    pub sensors: Vec<(String, crate::dataset::records::SensorKind)>,
}

/// Record each sensor's kind in a run's settings as `sensor.NAME = KIND`: the report reads
/// what each sensor is from the manifest of the run it reports.
pub fn record_sensor_kinds(
    run: &mut crate::manifest::Run,
    sensors: &[(String, crate::dataset::records::SensorKind)],
) {
    for (name, kind) in sensors {
        run.setting(&format!("{SENSOR_KIND_PREFIX}{name}"), kind.name());
    }
}

/// The settings key prefix of [`record_sensor_kinds`].
pub const SENSOR_KIND_PREFIX: &str = "sensor.";

/// The names and kinds of `sensors`.
pub fn sensor_kinds_of<'a>(
    sensors: impl IntoIterator<Item = &'a crate::dataset::records::SensorInfo>,
) -> Vec<(String, crate::dataset::records::SensorKind)> {
    sensors
        .into_iter()
        .map(|s| (s.name.clone(), s.kind))
        .collect()
}

impl Setup {
    /// The filter's sensors by these settings, names and kinds (with any the settings add).
    pub fn sensor_kinds(&self) -> Vec<(String, crate::dataset::records::SensorKind)> {
        sensor_kinds_of(self.settings.filter.sensors.iter().map(|m| &m.info))
    }
}

/// The forward filter (and, with `smooth`, the RTS smoother) over a record stream, into
/// `output`: `filter.csv`, `innovations.csv`, `smoothed.csv`, `summary.txt`. Files are written
/// as `*.partial` and renamed when complete, so an earlier result is not lost on failure.
pub fn estimate(input: Input<'_>, s: &Setup, output: &Path, smooth: bool) -> Result<Outcome> {
    let Input {
        name,
        sensors,
        next,
        progress,
        warn,
    } = input;
    if !s.settings.from_file {
        warn(format!(
            "{} has no [estimator] table; using the default initial uncertainty (2 m, 0.5 m, 0.05 m/s, 0.5 deg, 2 deg)",
            s.config_file
        ));
    }
    if sensors.len() != s.settings.data_sensor_count()
        || sensors
            .iter()
            .zip(&s.settings.filter.sensors)
            .any(|(a, b)| a.name != b.info.name)
    {
        return Err(OfflineError::SensorMismatch(sensors.len()));
    }
    // The error of writing `path`.
    let to = |path: &Path| {
        let path = path.to_path_buf();
        move |error| OfflineError::Write { path, error }
    };
    fs::create_dir_all(output).map_err(to(output))?;
    let csv_tmp = output.join("filter.csv.partial");
    let mut csv = BufWriter::new(File::create(&csv_tmp).map_err(to(&csv_tmp))?);
    let mut filter = Filter::new(initial_state(s), s.settings.filter.clone());
    let mut smoother = if smooth {
        filter.enable_log();
        Some(Smoother::new(
            filter.layout().n(),
            filter.nav().t,
            filter.covariance(),
            Some(output),
        )?)
    } else {
        None
    };
    let columns = state_columns(&filter);
    let layout = filter.layout().clone();
    let mut est = Estimator::with_options(
        filter,
        EstimatorOptions {
            gate: s.settings.filter.gate_probability.is_some(),
            output_rate_hz: s.settings.output_rate_hz,
            smoother_outputs: smooth,
            start_exclusive: s.settings.start_s.is_some(),
        },
    )
    .with_rest(s.settings.rest.as_ref().and_then(|r| r.resolved));
    writeln!(csv, "{}", header(&columns)).map_err(to(&csv_tmp))?;
    // innovations.csv: every measurement's NIS against its gate, and the refused ones (the
    // final stream: late measurements appear where they belong, once).
    let innov_tmp = output.join("innovations.csv.partial");
    let mut innov = BufWriter::new(File::create(&innov_tmp).map_err(to(&innov_tmp))?);
    writeln!(innov, "t,sensor,nis,dim,gate,rejected,refused").map_err(to(&innov_tmp))?;
    let names: Vec<String> = s
        .settings
        .filter
        .sensors
        .iter()
        .map(|m| m.info.name.clone())
        .collect();
    let gate_p = s.settings.filter.gate_probability;
    let gate_of =
        |dim: usize| gate_p.map_or(f64::NAN, |p| crate::stats::chi2_quantile(p, dim.max(1)));
    let duration = s.scenario.trajectory.duration;
    let mut truncated = None;
    let mut rows = 0u64;
    let mut handle = |est: &mut Estimator,
                      events: Vec<Event>,
                      smoother: &mut Option<Smoother>,
                      rows: &mut u64|
     -> Result<()> {
        for e in events {
            if let Event::Row(snap) = e {
                write_state_row(
                    &mut csv, &layout, &snap.nav, &snap.est, &snap.p, snap.flags, &columns,
                )
                .map_err(to(&csv_tmp))?;
                *rows += 1;
                progress("filtering", snap.nav.t / duration);
            }
        }
        for item in est.take_final() {
            if let Final::Measurement(MeasurementVerdict { sensor, t, verdict }) = &item {
                let name = &names[*sensor as usize];
                match verdict {
                    Verdict::Update(o) => writeln!(
                        innov,
                        "{t:.6},{name},{:.6},{},{:.6},{},",
                        o.nis,
                        o.dim,
                        gate_of(o.dim),
                        u8::from(o.rejected)
                    ),
                    Verdict::Refused(reason) => {
                        writeln!(innov, "{t:.6},{name},nan,0,nan,0,{}", reason.name())
                    }
                }
                .map_err(to(&innov_tmp))?;
            }
            if let Some(sm) = smoother {
                sm.push(item)?;
            }
        }
        Ok(())
    };
    loop {
        let rec = match next() {
            None => break,
            Some(Ok(r)) => r,
            Some(Err(e @ DatasetError::Truncated { .. })) => {
                truncated = Some(e.to_string());
                break;
            }
            Some(Err(e)) => {
                return Err(OfflineError::Dataset { name, error: e });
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
            .map_err(|error| OfflineError::Filter { t: rec.t(), error })?;
        handle(&mut est, events, &mut smoother, &mut rows)?;
    }
    let events = est.finish().map_err(OfflineError::FilterEnd)?;
    handle(&mut est, events, &mut smoother, &mut rows)?;
    if let Some(t) = &truncated {
        warn(format!("{name}: {t}; estimated up to the cut"));
    }
    if est.imu.samples == 0 {
        drop(csv);
        drop(innov);
        let _ = fs::remove_file(&csv_tmp);
        let _ = fs::remove_file(&innov_tmp);
        return Err(OfflineError::NoImu(name));
    }
    csv.flush().map_err(to(&csv_tmp))?;
    drop(csv);
    fs::rename(&csv_tmp, output.join("filter.csv")).map_err(to(&csv_tmp))?;
    innov.flush().map_err(to(&innov_tmp))?;
    drop(innov);
    fs::rename(&innov_tmp, output.join("innovations.csv")).map_err(to(&innov_tmp))?;
    let mut smoothed_rows = 0u64;
    if let Some(sm) = smoother {
        let mut lines = ReverseLines::new(Some(output)).map_err(to(output))?;
        let mut line = Vec::new();
        sm.finish(est.filter(), |p| {
            line.clear();
            write_state_row(&mut line, &layout, &p.nav, &p.est, &p.p, p.flags, &columns)?;
            lines.push(&line)?;
            smoothed_rows += 1;
            progress("smoothing", smoothed_rows as f64 / rows.max(1) as f64);
            Ok(())
        })?;
        let tmp = output.join("smoothed.csv.partial");
        let mut file = BufWriter::new(File::create(&tmp).map_err(to(&tmp))?);
        writeln!(file, "{}", header(&columns)).map_err(to(&tmp))?;
        lines.write_forward(&mut file)?;
        file.flush().map_err(to(&tmp))?;
        drop(file);
        fs::rename(&tmp, output.join("smoothed.csv")).map_err(to(&tmp))?;
    }
    let mut summary = summary_text(&name, s, &est, rows, truncated.as_deref());
    if smoothed_rows > 0 {
        summary.push_str(&format!("smoothed           {smoothed_rows} rows\n"));
    }
    let summary_path = output.join("summary.txt");
    fs::write(&summary_path, &summary).map_err(to(&summary_path))?;
    Ok(Outcome {
        summary,
        rows,
        smoothed_rows,
        sensors: sensor_kinds_of(est.filter().config().sensors.iter().map(|m| &m.info)),
    })
}

/// The human-readable summary.
pub fn summary_text(
    dataset: &str,
    s: &Setup,
    est: &Estimator,
    rows: u64,
    truncated: Option<&str>,
) -> String {
    let mut o = String::new();
    let f = est.filter();
    o.push_str(&format!("dataset            {dataset}\n"));
    o.push_str(&format!("settings           {}\n", s.config_file));
    o.push_str(&format!("states             {}\n", f.layout().n()));
    let imu = est.imu;
    o.push_str(&format!(
        "imu samples        {} ({} refused as bad values, {} out of order, {} before the start)\n",
        imu.samples, imu.refused_bad, imu.refused_order, imu.before_start
    ));
    if let Some(t) = est.first_imu_t() {
        o.push_str(&format!("imu data from      {t:.6} s\n"));
    }
    o.push_str(&format!(
        "imu gaps           {} bridged ({} sample intervals, {:.3} s; {} longer than 1 s, degraded)\n",
        imu.gaps, imu.bridged_steps, imu.bridged_s, imu.degraded_gaps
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
        if !st.recoveries.is_empty() {
            reasons.push(format!(
                "gate recoveries after {} rejections: {} ({} re-run with the gate open, {} inflated the covariance)",
                f.config().gate_recover_after,
                st.recoveries.len(),
                st.recovery_replays,
                st.recovery_inflations
            ));
        }
        if st.late > 0 {
            reasons.push(format!("late, replayed: {}", st.late));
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
    if let Some(r) = est.rest() {
        let c = r.counts();
        let n = c.not_rest;
        o.push_str(&format!(
            "rest detection     {} of {} slots at rest (ZARU `{}`); not at rest by samples {}, turn rate {}, gravity {}, gyro scatter {}, accelerometer scatter {}, odometer {}\n",
            c.at_rest,
            c.slots,
            f.config().sensors[r.index() as usize].info.name,
            n[0],
            n[1],
            n[2],
            n[3],
            n[4],
            n[5]
        ));
        if let Some((i, readings)) = r.odometer() {
            let name = &f.config().sensors[i as usize].info.name;
            o.push_str(&match readings {
                0 => format!(
                    "rest detection     WARNING: the odometer `{name}` sent no readings, so no window was at rest\n"
                ),
                n => format!("rest detection     odometer `{name}`: {n} readings\n"),
            });
        }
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
