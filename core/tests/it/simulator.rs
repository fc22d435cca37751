//! The simulator: scenarios, trajectory truth, sensors, timing, datasets.

use crate::common::{simulate, try_parse as parse};
use aidnav_core::sim::builtin;

#[test]
fn every_ready_made_scenario_parses() {
    for (name, _) in builtin::SCENARIOS {
        let s = builtin::load(name).unwrap();
        if let Err(e) = &s {
            panic!("{name}: {e}");
        }
    }
}

mod error_free {
    //! The simulator and the navigation equations checked against each other: strapdown on
    //! the simulator's error-free increments must reproduce the simulator's truth.
    use aidnav_core::analytic::NavErrors;
    use aidnav_core::nvector::Position;
    use aidnav_core::nvector::great_circle_angle;
    use aidnav_core::rotation::Euler;
    use aidnav_core::sim::builtin;
    use aidnav_core::sim::trajectory::{Profile, Segment, TrajectorySimulator, TrajectorySpec};
    use aidnav_core::strapdown::Strapdown;
    use nalgebra::Vector3;

    /// Largest errors over the run, checked every second.
    pub fn run(spec: TrajectorySpec, rate_hz: f64) -> (NavErrors, f64) {
        let mut sim = TrajectorySimulator::new(spec.clone(), 1e-3);
        let mut sd = Strapdown::new(sim.truth().nav_state());
        let n = (spec.duration * rate_hz).round() as u64;
        let mut worst = NavErrors {
            horizontal_m: 0.0,
            vertical_m: 0.0,
            attitude_rad: 0.0,
        };
        let mut min_dist_to_pole = f64::INFINITY;
        for k in 1..=n {
            let inc = sim.imu_interval(k as f64 / rate_hz);
            sd.step(&inc).unwrap();
            if k % (rate_hz as u64) == 0 || k == n {
                let truth = sim.truth();
                let est = sd.state();
                let tp = truth.position();
                let e = NavErrors {
                    horizontal_m: great_circle_angle(&tp.n_eb_e, &est.position().n_eb_e) * 6.4e6,
                    vertical_m: (tp.h - est.h).abs(),
                    attitude_rad: est.c_eb().angle_to(&(truth.c_el * truth.c_lb)),
                };
                worst.horizontal_m = worst.horizontal_m.max(e.horizontal_m);
                worst.vertical_m = worst.vertical_m.max(e.vertical_m);
                worst.attitude_rad = worst.attitude_rad.max(e.attitude_rad);
                let z = tp.n_eb_e.get(2);
                min_dist_to_pole = min_dist_to_pole
                    .min((1.0 - z).max(0.0).sqrt() * 6.4e6 * std::f64::consts::SQRT_2);
            }
        }
        (worst, min_dist_to_pole)
    }

    fn check(e: &NavErrors, what: &str) {
        println!(
            "{what}: worst horizontal {:.3e} m, vertical {:.3e} m, attitude {:.3e} rad",
            e.horizontal_m, e.vertical_m, e.attitude_rad
        );
        assert!(
            e.horizontal_m < 0.05,
            "{what}: horizontal {} m",
            e.horizontal_m
        );
        assert!(
            e.attitude_rad < 1e-5,
            "{what}: attitude {} rad",
            e.attitude_rad
        );
    }

