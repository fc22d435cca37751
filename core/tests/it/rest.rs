//! Standstill detection (`aidnav_core::preproc::rest`) on the simulated car, whose rest is
//! known exactly: the truth stands still in three intervals (0-30 s, 267-287 s and from
//! 446.25 s to the end at 470 s).

use crate::common::{parse, simulate};
use aidnav_core::dataset::records::{MeasValue, Record, TruthRecord};
use aidnav_core::preproc::rest::{RestLimits, RestSteps, detect, intervals};
use aidnav_core::preproc::{parse_config, preprocess};
use aidnav_core::sim::scenario::Scenario;

const CAR: &str = include_str!("../../../config/scenarios/car-gnss.toml");

/// Index of the car's odometer and of its own ZARU in the scenario.
const ODOMETER: u16 = 3;
const ZARU: u16 = 4;

/// The car's records without its own ZARU (the detector's sensor takes index 4 instead).
fn car() -> (Scenario, Vec<Record>) {
    let s = parse(CAR);
    let recs = without_own_zaru(&s);
    (s, recs)
}

/// The records of a variant of the car scenario, without its own ZARU.
fn without_own_zaru(s: &Scenario) -> Vec<Record> {
    assert_eq!(s.sensors[ODOMETER as usize].info.name, "odometer");
    assert_eq!(s.sensors[ZARU as usize].info.name, "zaru");
    simulate(s)
        .into_iter()
        .filter(|r| !matches!(r, Record::Measurement(m) if m.sensor == ZARU))
        .collect()
}

fn truths(recs: &[Record]) -> Vec<TruthRecord> {
    recs.iter()
        .filter_map(|r| match r {
            Record::Truth(t) => Some(*t),
            _ => None,
        })
        .collect()
}

/// Whether the truth stands still (speed below 1 um/s) at every truth record in `(a, b]`
/// (the detector's window: the IMU intervals that end in it).
fn still(truth: &[TruthRecord], a: f64, b: f64) -> bool {
    truth
        .iter()
        .filter(|t| t.t > a + 1e-9 && t.t <= b + 1e-9)
        .all(|t| t.v_eb_l.vector().norm() < 1e-6)
}

/// Whether the motion over `(a, b]` is within what the IMU's noise hides: the mean true turn
/// rate relative to L within twice the detector's limit, the true mean specific force's
/// magnitude within twice its limit of gravity (the measured means differ from the true ones
/// by less than one limit, at 99.9 %, so a window the detector passes is within two), and no
/// turn at `b` itself (the interval its ZARU averages). What the IMU alone cannot tell from
/// standing: a straight drive at constant speed, or the last 0.05 s of a turn's ramp to zero.
fn imu_quiet(s: &Scenario, truth: &[TruthRecord], l: &RestLimits, a: f64, b: f64) -> bool {
    let n = ((b - a) / 0.01).round() as usize;
    let w: f64 = (1..=n)
        .map(|k| s.trajectory.inputs(a + k as f64 * 0.01 - 0.005).0.norm())
        .sum::<f64>()
        / n as f64;
    let fs: Vec<_> = truth
        .iter()
        .filter(|t| t.t > a + 1e-9 && t.t <= b + 1e-9)
        .map(|t| *t.f_ib_b.vector())
        .collect();
    let f = fs.iter().sum::<nalgebra::Vector3<f64>>() / fs.len() as f64;
    w <= 2.0 * l.gyro_limit
        && (f.norm() - l.g).abs() <= 2.0 * l.accel_limit
        && s.trajectory.inputs(b - 0.005).0.norm() == 0.0
}

fn zaru_times(recs: &[Record], index: u16) -> Vec<f64> {
    recs.iter()
        .filter_map(|r| match r {
            Record::Measurement(m) if m.sensor == index => {
                assert!(matches!(m.value, MeasValue::Zaru { omega_eb_b, .. } if omega_eb_b == nalgebra::Vector3::zeros()));
                Some(m.t)
            }
            _ => None,
        })
        .collect()
}

