//! Filter benchmarks (full AUV survey state vector: 27 states with the tactical IMU's biases,
//! Gauss-Markov biases and scale factors). Run: `cargo bench --bench filter`.

use aidnav_core::dataset::records::{MeasValue, Record};
use aidnav_core::filter::estimator::{Estimator, EstimatorOptions};
use aidnav_core::filter::models::prepare;
use aidnav_core::filter::{Filter, FilterConfig, Gate, InitialSigmas};
use aidnav_core::sim::builtin;
use aidnav_core::sim::run::simulate;
use aidnav_core::sim::trajectory::TrajectorySimulator;
use aidnav_core::strapdown::NavState;
use divan::{Bencher, black_box};
use nalgebra::Vector3;

fn main() {
    divan::main();
}

/// The IMU and aiding records of a scenario, in memory (truth left out).
fn records(s: &aidnav_core::sim::scenario::Scenario) -> Vec<Record> {
    let mut out = Vec::new();
    simulate::<std::io::Error>(
        s,
        |r| {
            if !matches!(r, Record::Truth(_)) {
                out.push(r);
            }
            Ok(())
        },
        |_| {},
    )
    .unwrap();
    out
}

/// The AUV survey's start (its truth), the matching filter settings and its records.
fn auv_mission() -> (NavState, FilterConfig, Vec<Record>) {
    let s = builtin::load("auv-survey").unwrap().unwrap();
    let start = truth_start(&s);
    (start, FilterConfig::matching(&s, init()), records(&s))
}

fn truth_start(s: &aidnav_core::sim::scenario::Scenario) -> NavState {
    TrajectorySimulator::new(s.trajectory.clone(), 1e-3)
        .truth()
        .nav_state()
}

fn init() -> InitialSigmas {
    InitialSigmas {
        horizontal_m: 2.0,
        vertical_m: 0.5,
        velocity_mps: 0.05,
        level_rad: 0.01,
        heading_rad: 0.03,
    }
}

/// One 5 Hz epoch: 20 IMU steps (strapdown + error dynamics), one covariance propagation over
/// the 0.2 s, and one DVL update (3-D) with the Joseph form.
#[divan::bench]
fn filter_epoch_27_states(bencher: Bencher) {
    let s = builtin::load("auv-survey").unwrap().unwrap();
    let mut cfg = FilterConfig::matching(&s, init());
    cfg.propagation_interval_s = 0.2;
    let mut sim = TrajectorySimulator::new(s.trajectory.clone(), 1e-3);
    let incs: Vec<_> = (1..=20)
        .map(|k| sim.imu_interval(k as f64 * 0.01))
        .collect();
    let start = truth_start(&s);
    let f0 = Filter::new(start, cfg);
    assert_eq!(f0.layout().n(), 27);
    let dvl = MeasValue::Dvl {
        v_b: Vector3::new(1.0, 0.0, 0.0),
        sigma_mps: 0.01,
    };
    bencher
        .with_inputs(|| f0.clone())
        .bench_local_values(|mut f| {
            for inc in &incs {
                f.propagate(inc).unwrap();
            }
            let model = prepare(&f, 1, &dvl).unwrap();
            f.update(model.as_ref(), Gate::On(16.27)).unwrap();
            black_box(f)
        });
}

/// The whole 1380 s AUV survey (100 Hz IMU, 5 Hz DVL, 1 Hz depth and compass, 0.2 Hz USBL)
/// through the estimator, from records in memory. Real time / median = throughput.
#[divan::bench(sample_count = 10)]
fn auv_mission_1380s(bencher: Bencher) {
    let (start, cfg, records) = auv_mission();
    bencher.bench_local(|| {
        let mut est = Estimator::new(Filter::new(start, cfg.clone()), true);
        for r in &records {
            est.feed(r).unwrap();
            est.take_final().for_each(drop);
        }
        est.finish().unwrap();
        black_box(est.imu.samples)
    });
}

/// The same mission through filter and smoother: the forward pass logs to the disk store
/// (in the system's temporary directory), outputs at 10 Hz, then the backward pass.
#[divan::bench(sample_count = 10)]
fn auv_mission_1380s_filter_and_smoother(bencher: Bencher) {
    use aidnav_core::smoother::Smoother;
    let (start, cfg, records) = auv_mission();
    bencher.bench_local(|| {
        let mut f = Filter::new(start, cfg.clone());
        f.enable_log();
        let mut sm = Smoother::new(f.layout().n(), 0.0, f.covariance(), None).unwrap();
        let mut est = Estimator::with_options(f, EstimatorOptions::smoothing(10.0));
        for r in &records {
            est.feed(r).unwrap();
            for item in est.take_final() {
                sm.push(item).unwrap();
            }
        }
        est.finish().unwrap();
        for item in est.take_final() {
            sm.push(item).unwrap();
        }
        let filter = est.filter().clone();
        let mut n = 0u64;
        sm.finish(&filter, |_| {
            n += 1;
            Ok(())
        })
        .unwrap();
        black_box(n)
    });
}