    /// One hour of turns and accelerations at mid latitude: 1 and 3 deg/s turns, pitch and
    /// roll rates, +-20 m/s^2 vertical and +-2 m/s^2 along-track velocity changes, piecewise
    /// linear inputs with kinks inside IMU intervals.
    fn maneuvering_hour() -> TrajectorySpec {
        let deg = std::f64::consts::PI / 180.0;
        let c = |x: f64, y: f64, z: f64| Profile::Constant(Vector3::new(x, y, z));
        let mut segments = Vec::new();
        for i in 0..6 {
            let s = if i % 2 == 0 { 1.0 } else { -1.0 };
            segments.push(Segment {
                duration: 200.0,
                omega_lb_b: Profile::zero(),
                vdot_eb_b: Profile::zero(),
            });
            segments.push(Segment {
                duration: 90.0,
                omega_lb_b: c(0.0, 0.0, s * deg),
                vdot_eb_b: Profile::zero(),
            });
            segments.push(Segment {
                duration: 5.003,
                omega_lb_b: Profile::zero(),
                vdot_eb_b: c(0.0, 0.0, -20.0 * s),
            });
            segments.push(Segment {
                duration: 30.0,
                omega_lb_b: c(0.3 * s * deg, 0.0, 3.0 * deg),
                vdot_eb_b: c(2.0, 0.0, 0.0),
            });
            segments.push(Segment {
                duration: 5.003,
                omega_lb_b: Profile::zero(),
                vdot_eb_b: c(0.0, 0.0, 20.0 * s),
            });
            segments.push(Segment {
                duration: 20.0,
                omega_lb_b: Profile::PiecewiseLinear {
                    t_s: vec![0.0, 10.0, 20.0],
                    value: vec![
                        Vector3::zeros(),
                        Vector3::new(-0.3 * s * deg, 0.5 * deg, 0.0),
                        Vector3::zeros(),
                    ],
                },
                vdot_eb_b: c(-2.0, 0.0, 0.0),
            });
            segments.push(Segment {
                duration: 249.994,
                omega_lb_b: c(0.0, -0.5 * deg * 10.0 / 249.994, 0.0),
                vdot_eb_b: Profile::zero(),
            });
        }
        let total: f64 = segments.iter().map(|s| s.duration).sum();
        TrajectorySpec {
            position: Position::from_lat_lon(52f64.to_radians(), 179.8f64.to_radians(), 2000.0)
                .unwrap(),
            euler_nb: Euler::from_deg(0.0, 0.0, 60.0),
            v_eb_n: Vector3::new(100.0, 173.2, 0.0),
            wander: 0.4,
            segments,
            duration: total,
        }
    }

    #[test]
    fn maneuvering_hour_reproduces_the_truth() {
        let spec = maneuvering_hour();
        assert!((spec.duration - 3600.0).abs() < 1e-6, "{}", spec.duration);
        let (e, _) = run(spec, 100.0);
        check(&e, "maneuvering 1 h");
    }

    #[test]
    fn over_the_north_pole_reproduces_the_truth() {
        let s = builtin::load("north-pole").unwrap().unwrap();
        assert!(s.trajectory.duration >= 3600.0);
        let (e, closest) = run(s.trajectory, 100.0);
        check(&e, "over the North Pole");
        // It really flew over the pole (checked once a second at 100 m/s).
        assert!(closest < 100.0, "closest approach {closest} m");
    }
}

mod closed_form {
    //! The trajectory simulator alone against closed-form cases.
    use aidnav_core::earth::{Ellipsoid, OMEGA_IE, normal_gravity};
    use aidnav_core::frames::{E, Vec3};
    use aidnav_core::nvector::{Position, great_circle_angle};
    use aidnav_core::rotation::Euler;
    use aidnav_core::sim::trajectory::{TrajectorySimulator, TrajectorySpec};
    use nalgebra::Vector3;

    fn spec(
        lat_deg: f64,
        lon_deg: f64,
        h: f64,
        v_n: Vector3<f64>,
        heading_deg: f64,
        duration: f64,
    ) -> TrajectorySpec {
        TrajectorySpec {
            position: Position::from_lat_lon(lat_deg.to_radians(), lon_deg.to_radians(), h)
                .unwrap(),
            euler_nb: Euler::from_deg(4.0, -7.0, heading_deg),
            v_eb_n: v_n,
            wander: 0.3,
            segments: Vec::new(),
            duration,
        }
    }

