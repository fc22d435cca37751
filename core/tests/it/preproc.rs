//! Preprocessing on simulated data whose wild points, units and timing are known exactly.

use crate::common::{simulate, try_parse as parse};
use aidnav_core::dataset::DatasetHeader;
use aidnav_core::dataset::records::{MeasValue, Record};
use aidnav_core::preproc::{PreprocConfig, parse_config, preprocess};

/// The ready-made `usbl-wild-points` scenario: USBL at 1 Hz with wild points at 60, 170 and
/// 171 s, DVL, depth.
fn data() -> (DatasetHeader, Vec<Record>) {
    let text = aidnav_core::sim::builtin::scenario("usbl-wild-points")
        .unwrap()
        .1;
    let sc = parse(text).unwrap();
    let recs = simulate(&sc);
    let header = sc.dataset_header(Some(text));
    (header, recs)
}

fn cfg(text: &str) -> PreprocConfig {
    parse_config(text, "test.toml").unwrap()
}

fn meas(recs: &[Record], sensor: u16) -> Vec<(f64, MeasValue)> {
    recs.iter()
        .filter_map(|r| match r {
            Record::Measurement(m) if m.sensor == sensor => Some((m.t, m.value)),
            _ => None,
        })
        .collect()
}

#[test]
fn wild_points_are_removed_exactly_and_each_is_listed() {
    let (h, recs) = data();
    let (_, out, rep) = preprocess(
        &h,
        recs.clone(),
        &cfg("[[sensor]]\nname = \"usbl\"\nwild_points = { window = 11, threshold = 5.0 }\n"),
    )
    .unwrap();
    let removed: Vec<f64> = rep.changes.iter().map(|c| c.t).collect();
    println!("removed USBL fixes at {removed:?}; {}", rep.steps[0]);
    // The first fixes at or after 60, 170 and 171 s: exactly those, nothing else.
    assert_eq!(removed.len(), 3, "{:?}", rep.changes);
    for (got, want) in removed.iter().zip([60.0, 170.0, 171.0]) {
        assert!((got - want).abs() < 1.0 + 1e-9, "{got} vs {want}");
    }
    // Nothing dropped that is not listed.
    assert_eq!(recs.len() - out.len(), rep.changes.len());
    assert!(
        rep.steps[0].contains("3 of 301 removed"),
        "{}",
        rep.steps[0]
    );
}

#[test]
fn units_offsets_misalignment_lever_arms_and_decimation_do_what_they_say() {
    let (h, recs) = data();
    let text = r#"
[imu]
decimate = 4
misalignment_deg = [0.0, 0.0, 90.0]
[[sensor]]
name = "depth"
unit = "ft"
time_offset_s = 0.25
[[sensor]]
name = "dvl"
misalignment_deg = [0.0, 0.0, 10.0]
[[sensor]]
name = "usbl"
lever_arm_b_m = [1.0, -0.5, 0.25]
min_interval_s = 2.0
"#;
    let (h2, out, rep) = preprocess(&h, recs.clone(), &cfg(text)).unwrap();
    for s in &rep.steps {
        println!("{s}");
    }
    assert_eq!(rep.steps.len(), 7);
    // Units and offsets: depth x 0.3048 and 0.25 s later.
    let (d0, d1) = (meas(&recs, 2), meas(&out, 2));
    assert_eq!(d0.len(), d1.len());
    for ((t0, v0), (t1, v1)) in d0.iter().zip(&d1) {
        assert!((t1 - t0 - 0.25).abs() < 1e-12);
        let (
            MeasValue::Depth {
                depth_m: a,
                sigma_m: sa,
            },
            MeasValue::Depth {
                depth_m: b,
                sigma_m: sb,
            },
        ) = (v0, v1)
        else {
            panic!()
        };
        assert!((b - a * 0.3048).abs() < 1e-12 && (sb - sa * 0.3048).abs() < 1e-15);
    }
    // DVL rotated by 10 deg about z.
    let (v0, v1) = (meas(&recs, 1), meas(&out, 1));
    let c = aidnav_core::rotation::Euler::from_deg(0.0, 0.0, 10.0).to_dcm();
    for ((_, a), (_, b)) in v0.iter().zip(&v1) {
        let (MeasValue::Dvl { v_b: a, .. }, MeasValue::Dvl { v_b: b, .. }) = (a, b) else {
            panic!()
        };
        assert!((c * a - b).norm() < 1e-12);
    }
    // Lever arm in the header and in the stored scenario.
    assert_eq!(h2.sensors[0].lever_arm_b.as_slice(), &[1.0, -0.5, 0.25]);
    let sc = aidnav_core::sim::scenario::Scenario::parse(
        aidnav_core::sim::scenario::Source::new("stored", h2.scenario_toml.as_deref().unwrap()),
        &aidnav_core::sim::builtin::sensor_spec,
    )
    .unwrap();
    assert_eq!(
        sc.sensors[0].info.lever_arm_b.as_slice(),
        &[1.0, -0.5, 0.25]
    );
    // USBL decimated to 2 s: every removed fix listed.
    let (u0, u1) = (meas(&recs, 0).len(), meas(&out, 0).len());
    assert_eq!(u1, u0.div_ceil(2));
    let listed = rep.changes.iter().filter(|c| c.stream == "usbl").count();
    assert_eq!(u0 - u1, listed);
    // IMU: a quarter of the samples, the same total increments (rotated by 90 deg about z:
    // body x = IMU -y ... i.e. c_bi * v).
    let imu = |r: &[Record]| -> (usize, nalgebra::Vector3<f64>, f64) {
        r.iter().fold(
            (0, nalgebra::Vector3::zeros(), 0.0),
            |(n, v, t), r| match r {
                Record::Imu(s) => (n + 1, v + s.inc.dv_ib_b.vector(), t + s.inc.dt),
                _ => (n, v, t),
            },
        )
    };
    let ((n0, s0, t0), (n1, s1, t1)) = (imu(&recs), imu(&out));
    assert_eq!(n1, n0.div_ceil(4));
    assert!((t1 - t0).abs() < 1e-9);
    let c_bi = aidnav_core::rotation::Euler::from_deg(0.0, 0.0, 90.0).to_dcm();
    assert!((c_bi * s0 - s1).norm() < 1e-9 * s0.norm());
    assert_eq!(h2.imu_rate_hz, 25.0);
    // Time order kept.
    assert!(out.windows(2).all(|w| w[0].t() <= w[1].t()));
}