/// With the odometer: every ZARU the detector adds is at a time whose whole window the truth
/// stands still, and it finds at least 95 % of the 10 Hz slots whose window is still (all but
/// the first `window_s` of each stop); three intervals, one per stop, each starting within
/// 0.5 s of a window after the stop's start. Without the odometer
/// the IMU alone also takes straight drives at constant speed for rest (its outputs are those
/// of standing), but never a turn, a slope's change or an acceleration: every detection is at
/// a window whose true motion is within what the IMU's noise hides (`imu_quiet`), and it finds
/// the stops as well. Without its gravity test the detector takes the constant accelerations
/// for rest, and without its scatter tests the first tenths of a second of each drive-off and
/// the last of each stop (both tried); its turn-rate test is what
/// [`a_pivot_turn_in_place_is_not_rest`] needs. The intervals join across gaps under 1 s
/// (each test rejects 0.1 % of windows at rest, so a slot may be missed by chance).
#[test]
fn the_detector_finds_the_cars_stops_and_nothing_else() {
    let (s, recs) = car();
    let truth = truths(&recs);
    let steps = RestSteps::default();
    let w = steps.window_s;
    for odometer in [Some(ODOMETER), None] {
        let limits = RestLimits::new(&steps, &s, odometer).unwrap();
        let (out, d) = detect(recs.clone(), ZARU, limits);
        let times = zaru_times(&out, ZARU);
        // Every 10 Hz slot whose window the truth stands still through.
        let slots: Vec<f64> = (0..=4700)
            .map(|k| k as f64 * 0.1)
            .filter(|&t| t >= w && still(&truth, t - w, t))
            .collect();
        let found = slots
            .iter()
            .filter(|&&t| times.iter().any(|&z| (z - t).abs() < 0.015))
            .count();
        let coverage = found as f64 / slots.len() as f64;
        let wrong: Vec<f64> = times
            .iter()
            .copied()
            .filter(|&t| {
                if odometer.is_some() {
                    !still(&truth, t - w, t)
                } else {
                    !imu_quiet(&s, &truth, &limits, t - w, t)
                }
            })
            .collect();
        let moving = times.iter().filter(|&&t| !still(&truth, t - w, t)).count();
        let iv = intervals(&out, ZARU, 1.0);
        println!(
            "rest detector, odometer {odometer:?}: {} ZARU, {found} of {} still slots ({:.1} %), {} outside their bar, {moving} while moving; intervals {iv:.2?}; counts {:?}; limits {:.4} deg/s, {:.4} m/s^2",
            times.len(),
            slots.len(),
            100.0 * coverage,
            wrong.len(),
            d.counts(),
            limits.gyro_limit.to_degrees(),
            limits.accel_limit
        );
        assert!(wrong.is_empty(), "detections at {wrong:?}");
        assert!(coverage >= 0.95, "coverage {coverage}");
        if odometer.is_some() {
            assert_eq!(iv.len(), 3, "{iv:?}");
            for ((a, b), (ta, tb)) in iv
                .iter()
                .zip([(0.0, 30.0), (267.0, 287.0), (446.25, 470.0)])
            {
                assert!(
                    *a >= ta + w - 0.02 && *a <= ta + w + 0.5,
                    "start {a} of {ta}"
                );
                assert!(*b <= tb + 1e-9 && *b >= tb - 0.5, "end {b} of {tb}");
            }
        } else {
            assert!(
                moving > 0,
                "the IMU alone should take the straight drives for rest"
            );
        }
    }
}

/// A window that is not finite is not rest, and a sample with NaN does not poison the later
/// windows once it has left them; a sample whose time is NaN or before its predecessor's is
/// left out, and the rest around it goes on.
#[test]
fn a_nan_sample_is_not_rest_and_passes() {
    let (s, recs) = car();
    let limits = RestLimits::new(&RestSteps::default(), &s, Some(ODOMETER)).unwrap();
    let bad_t = 10.0;
    let recs: Vec<Record> = recs
        .into_iter()
        .map(|r| match r {
            Record::Imu(mut x) if (x.t - bad_t).abs() < 1e-6 => {
                x.inc.dtheta_ib_b = aidnav_core::Vec3::new(f64::NAN, 0.0, 0.0);
                Record::Imu(x)
            }
            // A sample without a time, and one stamped before its predecessor: left out.
            Record::Imu(mut x) if (x.t - 15.0).abs() < 1e-6 => {
                x.t = f64::NAN;
                Record::Imu(x)
            }
            Record::Imu(mut x) if (x.t - 18.0).abs() < 1e-6 => {
                x.t = 3.0;
                Record::Imu(x)
            }
            r => r,
        })
        .collect();
    let (out, _) = detect(recs, ZARU, limits);
    let times = zaru_times(&out, ZARU);
    let inside: Vec<f64> = times
        .iter()
        .copied()
        .filter(|&t| t >= bad_t - 1e-9 && t < bad_t + limits.window_s - 0.011)
        .collect();
    assert!(
        inside.is_empty(),
        "rest declared over a NaN sample: {inside:?}"
    );
    assert!(
        times
            .iter()
            .any(|&t| t > bad_t + limits.window_s && t < bad_t + limits.window_s + 0.2),
        "rest resumes after the NaN has left the window"
    );
    for t in [15.0, 18.0, 25.0] {
        assert!(
            times.iter().any(|&z| (z - t).abs() < 0.15),
            "rest goes on about {t} s past a sample without a time or out of order"
        );
    }
}