    #[test]
    fn stationary_imu_reads_earth_rate_and_normal_gravity() {
        for lat in [0.0f64, 45.0, 90.0, -90.0, 33.3] {
            let s = spec(lat, 170.0, 250.0, Vector3::zeros(), 20.0, 10.0);
            let mut sim = TrajectorySimulator::new(s, 1e-3);
            for k in 1..=100 {
                let inc = sim.imu_interval(k as f64 * 0.01);
                let truth = sim.truth();
                let c_be = (truth.c_el * truth.c_lb).transpose();
                let omega_want = c_be * Vec3::<E>::new(0.0, 0.0, OMEGA_IE);
                let omega = inc.dtheta_ib_b * (1.0 / inc.dt);
                let rel = (omega - omega_want).norm() / OMEGA_IE;
                assert!(rel < 1e-12, "lat {lat}: omega relative error {rel:e}");
                let gamma = normal_gravity(f64::to_radians(lat).sin(), 250.0);
                let f = inc.dv_ib_b * (1.0 / inc.dt);
                let rel = (f.norm() - gamma).abs() / gamma;
                assert!(rel < 1e-12, "lat {lat}: |f| relative error {rel:e}");
                // f points up: minus the gravity direction, along the ellipsoid normal.
                let f_e = (truth.c_el * truth.c_lb) * f;
                let up = truth.position().n_eb_e;
                assert!((f_e * (1.0 / gamma) - up).norm() < 1e-12);
            }
        }
    }

    fn circumnavigate(spec: TrajectorySpec, substep: f64) -> (f64, f64) {
        let start = spec.position;
        let duration = spec.duration;
        let mut sim = TrajectorySimulator::new(spec, substep);
        let mut worst_dh: f64 = 0.0;
        let steps = 2000;
        for k in 1..=steps {
            sim.advance_to(duration * k as f64 / steps as f64);
            worst_dh = worst_dh.max((sim.truth().h - start.h).abs());
        }
        let end = sim.truth().position();
        let miss = great_circle_angle(&end.n_eb_e, &start.n_eb_e) * 6.4e6;
        (worst_dh, miss)
    }

    #[test]
    fn circumnavigation_along_the_equator_keeps_height_and_closes() {
        let (a, h, v) = (Ellipsoid::WGS84.a, 10_000.0, 250.0);
        let duration = 2.0 * std::f64::consts::PI * (a + h) / v;
        let (dh, miss) = circumnavigate(
            spec(0.0, 0.0, h, Vector3::new(0.0, v, 0.0), 90.0, duration),
            0.05,
        );
        println!("equator: worst height change {dh:.3e} m, miss {miss:.3e} m");
        assert!(dh < 1e-3, "height changed by {dh} m");
        assert!(miss < 0.01, "missed the start by {miss} m");
    }

    #[test]
    fn circumnavigation_over_both_poles_keeps_height_and_closes() {
        // Along a meridian: the path is the meridian ellipse offset by h; its length is
        // the integral of (R_N(lat) + h) over a full turn of latitude, computed here with the
        // trapezoid rule (exponentially convergent for this smooth periodic integrand).
        let (h, v) = (10_000.0, 250.0);
        let n = 20_000;
        let ell = Ellipsoid::WGS84;
        let perimeter: f64 = (0..n)
            .map(|i| {
                let lat = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
                (ell.radii(lat.sin()).meridian + h) * 2.0 * std::f64::consts::PI / n as f64
            })
            .sum();
        let duration = perimeter / v;
        let (dh, miss) = circumnavigate(
            spec(10.0, -170.0, h, Vector3::new(v, 0.0, 0.0), 0.0, duration),
            0.05,
        );
        println!("over both poles: worst height change {dh:.3e} m, miss {miss:.3e} m");
        assert!(dh < 1e-3, "height changed by {dh} m");
        assert!(miss < 0.01, "missed the start by {miss} m");
    }
}

mod statistics {
    //! Long seeded records: white noise sigma, Allan deviation at tau = 1 s, Gauss-Markov
    //! correlation time and sigma, each within 5 % of its parameter.
    use aidnav_core::frames::Vec3;
    use aidnav_core::sim::sensors::{ImuModel, ImuSimulator, TriadErrors, rng};
    use aidnav_core::strapdown::ImuIncrement;