#[test]
fn an_imu_spike_is_replaced_and_listed() {
    let (h, mut recs) = data();
    let k = recs
        .iter()
        .position(|r| matches!(r, Record::Imu(s) if s.t > 100.0))
        .unwrap();
    let Record::Imu(s) = &mut recs[k] else {
        unreachable!()
    };
    let t_spike = s.t;
    let mut d = s.inc.dtheta_ib_b.into_vector();
    d.y += 0.05; // 5 rad/s for one 10 ms sample
    s.inc.dtheta_ib_b = aidnav_core::frames::Vec3::from_vector(d);
    let (_, out, rep) = preprocess(
        &h,
        recs.clone(),
        &cfg("[imu]\nwild_points = { window = 21, threshold = 10.0 }\n"),
    )
    .unwrap();
    println!("{}", rep.steps[0]);
    assert_eq!(
        rep.changes.len(),
        1,
        "{:?}",
        &rep.changes[..rep.changes.len().min(5)]
    );
    assert_eq!(rep.changes[0].t, t_spike);
    assert!(
        rep.changes[0].why.contains("gyro y"),
        "{}",
        rep.changes[0].why
    );
    assert_eq!(out.len(), recs.len());
    let Record::Imu(fixed) = &out[k] else {
        panic!()
    };
    assert!(fixed.inc.dtheta_ib_b.get(1).abs() < 1e-3);
}

#[test]
fn configuration_errors_name_the_field_or_line() {
    let (h, recs) = data();
    let e = preprocess(&h, recs.clone(), &cfg("[[sensor]]\nname = \"gps\"\n")).unwrap_err();
    assert_eq!(e.field, "sensor[0].name");
    assert!(e.what.contains("usbl, dvl, depth"), "{e}");
    let e = preprocess(
        &h,
        recs.clone(),
        &cfg("[[sensor]]\nname = \"dvl\"\nunit = \"ft\"\n"),
    )
    .unwrap_err();
    assert_eq!(e.field, "sensor `dvl`.unit");
    let e = preprocess(
        &h,
        recs.clone(),
        &cfg("[[sensor]]\nname = \"depth\"\nwild_points = { window = 4 }\n"),
    )
    .unwrap_err();
    assert_eq!(e.field, "sensor `depth`.wild_points.window");
    let e = parse_config("[imu]\ndecimate = 2\nspeed = 3\n", "p.toml").unwrap_err();
    assert_eq!(e.field, "p.toml:3", "{e}");
    assert!(e.what.contains("speed"), "{e}");
}