/// The `[rest]` step of `preprocess`: the dataset gains the sensor, in its header and in its
/// stored scenario (which still parses and lists it last), and the measurements; bad settings
/// are refused naming their field.
#[test]
fn the_preprocessing_step_adds_a_zaru_sensor() {
    let s = parse(CAR);
    let text = CAR.replace(
        "[[sensor]]\nname = \"zaru\"\nkind = \"zaru\"\nsigma_deg_per_s = 0.01\ntiming = { rate_hz = 10.0 }",
        "",
    );
    let no_zaru = parse(&text);
    assert_eq!(no_zaru.sensors.len(), 4);
    let (_, recs) = car();
    let header = no_zaru.dataset_header(Some(&text));
    let cfg = parse_config("[rest]\nodometer = \"odometer\"\n", "rest.toml").unwrap();
    let (h, out, report) = preprocess(&header, recs.clone(), &cfg).unwrap();
    assert_eq!(h.sensors.len(), 5);
    assert_eq!(h.sensors[4].name, "rest");
    let stored = parse(h.scenario_toml.as_deref().unwrap());
    assert_eq!(stored.sensors.len(), 5);
    assert_eq!(stored.sensors[4].info.name, "rest");
    let n = zaru_times(&out, 4).len();
    assert!(n > 600, "{n} ZARU");
    let line = report
        .steps
        .iter()
        .find(|l| l.starts_with("rest:"))
        .unwrap();
    assert!(line.contains("3 rest intervals"), "{line}");
    println!("{line}");
    for (bad, field) in [
        ("[rest]\nname = \"gnss\"\n", "rest.name"),
        ("[rest]\nodometer = \"nhc\"\n", "rest.odometer"),
        ("[rest]\nodometer = \"wheel\"\n", "rest.odometer"),
        ("[rest]\nwindow_s = -1.0\n", "rest.window_s"),
        ("[rest]\nwindow_s = nan\n", "rest.window_s"),
        ("[rest]\nrate_hz = 0.5\n", "rest.rate_hz"),
        ("[rest]\nsigma_deg_per_s = 0.0\n", "rest.sigma_deg_per_s"),
        ("[rest]\nnoise_factor = inf\n", "rest.noise_factor"),
        ("[rest]\nname = \"a,b\"\n", "rest.name"),
        ("[rest]\nname = \"\"\n", "rest.name"),
        ("[rest]\nwindow_s = 0.5\n", "rest.window_s"),
        ("[rest]\nrate_hz = 200.0\n", "rest.rate_hz"),
    ] {
        let cfg = parse_config(bad, "rest.toml").unwrap();
        let e = preprocess(&header, recs.clone(), &cfg).unwrap_err();
        assert_eq!(e.field, field, "{bad}: {e}");
    }
    // Each added ZARU comes after every other record of its time (the estimator takes an
    // epoch's measurements in sensor order; one before them would make them late).
    for (k, r) in out.iter().enumerate() {
        if let Record::Measurement(m) = r
            && m.sensor == 4
        {
            assert!(
                out[k + 1..].iter().all(|x| x.t() > m.t),
                "ZARU at {} before its epoch's end",
                m.t
            );
        }
    }
    // A dataset with a ZARU sensor already: refused (the gyro's noise counted twice).
    let with_zaru = s.dataset_header(Some(CAR));
    let cfg = parse_config("[rest]\n", "rest.toml").unwrap();
    let e = preprocess(&with_zaru, simulate(&s), &cfg).unwrap_err();
    assert!(e.field == "rest" && e.what.contains("`zaru`"), "{e}");
    let e = parse_config("[rest]\nwindow = 1.0\n", "rest.toml").unwrap_err();
    assert!(e.to_string().contains("window"), "{e}");
    // Not a table: the message names what is expected, not a Rust type.
    let e = parse_config("rest = 5\n", "rest.toml").unwrap_err();
    assert!(
        e.to_string().contains("the standstill detector's keys")
            && !e.to_string().contains("RestSteps"),
        "{e}"
    );
    // A scenario whose estimator detects the rest itself: the step's dataset has the rest
    // stream, so the stored scenario loses its `[estimator.rest]` (which would be refused on
    // that dataset), and the report says so.
    let first = text.find("[[sensor]]").unwrap();
    let mut detecting = text.clone();
    detecting.insert_str(first, "[estimator.rest]\nodometer = \"odometer\"\n\n");
    let cfg = parse_config("[rest]\n", "rest.toml").unwrap();
    let (h, _, report) = preprocess(
        &parse(&detecting).dataset_header(Some(&detecting)),
        recs.clone(),
        &cfg,
    )
    .unwrap();
    let stored: toml::Table = h.scenario_toml.as_deref().unwrap().parse().unwrap();
    assert!(stored["estimator"].get("rest").is_none(), "{stored}");
    assert!(
        report
            .steps
            .iter()
            .any(|l| l.contains("[estimator.rest] removed")),
        "{:?}",
        report.steps
    );
    let mut bare = header.clone();
    bare.scenario_toml = None;
    let cfg = parse_config("[rest]\n", "rest.toml").unwrap();
    let e = preprocess(&bare, recs, &cfg).unwrap_err();
    assert!(e.to_string().contains("no scenario"), "{e}");
}