    fn zero_inc(dt: f64) -> ImuIncrement {
        ImuIncrement {
            dtheta_ib_b: Vec3::zeros(),
            dv_ib_b: Vec3::zeros(),
            dt,
        }
    }

    /// Non-overlapping Allan deviation at cluster length `m` samples of rate samples `y`.
    fn allan(y: &[f64], m: usize) -> f64 {
        let means: Vec<f64> = y
            .chunks_exact(m)
            .map(|c| c.iter().sum::<f64>() / m as f64)
            .collect();
        let avar = means.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum::<f64>()
            / (2.0 * (means.len() - 1) as f64);
        avar.sqrt()
    }

    fn std(x: &[f64]) -> f64 {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
    }

    fn within(got: f64, want: f64, what: &str) {
        let rel = (got - want).abs() / want;
        println!("{what}: {got:.6e} vs {want:.6e} ({:.2} %)", rel * 100.0);
        assert!(rel < 0.05, "{what}: {got} vs {want}");
    }

    #[test]
    fn imu_white_noise_allan_deviation_at_one_second() {
        // ARW 0.1 deg/sqrt(h) and VRW 0.04 m/s/sqrt(h) at 100 Hz for 10^4 s.
        let arw = 0.1f64.to_radians() / 60.0; // rad/sqrt(s)
        let vrw = 0.04 / 60.0; // m/s/sqrt(s)
        let model = ImuModel {
            gyro: TriadErrors {
                white: arw,
                ..TriadErrors::none()
            },
            accel: TriadErrors {
                white: vrw,
                ..TriadErrors::none()
            },
        };
        let mut imu = ImuSimulator::new(model, rng(7, 0));
        let dt = 0.01;
        let n = 1_000_000;
        let (mut gx, mut az) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            let y = imu.corrupt(&zero_inc(dt));
            gx.push(y.dtheta_ib_b.get(0) / dt);
            az.push(y.dv_ib_b.get(2) / dt);
        }
        // Angle/velocity random walk N: sigma_Allan(tau) = N / sqrt(tau).
        within(allan(&gx, 100), arw, "gyro Allan deviation at 1 s [rad/s]");
        within(allan(&az, 100), vrw, "accel Allan deviation at 1 s [m/s^2]");
        // And the per-sample sigma of the increments: N sqrt(dt).
        let inc: Vec<f64> = gx.iter().map(|r| r * dt).collect();
        within(std(&inc), arw * dt.sqrt(), "gyro increment sigma [rad]");
    }

    #[test]
    fn gauss_markov_bias_has_its_sigma_and_correlation_time() {
        let tau = 10.0;
        let sigma = 1e-5;
        let model = ImuModel {
            gyro: TriadErrors {
                gm_sigma: sigma,
                gm_tau: tau,
                ..TriadErrors::none()
            },
            accel: TriadErrors::none(),
        };
        let mut imu = ImuSimulator::new(model, rng(11, 0));
        // Sampled at dt = 1 s for 10^6 s: 10^5 correlation times.
        let n = 1_000_000;
        let mut b = Vec::with_capacity(n);
        for _ in 0..n {
            imu.corrupt(&zero_inc(1.0));
            b.push(imu.gm_biases().0.x);
        }
        within(std(&b), sigma, "Gauss-Markov sigma");
        let m = b.iter().sum::<f64>() / n as f64;
        let var = b.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64;
        let lag = tau as usize;
        let acf = b
            .windows(lag + 1)
            .map(|w| (w[0] - m) * (w[lag] - m))
            .sum::<f64>()
            / ((n - lag) as f64 * var);
        // rho(lag) = exp(-lag / tau): the correlation time is -lag / ln(rho).
        within(
            -(lag as f64) / acf.ln(),
            tau,
            "Gauss-Markov correlation time [s]",
        );
    }
}

const BASE: &str = r#"
seed = 1
duration_s = 200.0
[initial]
lat_deg = 89.99
lon_deg = 179.99
h_m = -20.0
roll_deg = 0.0
pitch_deg = 0.0
heading_deg = 45.0
v_n_mps = [0.0, 0.0, 0.0]
[imu]
rate_hz = 10.0
"#;