/// A vehicle that stands and turns on the spot (a rover's pivot turn) at 0.05 deg/s, four
/// times the detector's turn-rate limit: its wheels do not roll forward and the specific force
/// stays gravity, so only the mean turn rate shows it. With the IMU alone, no ZARU is added
/// whose window the pivot fills by half or more (every detection is `imu_quiet`), and the
/// stands before and after are found.
#[test]
fn a_pivot_turn_in_place_is_not_rest() {
    let text = "name = \"pivot\"\nseed = 7\nduration_s = 70.0\n\n[initial]\nlat_deg = -89.5\nlon_deg = 179.9\nh_m = 2800.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 30.0\nv_n_mps = [0.0, 0.0, 0.0]\n\n[[segment]]\nduration_s = 20.0\n[[segment]]\nduration_s = 30.0\nomega_lb_b_deg_s = [0.0, 0.0, 0.05]\n[[segment]]\nduration_s = 20.0\n\n[imu]\nspec = \"tactical-mems-imu\"\nrate_hz = 100.0\n";
    let s = parse(text);
    let recs = simulate(&s);
    let truth = truths(&recs);
    let limits = RestLimits::new(&RestSteps::default(), &s, None).unwrap();
    let (out, _) = detect(recs, 0, limits);
    let times = zaru_times(&out, 0);
    let wrong: Vec<f64> = times
        .iter()
        .copied()
        .filter(|&t| !imu_quiet(&s, &truth, &limits, t - 1.0, t))
        .collect();
    let in_pivot = times.iter().filter(|&&t| t > 20.5 && t < 50.0).count();
    let standing = |a: f64, b: f64| times.iter().filter(|&&t| t > a && t <= b + 1e-9).count();
    println!(
        "pivot at 0.05 deg/s (limit {:.4} deg/s): {} ZARU, {in_pivot} with the pivot over half their window, {} and {} in the stands",
        limits.gyro_limit.to_degrees(),
        times.len(),
        standing(1.0, 20.0),
        standing(51.0, 70.0)
    );
    assert!(wrong.is_empty(), "rest in the pivot at {wrong:?}");
    assert_eq!(in_pivot, 0);
    assert!(standing(1.0, 20.0) >= 180 && standing(51.0, 70.0) >= 180);
}

/// The car with 2 % of its IMU samples lost in delivery: a window still counts when its
/// samples reach back the whole window and cover 90 % of it, so the stops are found as before
/// (at least 95 % of the still slots) and nothing while the car moves.
#[test]
fn lost_imu_samples_do_not_hide_the_rest() {
    let text = CAR.replace("rate_hz = 100.0\n", "rate_hz = 100.0\nloss_rate = 0.02\n");
    let imu = stops_found(&text, "2 % IMU loss");
    println!("2 % IMU loss: {imu} of 47000 samples delivered");
    assert!(imu < 46_500, "the loss is there: {imu}");
}

/// The car's still slots found (95 % at least, each within 3.5 IMU intervals of its slot, as
/// samples may be lost) and no ZARU while it moves, for `text` (a variant of the car
/// scenario); the number of IMU samples delivered.
fn stops_found(text: &str, what: &str) -> usize {
    let s = parse(text);
    let recs = without_own_zaru(&s);
    let truth = truths(&recs);
    let imu = recs.iter().filter(|r| matches!(r, Record::Imu(_))).count();
    let limits = RestLimits::new(&RestSteps::default(), &s, Some(ODOMETER)).unwrap();
    let (out, d) = detect(recs, ZARU, limits);
    let times = zaru_times(&out, ZARU);
    let step = 3.5 / s.imu_rate_hz;
    let slots: Vec<f64> = (10..=4690)
        .map(|k| k as f64 * 0.1)
        .filter(|&t| still(&truth, t - 1.0, t + step + 1e-9))
        .collect();
    let found = slots
        .iter()
        .filter(|&&t| times.iter().any(|&z| z >= t - 1e-9 && z <= t + step))
        .count();
    let moving: Vec<f64> = times
        .iter()
        .copied()
        .filter(|&t| !still(&truth, t - 1.0, t))
        .collect();
    println!(
        "{what}: {} ZARU, {found} of {} still slots, {} while moving; counts {:?}",
        times.len(),
        slots.len(),
        moving.len(),
        d.counts()
    );
    assert!(moving.is_empty(), "{what}: {moving:?}");
    assert!(
        found as f64 >= 0.95 * slots.len() as f64,
        "{what}: {found} of {}",
        slots.len()
    );
    imu
}

/// The window holds whatever the IMU's rate: a clock 0.01 % slow (99.99 Hz), 66.67 Hz and a
/// 12 Hz IMU (just above the ZARU's 10 Hz) all find the car's stops. A window that
/// dropped the sample straddling its start found none at 99.99 Hz (the review's case).
#[test]
fn the_stops_are_found_at_any_imu_rate() {
    for rate in ["99.99", "66.67", "12.0"] {
        let text = CAR.replace(
            "rate_hz = 100.0\n\n# Sigmas",
            &format!("rate_hz = {rate}\n\n# Sigmas"),
        );
        assert_ne!(text, CAR);
        stops_found(&text, &format!("IMU at {rate} Hz"));
    }
}

/// The car with its odometer's readings delivered `delay_s` late.
fn late_odometer(delay_s: f64) -> String {
    let text = CAR.replace(
        "scale_factor_ppm = 3000.0\n",
        &format!("scale_factor_ppm = 3000.0\ndelivery_delay_s = {delay_s}\n"),
    );
    assert_ne!(text, CAR);
    text
}

/// An odometer delivered 1.5 s late (longer than the window) is taken by its stamps: the
/// stops are found as with a prompt one.
#[test]
fn a_late_odometer_is_taken_by_its_stamps() {
    stops_found(&late_odometer(1.5), "odometer 1.5 s late");
}