mod aiding_and_timing {
    use super::{BASE, parse, simulate};
    use aidnav_core::dataset::records::{MeasValue, Record};
    use aidnav_core::frames::Vec3;
    use aidnav_core::nvector::{Position, c_en_from_n};

    /// A depth sensor of sigma 0.1 m with the given timing table.
    fn depth(name: &str, timing: &str) -> String {
        format!(
            "[[sensor]]\nname = \"{name}\"\nkind = \"depth\"\nsigma_m = 0.1\ntiming = {timing}\n"
        )
    }

    fn times_of(records: &[Record], sensor: u16) -> Vec<f64> {
        records
            .iter()
            .filter_map(|r| match r {
                Record::Measurement(m) if m.sensor == sensor => Some(m.t),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn three_kinds_of_timing_give_exactly_the_requested_times() {
        let text = format!(
            "{BASE}
{}{}{}{}",
            depth("a", "{ rate_hz = 3.0, start_s = 0.5 }"),
            depth(
                "b",
                "{ intervals = [{ start_s = 0.0, end_s = 2.0, rate_hz = 2.0 }, \
                 { start_s = 2.0, end_s = 150.0, rate_hz = 0.0 }, \
                 { start_s = 150.0, end_s = 151.0, rate_hz = 4.0 }] }"
            ),
            depth("c", "{ times_s = [0.0, 0.05, 12.345678, 199.99, 200.0] }"),
            depth(
                "d",
                "{ intervals = [{ start_s = 0.0, end_s = 200.0, rate_hz = 0.0 }] }"
            ),
        );
        let s = parse(&text).unwrap();
        let recs = simulate(&s);
        let a = times_of(&recs, 0);
        assert_eq!(a.len(), 599);
        for (k, t) in a.iter().enumerate() {
            assert_eq!(*t, 0.5 + k as f64 / 3.0);
        }
        assert_eq!(
            times_of(&recs, 1),
            vec![0.0, 0.5, 1.0, 1.5, 150.0, 150.25, 150.5, 150.75]
        );
        assert_eq!(
            times_of(&recs, 2),
            vec![0.0, 0.05, 12.345678, 199.99, 200.0]
        );
        assert!(
            times_of(&recs, 3).is_empty(),
            "a dropout produces no measurement"
        );
        // The stream is in time order.
        assert!(recs.windows(2).all(|w| w[0].t() <= w[1].t()));
    }

    #[test]
    fn measurement_noise_has_its_sigma_and_carries_it() {
        let text = format!(
            "{BASE}
[[sensor]]
name = \"fix\"
kind = \"position\"
sigma_m = 2.5
timing = {{ rate_hz = 5.0 }}
[[sensor]]
name = \"depth\"
kind = \"depth\"
sigma_m = 0.2
bias_m = {{ t_s = [0.0, 10000.0], value = [0.0, 1.0] }}
timing = {{ rate_hz = 5.0 }}
"
        )
        .replace(
            "duration_s = 200.0\n",
            "duration_s = 20000.0\nmax_substep_s = 0.1\n",
        );
        let s = parse(&text).unwrap();
        let recs = simulate(&s);
        // Truth: at rest (the vehicle does not move), so the true position is the initial one.
        let truth = s.trajectory.position;
        let c_en = c_en_from_n(&truth.n_eb_e);
        let (mut north, mut depth_early, mut depth_late) = (Vec::new(), Vec::new(), Vec::new());
        for r in &recs {
            if let Record::Measurement(m) = r {
                match m.value {
                    MeasValue::Position {
                        n_e,
                        h,
                        sigma_horizontal_m,
                        ..
                    } => {
                        assert_eq!(sigma_horizontal_m, 2.5);
                        let fix = Position::from_n(n_e, h).unwrap();
                        let d = c_en.transpose() * (fix.ecef() - truth.ecef());
                        north.push(d.get(0));
                    }
                    MeasValue::Depth { depth_m, sigma_m } => {
                        assert_eq!(sigma_m, 0.2);
                        if m.t < 10_000.0 {
                            depth_early.push(depth_m - 20.0)
                        } else {
                            depth_late.push(depth_m - 21.0)
                        }
                    }
                    _ => unreachable!(),
                }
            }
        }
        let std = |x: &[f64]| {
            let m = x.iter().sum::<f64>() / x.len() as f64;
            (
                (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt(),
                m,
            )
        };
        let (sn, mn) = std(&north);
        println!(
            "position north: sigma {sn:.4} m (2.5), mean {mn:.4} m; {} fixes",
            north.len()
        );
        assert!((sn / 2.5 - 1.0).abs() < 0.05 && mn.abs() < 0.05);
        let (se, me) = std(&depth_early);
        let (sl, ml) = std(&depth_late);
        println!("depth: sigma {se:.4}/{sl:.4} m (0.2), mean {me:.4}/{ml:.4} m (bias 0 then 1 m)");
        assert!((se / 0.2 - 1.0).abs() < 0.05 && (sl / 0.2 - 1.0).abs() < 0.05);
        assert!(me.abs() < 0.01 && ml.abs() < 0.01);
        let _ = Vec3::<aidnav_core::frames::N>::zeros();
    }
}

mod bad_input {
    use super::{BASE, parse};

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn errors_name_file_line_and_key() {
        let cases: &[(&str, &str, &str)] = &[
            // (change, expected line:key, expected text)
            (
                "[[segment]]\nduration_s = -5.0\n",
                "test.toml:15: `segment[0].duration_s`",
                "must be > 0",
            ),
            (
                "[[sensor]]\nname = \"x\"\nkind = \"depth\"\nsigma_m = -1.0\ntiming = { rate_hz = 1.0 }\n",
                "test.toml:17: `sensor[0].sigma_m`",
                "must be > 0",
            ),
            // Issue 14: what the estimator would refuse, refused at its line and key.
            (
                "[[sensor]]\nname = \"x\"\nkind = \"depth\"\nsigma_m = 0.0\ntiming = { rate_hz = 1.0 }\n",
                "test.toml:17: `sensor[0].sigma_m`",
                "the estimator refuses a measurement with a sigma <= 0",
            ),
            (
                "[[sensor]]\nname = \"x\"\nkind = \"depth\"\nsigma_m = 1.0\nlever_arm_b_m = [0.0, 1e9, 0.0]\ntiming = { rate_hz = 1.0 }\n",
                "test.toml:18: `sensor[0].lever_arm_b_m`",
                "more than 1000 m",
            ),
            (
                "[[sensor]]\nname = \"x\"\nkind = \"position\"\nsigma_m = 1.0\ngm_sigma_m = 1.0\ngm_tau_s = 0.0\ntiming = { rate_hz = 1.0 }\n",
                "test.toml:19: `sensor[0].gm_tau_s`",
                "must be > 0",
            ),
            (
                "[[sensor]]\nname = \"x\"\nspec = \"no-such-sensor\"\n",
                "test.toml:16: `sensor[0].spec`",
                "no sensor specification named `no-such-sensor`",
            ),
            (
                "[[sensor]]\nname = \"x\"\nkind = \"sonar\"\nsigma_m = 1.0\ntiming = { rate_hz = 1.0 }\n",
                "test.toml:16: `sensor[0].kind`",
                "unknown sensor kind `sonar`",
            ),
            (
                "[[sensor]]\nname = \"x\"\nkind = \"depth\"\nsigma_m = 1.0\nbottom_lock_loss_s = [[1.0, 2.0]]\ntiming = { rate_hz = 1.0 }\n",
                "test.toml:18: `sensor[0].bottom_lock_loss_s`",
                "does not apply to a depth sensor",
            ),
            (
                "typo_key = 3\n",
                "test.toml:14: `typo_key`",
                "unknown field `typo_key`",
            ),
            (
                "[[sensor]]\nname = \"x\"\nkind = \"depth\"\ntiming = { rate_hz = 1.0 }\n",
                "`sensor[0].sigma_m`",
                "is required for a depth sensor",
            ),
            (
                "[[sensor]]\nname = \"x\"\nkind = \"depth\"\nsigma_m = 1.0\ntiming = { intervals = [{ start_s = 5.0, end_s = 1.0, rate_hz = 1.0 }] }\n",
                "test.toml:18: `sensor[0].timing`",
                "start < end",
            ),
        ];
        for (change, at, text) in cases {
            let e = err(&format!("{BASE}{change}"));
            println!("{e}");
            assert!(
                e.contains(at) && e.contains(text),
                "for\n{change}\ngot: {e}\nwant: {at} ... {text}"
            );
        }
    }

    #[test]
    fn physically_impossible_initial_values() {
        let e = err(&BASE.replace("lat_deg = 89.99", "lat_deg = 91.0"));
        assert!(
            e.contains("test.toml:5: `initial.lat_deg`: must be within [-90, 90]"),
            "{e}"
        );
        let e = err(&BASE.replace("h_m = -20.0", "h_m = -2e6"));
        assert!(e.contains("`initial.h_m`"), "{e}");
        // A rate that would exceed memory: 9 kHz for 10^6 s.
        let e = err(&format!(
            "{}[[sensor]]\nname = \"x\"\nkind = \"depth\"\nsigma_m = 1.0\ntiming = {{ rate_hz = 9000.0 }}\n",
            BASE.replace("duration_s = 200.0", "duration_s = 1e6")
        ));
        assert!(
            e.contains("test.toml:1: `duration_s`") && e.contains("more than 1e9"),
            "{e}"
        );
        let e = err(&BASE.replace("seed = 1\n", ""));
        assert!(e.contains("missing field `seed`"), "{e}");
        let e = err(&BASE.replace("rate_hz = 10.0", "rate_hz = -1.0"));
        assert!(e.contains("`imu.rate_hz`: must be > 0"), "{e}");
        let e = err(&format!(
            "{BASE}[[sensor]]\nname = \"x\"\nkind = \"depth\"\nsigma_m = 1.0\ntiming = {{ rate_hz = 1.0 }}\n[[sensor]]\nname = \"x\"\nkind = \"zupt\"\nsigma_mps = 1.0\ntiming = {{ rate_hz = 1.0 }}\n"
        ));
        assert!(
            e.contains("`sensor[1].name`: `x` is used by an earlier sensor"),
            "{e}"
        );
    }
}

/// Where the car's turn rate steps (the left turn from 80 s to 89 s), the truth that the
/// sensors are sampled from is the left limit: at 80 s the rate of the straight before, at
/// 89 s the turn's, equal to the IMU increment that ends there. With the right limit the
/// odometer and the GNSS at those instants saw the turn's `omega x l` while the IMU had not
/// turned (measured before the mend: 12 of 30 Monte Carlo runs had an odometer NIS above 9 at
/// exactly 80 s, and 31 odometer fixes gated against 14 expected).
#[test]
fn the_truth_at_a_rate_step_is_what_the_imu_measured_up_to_it() {
    use aidnav_core::sim::trajectory::TrajectorySimulator;
    let s = builtin::load("car-gnss").unwrap().unwrap();
    let mut sim = TrajectorySimulator::new(s.trajectory.clone(), s.max_substep_s);
    for (t, turning) in [(80.0, false), (89.0, true)] {
        sim.imu_interval(t - 0.01);
        let inc = sim.imu_interval(t);
        let measured = inc.dtheta_ib_b.into_vector() / inc.dt;
        let truth = sim.truth();
        let diff = (truth.omega_ib_b.into_vector() - measured).norm();
        let yaw = truth.omega_lb_b.into_vector().z.to_degrees();
        println!("at {t} s: truth yaw rate {yaw:.3} deg/s, |truth - IMU| {diff:.2e} rad/s");
        assert!(diff < 1e-6, "at {t} s: {diff} rad/s");
        assert!((yaw.abs() > 9.9) == turning, "at {t} s: {yaw} deg/s");
    }
}