/// A navigation-grade IMU (its gravity limit 2.0e-3 m/s^2) that climbs about 1 km between two
/// stands: the gravity it is held to follows the GNSS fixes' height (normal gravity falls by
/// more than 1.3 times the limit), so the stand at the top is found too.
#[test]
fn gravity_follows_the_fixes() {
    let text = "name = \"climb\"\nseed = 5\nduration_s = 290.0\n\n[initial]\nlat_deg = 46.5\nlon_deg = 7.9\nh_m = 600.0\nroll_deg = 0.0\npitch_deg = 0.0\nheading_deg = 0.0\nv_n_mps = [0.0, 0.0, 0.0]\n\n[[segment]]\nduration_s = 20.0\n[[segment]]\nduration_s = 10.0\nvdot_eb_b_mps2 = [1.0, 0.0, 0.0]\nomega_lb_b_deg_s = [0.0, 3.0, 0.0]\n[[segment]]\nduration_s = 200.0\n[[segment]]\nduration_s = 10.0\nvdot_eb_b_mps2 = [-1.0, 0.0, 0.0]\nomega_lb_b_deg_s = [0.0, -3.0, 0.0]\n[[segment]]\nduration_s = 50.0\n\n[imu]\nspec = \"nav-grade-imu\"\nrate_hz = 100.0\n\n[[sensor]]\nname = \"gnss\"\nkind = \"position\"\nsigma_m = 1.0\nheight_sigma_m = 2.0\ntiming = { rate_hz = 1.0 }\n";
    let s = parse(text);
    let recs = simulate(&s);
    let truth = truths(&recs);
    let climbed = truth.last().unwrap().h - truth[0].h;
    let limits = RestLimits::new(&RestSteps::default(), &s, None).unwrap();
    let (out, _) = detect(recs, 1, limits);
    let times = zaru_times(&out, 1);
    let top = times.iter().filter(|&&t| t > 241.0).count();
    println!(
        "climb of {climbed:.0} m, gravity limit {:.2e} m/s^2: {} ZARU, {top} in the stand at the top",
        limits.accel_limit,
        times.len()
    );
    // Held to the start's gravity instead, the top would fail the gravity test.
    let lat = 46.5f64.to_radians().sin();
    let dg = aidnav_core::earth::normal_gravity(lat, truth[0].h)
        - aidnav_core::earth::normal_gravity(lat, truth.last().unwrap().h);
    assert!(
        dg > 1.3 * limits.accel_limit,
        "{dg} against {}",
        limits.accel_limit
    );
    assert!(top >= 450, "{top} at the top");
}

/// The ZARU times of the estimator's streaming detector over `recs` in their order.
fn streamed(recs: &[Record], limits: RestLimits) -> Vec<f64> {
    let mut r = aidnav_core::filter::estimator::RestStream::new(ZARU, limits, 2.5);
    let mut out = Vec::new();
    for rec in recs {
        out.extend(r.before(rec).iter().map(|m| m.t));
        r.after(rec);
    }
    out.extend(r.finish().iter().map(|m| m.t));
    out
}

/// The estimator's detector (`[estimator.rest]`), which sees the records one by one: on the
/// car's records it adds a ZARU at exactly the times the preprocessing step does, with the
/// odometer, with the IMU alone, and with the odometer delivered 1.5 s late (the samples wait
/// for its readings; the ZARU come late and the estimator replays them). An odometer later
/// than the wait (2.5 s here) is not waited for: its windows are judged without the readings
/// that have not come, and with none they are not rest, so no ZARU is made up while the car
/// moves (fewer stops are found; measured).
#[test]
fn the_streaming_detector_adds_what_the_step_adds() {
    for (delay, odometer) in [
        (0.0, Some(ODOMETER)),
        (0.0, None),
        (1.5, Some(ODOMETER)),
        (4.0, Some(ODOMETER)),
    ] {
        let s = parse(&late_odometer(delay));
        let recs = without_own_zaru(&s);
        let truth = truths(&recs);
        let limits = RestLimits::new(&RestSteps::default(), &s, odometer).unwrap();
        let live = streamed(&recs, limits);
        let (out, _) = detect(recs, ZARU, limits);
        let by_step = zaru_times(&out, ZARU);
        let moving = live.iter().filter(|&&t| !still(&truth, t - 1.0, t)).count();
        println!(
            "odometer {odometer:?} {delay} s late: {} ZARU by the step, {} streamed, {moving} of them while moving",
            by_step.len(),
            live.len()
        );
        assert!(by_step.len() > 700, "{}", by_step.len());
        if delay < 2.5 {
            assert_eq!(by_step, live, "odometer {odometer:?} {delay} s late");
        } else {
            assert_eq!(moving, 0);
            assert!(live.len() < by_step.len());
        }
    }
}

/// Without replay (`replay_window_s = 0`) the estimator's detector waits for nothing: each IMU
/// sample is judged as it comes, with the odometer readings that have come, so its ZARU is
/// due before the next record and none is refused as too late (with a strict wait all but
/// 2 of the 709 were). The
/// readings that have not come count as none, so the odometer's lateness could cost
/// detections (never a ZARU while moving); on the car 0.3 s late it costs none: the ZARU
/// applied are the step's, time for time.
#[test]
fn without_replay_the_detector_does_not_wait() {
    use crate::common::{filter_from_truth, sigmas};
    use aidnav_core::filter::FilterConfig;
    use aidnav_core::filter::estimator::Estimator;
    let s = parse(&late_odometer(0.3));
    let recs = without_own_zaru(&s);
    let truth = truths(&recs);
    let limits = RestLimits::new(&RestSteps::default(), &s, Some(ODOMETER)).unwrap();
    let (out, _) = detect(recs.clone(), ZARU, limits);
    let by_step = zaru_times(&out, ZARU);
    let mut cfg = FilterConfig::matching(&s, sigmas());
    cfg.timing.replay_window_s = 0.0;
    let mut est =
        Estimator::new(filter_from_truth(&s, &cfg, 1), true).with_rest(Some((ZARU, limits)));
    let applied = zaru_applied(&mut est, &recs);
    let zaru = &est.stats[ZARU as usize];
    let moving = applied
        .iter()
        .filter(|&&t| !still(&truth, t - 1.0, t))
        .count();
    println!(
        "no replay, odometer 0.3 s late: {} ZARU used, refused {:?}, {moving} while moving; the step {}",
        zaru.used,
        zaru.refused,
        by_step.len()
    );
    assert!(zaru.refused.is_empty(), "{:?}", zaru.refused);
    assert_eq!(moving, 0);
    assert!(by_step.len() > 700, "{}", by_step.len());
    assert_eq!(applied, by_step);
}

/// An IMU that stops while the odometer is silent and the fixes go on: the samples held for the
/// odometer never time out (IMU time stands still), so the detector bounds what it holds
/// (`MAX_WAITING`) and then judges the oldest sample with what has come; nothing is lost.
#[test]
fn a_stopped_imu_does_not_fill_the_detectors_memory() {
    use aidnav_core::filter::estimator::{MAX_WAITING, RestStream};
    let s = parse(CAR);
    let recs = without_own_zaru(&s);
    let limits = RestLimits::new(&RestSteps::default(), &s, Some(ODOMETER)).unwrap();
    let mut r = RestStream::new(ZARU, limits, 2.5);
    let imu = recs.iter().find(|x| matches!(x, Record::Imu(_))).unwrap();
    let fix = recs
        .iter()
        .find_map(|x| match x {
            Record::Measurement(m) if m.sensor == 0 => Some(*m),
            _ => None,
        })
        .unwrap();
    r.after(imu);
    let mut most = 0;
    for k in 0..3 * MAX_WAITING {
        let mut m = fix;
        m.t = imu.t() + k as f64;
        r.after(&Record::Measurement(m));
        most = most.max(r.waiting());
    }
    println!("held at most {most} records, {} at the end", r.waiting());
    assert!(most <= MAX_WAITING + 1, "{most}");
    assert_eq!(r.waiting(), 0);
}

/// One odometer reading stamped far in the future (a crafted or corrupt record) among the
/// car's, its odometer 1.5 s late: the estimator refuses it as from the future, and the
/// detector leaves it out as the step does (which takes readings by their stamps, never that
/// far): had it taken it, its stamp would count as the odometer having come, and the samples
/// after it would no longer wait for the late readings (found reading the code).
#[test]
fn a_future_odometer_stamp_does_not_end_the_wait() {
    use crate::common::{filter_from_truth, sigmas};
    use aidnav_core::filter::FilterConfig;
    use aidnav_core::filter::estimator::Estimator;
    use aidnav_core::filter::models::Refusal;
    let s = parse(&late_odometer(1.5));
    let mut recs = without_own_zaru(&s);
    let k = recs
        .iter()
        .position(|r| matches!(r, Record::Measurement(m) if m.sensor == ODOMETER && m.t > 5.0))
        .unwrap();
    let mut crafted = match recs[k] {
        Record::Measurement(m) => m,
        _ => unreachable!(),
    };
    crafted.t = 1e6;
    recs.insert(k, Record::Measurement(crafted));
    let limits = RestLimits::new(&RestSteps::default(), &s, Some(ODOMETER)).unwrap();
    let (out, _) = detect(recs.clone(), ZARU, limits);
    let by_step = zaru_times(&out, ZARU);
    let cfg = FilterConfig::matching(&s, sigmas());
    let mut est =
        Estimator::new(filter_from_truth(&s, &cfg, 1), true).with_rest(Some((ZARU, limits)));
    let mut applied = zaru_applied(&mut est, &recs);
    let future = est.stats[ODOMETER as usize]
        .refused
        .get(&Refusal::Future)
        .copied();
    // The replays put the late ZARU in time order in the final stream; compare as sets.
    applied.sort_by(f64::total_cmp);
    applied.dedup();
    println!(
        "a reading stamped 1e6 s among the late odometer's: {} ZARU applied, the step {}; refused as future {future:?}",
        applied.len(),
        by_step.len()
    );
    assert_eq!(future, Some(1));
    assert!(by_step.len() > 700, "{}", by_step.len());
    assert_eq!(applied, by_step);
}

/// `recs` fed to `est` and the stream ended: the times of the ZARU updates it reports, in the
/// order reported (a replay's again).
fn zaru_applied(est: &mut aidnav_core::filter::estimator::Estimator, recs: &[Record]) -> Vec<f64> {
    use aidnav_core::filter::estimator::{Event, Verdict};
    let mut applied = Vec::new();
    let mut take = |events: Vec<Event>| {
        for e in events {
            if let Event::Measurement(v) = e
                && v.sensor == ZARU
                && matches!(v.verdict, Verdict::Update(_))
            {
                applied.push(v.t);
            }
        }
    };
    for r in recs {
        take(est.feed(r).unwrap());
    }
    take(est.finish().unwrap());
    applied
}

/// A bad value in `[estimator.rest]` is named at its own line with its dotted key, both when
/// the detector's checks refuse it and when it does not parse; a default's error (none set)
/// has the table's line. Before, every error had the table's line, and a parse error named
/// only `estimator`.
#[test]
fn an_estimator_rest_error_names_its_key_and_line() {
    use aidnav_core::filter::FilterConfig;
    use aidnav_core::filter::settings::EstimatorSettings;
    use aidnav_core::sim::scenario::Source;
    let text = CAR.replace(
        "[[sensor]]\nname = \"zaru\"\nkind = \"zaru\"\nsigma_deg_per_s = 0.01\ntiming = { rate_hz = 10.0 }",
        "",
    );
    let s = parse(&text);
    let cfg = FilterConfig::matching(&s, crate::common::sigmas());
    let settle = |table: &str| {
        let t = format!("[estimator]\noutput_rate_hz = 10.0\n\n[estimator.rest]\n{table}");
        let e = EstimatorSettings::parse(Source::new("e.toml", &t), &cfg)
            .and_then(|mut st| st.resolve_rest(&s))
            .unwrap_err();
        (e.line, e.key.clone(), e.to_string())
    };
    // Line 4 is the header; the keys follow it.
    for (table, want_line, want_key) in [
        (
            "odometer = \"odometer\"\n# a comment\nwindow_s = 0.0\n",
            7,
            "estimator.rest.window_s",
        ),
        ("odometer = \"nope\"\n", 5, "estimator.rest.odometer"),
        (
            "window_s = 1.0\nnoise_factor = \"x\"\n",
            6,
            "estimator.rest.noise_factor",
        ),
        ("window_s = 1.0\nbogus = 1\n", 6, "estimator.rest.bogus"),
    ] {
        let (line, key, m) = settle(table);
        assert_eq!((line, key.as_str()), (Some(want_line), want_key), "{m}");
    }
    // A huge value is shown in exponent form (it had been printed as its 301 digits).
    let (_, _, m) = settle("window_s = 1e300\n");
    assert!(m.contains("1e300 is not a positive value up to 60"), "{m}");
    // An inline table: its line, whatever key is wrong.
    let t = "[estimator]\noutput_rate_hz = 10.0\nrest = { window_s = -1.0 }\n";
    let e = EstimatorSettings::parse(Source::new("e.toml", t), &cfg)
        .and_then(|mut st| st.resolve_rest(&s))
        .unwrap_err();
    assert_eq!(
        (e.line, e.key.as_str()),
        (Some(3), "estimator.rest.window_s"),
        "{e}"
    );
}
