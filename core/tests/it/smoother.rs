//! The smoother against closed-form answers.

use aidnav_core::smoother::rts_step;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

/// A linear-Gaussian problem where the smoothed answer is a batch weighted least-squares
/// solution: constant velocity, `x = [p, v]`, position measured at every epoch, prior on x0.
/// A feedback Kalman filter (the error state is zero after every correction, as in the INS
/// filter) plus `rts_step` with the fed-back corrections must match the batch solution
/// (means and covariances) to 1e-9.
#[test]
fn feedback_rts_matches_batch_least_squares() {
    let n_ep = 25;
    let dt: f64 = 0.7;
    let q = 0.3;
    let r = 0.5;
    let phi = Matrix2::new(1.0, dt, 0.0, 1.0);
    let qd = Matrix2::new(dt.powi(3) / 3.0, dt * dt / 2.0, dt * dt / 2.0, dt) * q;
    let h = nalgebra::RowVector2::new(1.0, 0.0);
    let m0 = Vector2::new(1.0, -0.5);
    let p0 = Matrix2::new(4.0, 0.3, 0.3, 1.0);
    // Deterministic "measurements" (any values will do for an exact comparison).
    let z: Vec<f64> = (0..n_ep)
        .map(|k| 1.0 - 0.4 * k as f64 * dt + 0.8 * (1.3 * k as f64).sin())
        .collect();

    // Forward: feedback filter, total state x, corrections c_k.
    let mut x = m0;
    let mut p = p0;
    let mut x_plus = Vec::new();
    let mut p_plus = Vec::new();
    let mut p_minus = vec![Matrix2::zeros()];
    let mut c = Vec::new();
    for (k, zk) in z.iter().enumerate() {
        if k > 0 {
            x = phi * x;
            p = phi * p * phi.transpose() + qd;
            p_minus.push(p);
        }
        let s = (h * p * h.transpose())[(0, 0)] + r;
        let kg = p * h.transpose() / s;
        let dx = kg * (zk - (h * x)[(0, 0)]);
        x += dx;
        let ikh = Matrix2::identity() - kg * h;
        p = ikh * p * ikh.transpose() + kg * r * kg.transpose();
        c.push(dx);
        x_plus.push(x);
        p_plus.push(p);
    }
    // Backward: ds_N = 0, Ps_N = P+_N.
    let d = |m: &Matrix2<f64>| DMatrix::from_column_slice(2, 2, m.as_slice());
    let dv = |v: &Vector2<f64>| DVector::from_column_slice(v.as_slice());
    let mut ds = DVector::zeros(2);
    let mut ps = d(&p_plus[n_ep - 1]);
    let mut smoothed = vec![(x_plus[n_ep - 1], p_plus[n_ep - 1]); n_ep];
    for k in (0..n_ep - 1).rev() {
        let ahead = &ds + dv(&c[k + 1]);
        let (ds_k, ps_k) =
            rts_step(&d(&p_plus[k]), &d(&phi), &d(&p_minus[k + 1]), &ahead, &ps).unwrap();
        smoothed[k] = (
            x_plus[k] + Vector2::new(ds_k[0], ds_k[1]),
            Matrix2::from_column_slice(ps_k.as_slice()),
        );
        ds = ds_k;
        ps = ps_k;
    }

    // Batch: minimise |x0 - m0|^2_P0 + sum |x_{k+1} - Phi x_k|^2_Q + sum |z_k - H x_k|^2_R.
    let m = 2 * n_ep;
    let mut info = DMatrix::<f64>::zeros(m, m);
    let mut b = DVector::<f64>::zeros(m);
    let p0i = p0.try_inverse().unwrap();
    let qi = qd.try_inverse().unwrap();
    let add = |info: &mut DMatrix<f64>, i: usize, j: usize, blk: &Matrix2<f64>| {
        for a in 0..2 {
            for bb in 0..2 {
                info[(2 * i + a, 2 * j + bb)] += blk[(a, bb)];
            }
        }
    };
    add(&mut info, 0, 0, &p0i);
    let b0 = p0i * m0;
    b[0] += b0[0];
    b[1] += b0[1];
    for k in 0..n_ep - 1 {
        add(&mut info, k, k, &(phi.transpose() * qi * phi));
        add(&mut info, k, k + 1, &(-phi.transpose() * qi));
        add(&mut info, k + 1, k, &(-qi * phi));
        add(&mut info, k + 1, k + 1, &qi);
    }
    for k in 0..n_ep {
        let hth = h.transpose() * h / r;
        add(&mut info, k, k, &hth);
        b[2 * k] += z[k] / r;
    }
    let cov = info.clone().try_inverse().unwrap();
    let sol = &cov * &b;
    let mut worst: (f64, f64) = (0.0, 0.0);
    for k in 0..n_ep {
        let (xs, pk) = smoothed[k];
        for a in 0..2 {
            worst.0 = worst
                .0
                .max((xs[a] - sol[2 * k + a]).abs() / (1.0 + sol[2 * k + a].abs()));
            for bb in 0..2 {
                let want = cov[(2 * k + a, 2 * k + bb)];
                worst.1 = worst.1.max((pk[(a, bb)] - want).abs() / (1.0 + want.abs()));
            }
        }
    }
    println!(
        "RTS vs batch least squares: worst mean difference {:.2e}, worst covariance difference {:.2e}",
        worst.0, worst.1
    );
    assert!(worst.0 < 1e-9 && worst.1 < 1e-9, "{worst:?}");
    // And the filter is not the smoother: at the first epoch they differ.
    assert!((x_plus[0] - smoothed[0].0).norm() > 1e-3);
}

/// `Smoother::finish`'s bookkeeping against batch least squares: the log a feedback filter
/// writes for a linear problem in the full error state of a real layout (21 states with
/// additive sensor states): epochs without measurements, one to three corrections at one
/// epoch (the smoother must sum them and take the last one's covariance), a correction at the
/// start, output points at the epochs and between them. The backward pass read from its store
/// must give, at every epoch output, the batch solution's mean (as a correction of the
/// filtered state) and its marginal covariance to 1e-9, and between epochs the documented
/// interpolation of those.
#[test]
fn smoother_finish_matches_batch_least_squares_with_sensor_states_and_several_corrections() {
    finish_against_batch(false);
}

/// The same with resets: after each correction the forward filter goes over to coordinates
/// `G e` of its error (`G` = `attitude_reset` of the correction's attitude part on the
/// attitude block, `M` their product since the last propagation), as the real filter does;
/// it updates with `H M^-1`, logs `P` in the new coordinates with `reset: true` and the next
/// transition as `Phi M^-1`. The physical problem and its batch solution are unchanged, so
/// the smoother's outputs must be the batch solution in the output's coordinates (`M` times
/// the correction, `M Ps M^T`): this checks the backward pass's inverse map of the mean and
/// of the covariance exactly (the Monte Carlo's smoothed start checks it statistically).
#[test]
fn smoother_finish_matches_batch_least_squares_through_attitude_resets() {
    finish_against_batch(true);
}

fn finish_against_batch(reset: bool) {
    use aidnav_core::filter::engine::corrected;
    use aidnav_core::filter::error_state::attitude_reset;
    use aidnav_core::filter::{Filter, FilterConfig, LogEntry, nav_error};
    use aidnav_core::sim::trajectory::TrajectorySimulator;
    use aidnav_core::smoother::Smoother;

    let s = aidnav_core::sim::builtin::load("auv-survey")
        .unwrap()
        .unwrap();
    let cfg = FilterConfig::matching(&s, crate::common::sigmas());
    let start = TrajectorySimulator::new(s.trajectory.clone(), s.max_substep_s)
        .truth()
        .nav_state();
    let filter = Filter::new(start, cfg);
    let layout = filter.layout().clone();
    let n = layout.n();
    assert!(layout.additive().len() > 6, "a layout with sensor states");
    // A fixed pseudo-random stream (xorshift), so the problem is the same every run.
    let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
    let mut rnd = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let epochs = 10;
    let meas_per_epoch = [1, 0, 2, 1, 0, 0, 3, 1, 2, 1];
    let between = [2, 6];
    let mid_epoch = 6;
    let mut x_between = Vec::new();
    let dt = 1.0;
    let p0 = {
        let a = DMatrix::from_fn(n, n, |_, _| 0.2 * rnd());
        &a * a.transpose()
            + DMatrix::from_fn(
                n,
                n,
                |i, j| if i == j { 1.0 + i as f64 * 0.05 } else { 0.0 },
            )
    };
    let phis: Vec<DMatrix<f64>> = (0..epochs)
        .map(|_| DMatrix::identity(n, n) + DMatrix::from_fn(n, n, |_, _| 0.06 * rnd()))
        .collect();
    let qs: Vec<DMatrix<f64>> = (0..epochs)
        .map(|_| {
            DMatrix::from_fn(n, n, |i, j| {
                if i == j {
                    0.01 + 0.04 * (rnd() + 0.5)
                } else {
                    0.0
                }
            })
        })
        .collect();
    // Measurements: (epoch, H, R, z).
    let mut meas = Vec::new();
    for (k, &m) in meas_per_epoch.iter().enumerate() {
        for _ in 0..m {
            let dim = 1 + ((rnd() + 0.5) * 2.99) as usize;
            let h = DMatrix::from_fn(dim, n, |_, _| rnd());
            let r = DMatrix::from_fn(dim, dim, |i, j| {
                if i == j {
                    0.1 + 0.4 * (rnd() + 0.5)
                } else {
                    0.0
                }
            });
            let z = DVector::from_fn(dim, |_, _| 3.0 * rnd());
            meas.push((k, h, r, z));
        }
    }

    // Forward: the feedback filter on the total state x (prior mean zero), logged as the
    // estimator logs it; an output point after each epoch's corrections, and between epochs.
    let t = |k: usize| start.t + k as f64 * dt;
    let nav_at = |time: f64| {
        let mut nav = start;
        nav.t = time;
        nav
    };
    // Each output point gets its own estimates (in the additive states), so that a smoother
    // that pairs a correction with another point's stored state fails.
    let additive = layout.additive();
    let est_for = |j: usize| {
        DVector::from_fn(n, |i, _| {
            if additive.contains(&i) {
                0.01 * (j + 1) as f64 + 1e-3 * i as f64
            } else {
                0.0
            }
        })
    };
    // (time, estimates) of every output point, in forward order.
    let mut outputs: Vec<(f64, DVector<f64>)> = Vec::new();
    let mut sm = Smoother::new(n, t(0), &p0, None).unwrap();
    let mut x = DVector::<f64>::zeros(n);
    // The coordinates of the error since the last propagation (identity without resets), at
    // each epoch's outputs and at the output between corrections.
    let mut mm = DMatrix::<f64>::identity(n, n);
    let mut m_plus = Vec::new();
    let mut m_between = Vec::new();
    let att = layout.att;
    let mut p = p0.clone();
    let mut x_plus = Vec::new();
    let mut x_minus = Vec::new();
    for k in 0..epochs {
        if k > 0 {
            let phi = &phis[k - 1] * mm.clone().try_inverse().unwrap();
            x = &phis[k - 1] * &x;
            p = &phi * &p * phi.transpose() + &qs[k - 1];
            mm = DMatrix::identity(n, n);
            sm.record_entry(&LogEntry::Propagated {
                t: t(k),
                phi,
                p_minus: p.clone(),
            })
            .unwrap();
        }
        x_minus.push(x.clone());
        let mut x_mid = None;
        for (j, (_, h, r, z)) in meas.iter().filter(|m| m.0 == k).enumerate() {
            let m_inv = mm.clone().try_inverse().unwrap();
            let hm = h * &m_inv;
            let s_inv = (&hm * &p * hm.transpose() + r).try_inverse().unwrap();
            let gain = &p * hm.transpose() * s_inv;
            let dx = &gain * (z - h * &x);
            x += &m_inv * &dx;
            let ikh = DMatrix::identity(n, n) - &gain * &hm;
            p = &ikh * &p * ikh.transpose() + &gain * r * gain.transpose();
            if reset {
                let mut g = DMatrix::<f64>::identity(n, n);
                g.view_mut((att.range().start, att.range().start), (3, 3))
                    .copy_from(&attitude_reset(&att.get(&dx)));
                p = &g * &p * g.transpose();
                mm = &g * &mm;
            }
            sm.record_entry(&LogEntry::Corrected {
                t: t(k),
                dx,
                p_plus: p.clone(),
                reset,
            })
            .unwrap();
            // At the epoch with three corrections, an output between the first and the second.
            if k == mid_epoch && j == 0 {
                let est = est_for(outputs.len());
                sm.output_point(&nav_at(t(k)), &est, &p.diagonal(), 0)
                    .unwrap();
                outputs.push((t(k), est));
                x_mid = Some(x.clone());
                m_between.push(mm.clone());
            }
        }
        x_plus.push(x.clone());
        m_plus.push(mm.clone());
        if let Some(xm) = x_mid {
            x_between.push(xm);
        }
        let est = est_for(outputs.len());
        sm.output_point(&nav_at(t(k)), &est, &p.diagonal(), 0)
            .unwrap();
        outputs.push((t(k), est));
        if between.contains(&k) {
            let est = est_for(outputs.len());
            sm.output_point(&nav_at(t(k) + 0.4 * dt), &est, &p.diagonal(), 0)
                .unwrap();
            outputs.push((t(k) + 0.4 * dt, est));
        }
    }
    let mut points = Vec::new();
    sm.finish_with(&layout, &p, |pt| {
        points.push(pt);
        Ok(())
    })
    .unwrap();
    points.reverse();
    assert_eq!(points.len(), outputs.len());
    assert_eq!(points.len(), epochs + between.len() + 1);

    // Batch: minimise |x0|^2_P0 + sum |x_{k+1} - Phi_k x_k|^2_Q_k + sum |z - H x_k|^2_R.
    let m = n * epochs;
    let mut info = DMatrix::<f64>::zeros(m, m);
    let mut b = DVector::<f64>::zeros(m);
    let add = |info: &mut DMatrix<f64>, i: usize, j: usize, blk: &DMatrix<f64>| {
        let mut v = info.view_mut((i * n, j * n), (n, n));
        v += blk;
    };
    add(&mut info, 0, 0, &p0.clone().try_inverse().unwrap());
    for k in 0..epochs - 1 {
        let qi = qs[k].clone().try_inverse().unwrap();
        let phi = &phis[k];
        add(&mut info, k, k, &(phi.transpose() * &qi * phi));
        add(&mut info, k, k + 1, &(-phi.transpose() * &qi));
        add(&mut info, k + 1, k, &(-&qi * phi));
        add(&mut info, k + 1, k + 1, &qi);
    }
    for (k, h, r, z) in &meas {
        let ri = r.clone().try_inverse().unwrap();
        add(&mut info, *k, *k, &(h.transpose() * &ri * h));
        let mut bk = b.rows_mut(k * n, n);
        bk += h.transpose() * &ri * z;
    }
    let cov = info.try_inverse().unwrap();
    let sol = &cov * &b;
    let block = |k: usize| cov.view((k * n, k * n), (n, n)).into_owned();
    let mean = |k: usize| sol.rows(k * n, n).into_owned();

    let rel = |a: &DMatrix<f64>, b: &DMatrix<f64>| (a - b).amax() / (1.0 + b.amax());
    let mut worst: (f64, f64) = (0.0, 0.0);
    let mut check = |i: usize, ds: &DVector<f64>, ps: &DMatrix<f64>| {
        let pt = &points[i];
        let (t_want, est_in) = &outputs[i];
        assert!(
            (pt.t - t_want).abs() < 1e-12,
            "point {i} at {} s, not {t_want} s",
            pt.t
        );
        let (nav, est) = corrected(&layout, &nav_at(*t_want), est_in, ds);
        let e = nav_error(&nav, &pt.nav);
        let nav_diff = e.dp.norm() + e.dv.norm() + e.psi.norm();
        let est_diff = (&pt.est - &est).amax();
        worst.0 = worst.0.max(nav_diff.max(est_diff) / (1.0 + ds.amax()));
        worst.1 = worst.1.max(rel(&pt.p, ps));
    };
    // A correction and a covariance in the coordinates `m`.
    let in_coords =
        |m: &DMatrix<f64>, d: DVector<f64>, c: DMatrix<f64>| (m * d, m * c * m.transpose());
    let mut i = 0;
    for k in 0..epochs {
        let (ds_k, ps_k) = in_coords(&m_plus[k], mean(k) - &x_plus[k], block(k));
        if k == mid_epoch {
            // Between the epoch's corrections: the smoothed state relative to the filter's
            // state after the first one; the same smoothed covariance.
            let (d, c) = in_coords(&m_between[0], mean(k) - &x_between[0], block(k));
            check(i, &d, &c);
            i += 1;
        }
        check(i, &ds_k, &ps_k);
        i += 1;
        if between.contains(&k) {
            // Between epochs: interpolated between ds_k and ds_{k+1} + c_{k+1}, which is the
            // smoothed state of k+1 relative to the filter's prediction there.
            let w = 0.4;
            let ahead = mean(k + 1) - &x_minus[k + 1];
            let ds = &ds_k * (1.0 - w) + &ahead * w;
            let ps = &ps_k * (1.0 - w) + block(k + 1) * w;
            check(i, &ds, &ps);
            i += 1;
        }
    }
    println!(
        "Smoother::finish vs batch least squares ({n} states, {epochs} epochs, {} corrections{}): worst mean difference {:.1e}, worst covariance difference {:.1e}",
        meas.len(),
        if reset { ", attitude resets" } else { "" },
        worst.0,
        worst.1
    );
    assert!(worst.0 < 1e-9 && worst.1 < 1e-9, "{worst:?}");
    // Not a tautology: the smoothed states differ from the filtered ones before the end.
    assert!((mean(0) - &x_plus[0]).amax() > 1e-3);
}

mod paper {
    //! The NavLab paper's smoothing results (section 3.2), on the ready-made scenarios
    //! `paper-fig5`, `paper-fig6` and `paper-sec321` with their own [estimator] settings.
    use aidnav_core::filter::FilterConfig;
    use aidnav_core::filter::settings::{DEFAULT_INITIAL, EstimatorSettings};
    use aidnav_core::montecarlo::harness::{Epoch, RunOptions, RunResult, run_opts};
    use aidnav_core::sim::builtin;
    use aidnav_core::sim::scenario::Source;

    fn run(name: &str, every_s: f64) -> RunResult {
        let s = builtin::load(name).unwrap().unwrap();
        let (file, text) = builtin::scenario(name).unwrap();
        let base = FilterConfig::matching(&s, DEFAULT_INITIAL);
        let st = EstimatorSettings::parse(Source::new(&file, text), &base).unwrap();
        let gate = st.filter.gate_probability.is_some();
        run_opts(
            &s,
            &st.filter,
            s.seed,
            RunOptions {
                gate,
                every_s,
                smooth: true,
                ..RunOptions::default()
            },
        )
        .unwrap()
    }

    fn horizontal(e: &Epoch) -> f64 {
        e.error[0].x.hypot(e.error[0].y)
    }

    /// When Figure 5's north (cross-track: the vehicle heads east) sigma passes 5 m after the
    /// fixes stop [s], from an error budget that shares no code with the filter: in the gap the
    /// cross-track error grows with a constant cross-track velocity error `c` (the DVL's
    /// sideways bias plus the speed times the heading error), known only as well as the fixes
    /// before the gap determine the slope of the track, plus the random walk of the DVL's
    /// noise. A two-state least-squares fit (start position, `c`) to the 125 fixes of 2.5 m
    /// every 4 s in the first 500 s, with the scenario's priors (2 m; 4 mm/s bias and 0.2 deg
    /// heading at 2 m/s), gives the covariance at the gap's start; the crossing is where
    /// `var(p) + 2 T cov(p, c) + T^2 var(c) + q T` reaches 25 m^2 (q: 1 cm/s at 1 Hz). What it
    /// leaves out (the inertial information on heading and on the DVL bias, the gyro drift of
    /// 0.13 m after 3000 s, the DVL's lever arm) moves the crossing by well under 15 %.
    /// What the bar can catch: the 125 fixes set the slope's sigma (1.5 mm/s against a prior of
    /// 8 mm/s), so the crossing mostly checks that the fixes before the gap are weighted and
    /// counted right and that the cross-track error then grows linearly (fix sigma 2 m or 3 m
    /// instead of 2.5 m, or half the fixes lost, move the budget outside the band); it hardly
    /// sees the DVL's or the heading's priors (the other Figure 5 checks and the Monte Carlo
    /// tests do).
    fn figure_5_crossing_budget() -> f64 {
        let (sigma_fix, sigma_p0, speed) = (2.5f64, 2.0f64, 2.0f64);
        let sigma_c0 = 0.004f64.hypot(speed * 0.2f64.to_radians());
        // The DVL noise integrated into position: (1 cm/s)^2 times the 1 s between pings [m^2/s].
        let q = 0.01f64.powi(2) * 1.0;
        let fixes: Vec<f64> = (0..125).map(|k| 4.0 * k as f64).collect();
        // Information matrix of (p0, c), then its inverse.
        let w = sigma_fix.powi(-2);
        let a = sigma_p0.powi(-2) + w * fixes.len() as f64;
        let b = w * fixes.iter().sum::<f64>();
        let d = sigma_c0.powi(-2) + w * fixes.iter().map(|t| t * t).sum::<f64>();
        let det = a * d - b * b;
        let (p00, p0c, pcc) = (d / det, -b / det, a / det);
        // At the gap's start, t = 500 s: p = p0 + 500 c.
        let (pp, pc) = (p00 + 1000.0 * p0c + 250_000.0 * pcc, p0c + 500.0 * pcc);
        (0..7200)
            .map(f64::from)
            .find(|t| pp + 2.0 * t * pc + t * t * pcc + q * t >= 25.0)
            .expect("the budget passes 5 m")
    }

    /// Figure 5: 2 h without fixes between 500 s and 7700 s; L's x axis is north (wander 0).
    #[test]
    fn figure_5_smoother_sigma_peaks_mid_gap_and_stays_below_5_m() {
        let r = run("paper-fig5", 10.0);
        let (gap0, gap1) = (500.0, 7700.0);
        let in_gap = |e: &&Epoch| e.t > gap0 && e.t < gap1;
        let (peak, t_peak) = r
            .smoothed
            .iter()
            .filter(in_gap)
            .map(|e| (e.sigma[0].x, e.t))
            .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
        let filter_crosses = r
            .epochs
            .iter()
            .filter(in_gap)
            .find(|e| e.sigma[0].x > 5.0)
            .map(|e| e.t - gap0);
        let filter_at_end_of_gap = r.epochs.iter().rfind(|e| in_gap(e)).unwrap().sigma[0].x;
        let after = r.epochs.iter().find(|e| e.t > gap1 + 60.0).unwrap().sigma[0].x;
        let mid = 0.5 * (gap0 + gap1);
        println!(
            "Figure 5: filter north sigma passes 5 m {filter_crosses:?} s into the gap, reaches {filter_at_end_of_gap:.2} m, then {after:.2} m after the fixes return; smoother peak {peak:.3} m at {t_peak} s (gap midpoint {mid} s)"
        );
        assert!(
            (t_peak - mid).abs() <= 0.15 * (gap1 - gap0),
            "smoother peak at {t_peak} s"
        );
        assert!(
            r.smoothed.iter().filter(in_gap).all(|e| e.sigma[0].x < 5.0),
            "smoother above 5 m in the gap"
        );
        let c = filter_crosses.expect("the filter's north sigma passes 5 m in the gap");
        let budget = figure_5_crossing_budget();
        println!("Figure 5: the error budget has the north sigma pass 5 m {budget} s into the gap");
        assert!(
            (c - budget).abs() <= 0.15 * budget,
            "the filter passes 5 m {c} s into the gap, the budget {budget} s"
        );
        assert!(
            after < 1.0 && filter_at_end_of_gap > 5.0,
            "the filter's sigma drops when the fixes return"
        );
        assert!(
            r.smoothed_excess <= 1e-9,
            "a smoothed variance exceeds the filter's a posteriori one by {:e} (relative)",
            r.smoothed_excess
        );
    }

    /// Figure 6: a 41 m wild point against 2.4 m fixes, then a 60 s dropout, gating off.
    #[test]
    fn figure_6_filter_jumps_smoother_stays_close() {
        let r = run("paper-fig6", 1.0);
        let (fmax, t_fmax) = r
            .epochs
            .iter()
            .map(|e| (horizontal(e), e.t))
            .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
        let smax = r.smoothed.iter().map(horizontal).fold(0.0, f64::max);
        let worst_ratio = r
            .smoothed
            .iter()
            .map(|e| horizontal(e) / (e.sigma[0].x.hypot(e.sigma[0].y) / std::f64::consts::SQRT_2))
            .fold(0.0, f64::max);
        println!(
            "Figure 6: filter error peaks at {fmax:.2} m (t = {t_fmax} s); smoother error at most {smax:.2} m, at most {worst_ratio:.2} smoother sigma"
        );
        assert!(
            fmax > 10.0 && (1500.0..1600.0).contains(&t_fmax),
            "filter jump {fmax} m at {t_fmax} s"
        );
        assert!(smax < 3.0, "smoother error {smax} m");
        assert!(worst_ratio < 3.0, "smoother error {worst_ratio} sigma");
    }

    /// Section 3.2.1: an unmodelled DVL velocity error of 8 sigma.
    #[test]
    fn section_3_2_1_smoother_rms_is_at_most_a_third_of_the_filters() {
        let r = run("paper-sec321", 1.0);
        let rms = |v: &[Epoch]| {
            (v.iter().map(|e| horizontal(e).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        let (f, s) = (rms(&r.epochs), rms(&r.smoothed));
        println!(
            "Section 3.2.1: horizontal RMS error filter {f:.3} m, smoother {s:.3} m, ratio {:.3}",
            s / f
        );
        assert!(s <= f / 3.0, "{s} vs {f}");
    }
}

/// The temporary store is removed after the backward pass, and also when the smoother is
/// dropped without finishing (an error in the forward pass).
#[test]
fn the_temporary_store_is_removed_also_after_an_error() {
    use aidnav_core::filter::{Filter, FilterConfig};
    use aidnav_core::sim::builtin;
    use aidnav_core::sim::trajectory::TrajectorySimulator;
    use aidnav_core::smoother::Smoother;
    let s = builtin::load("auv-survey").unwrap().unwrap();
    let cfg = FilterConfig::matching(&s, aidnav_core::filter::settings::DEFAULT_INITIAL);
    let start = TrajectorySimulator::new(s.trajectory.clone(), 1e-3)
        .truth()
        .nav_state();
    let dir = tempfile::tempdir().unwrap();
    let count = || std::fs::read_dir(dir.path()).unwrap().count();
    let mut sim = TrajectorySimulator::new(s.trajectory.clone(), 1e-3);
    let mut f = Filter::new(start, cfg);
    f.enable_log();
    {
        let mut sm = Smoother::new(f.layout().n(), 0.0, f.covariance(), Some(dir.path())).unwrap();
        for k in 1..=50 {
            f.propagate(&sim.imu_interval(k as f64 * 0.01)).unwrap();
            sm.record(f.take_log()).unwrap();
            let g = f.flushed().unwrap();
            sm.output_point(g.nav(), g.estimates(), &g.covariance().diagonal(), 0)
                .unwrap();
        }
        assert_eq!(count(), 1, "the store exists during the forward pass");
        // Dropped here without finish: the run failed.
    }
    assert_eq!(count(), 0, "the store is removed after an error");
    let mut sm =
        Smoother::new(f.layout().n(), f.nav().t, f.covariance(), Some(dir.path())).unwrap();
    for k in 51..=100 {
        f.propagate(&sim.imu_interval(k as f64 * 0.01)).unwrap();
        sm.record(f.take_log()).unwrap();
        let g = f.flushed().unwrap();
        sm.output_point(g.nav(), g.estimates(), &g.covariance().diagonal(), 0)
            .unwrap();
    }
    f.flush_covariance().unwrap();
    sm.record(f.take_log()).unwrap();
    let mut n = 0;
    let stats = sm
        .finish(&f, |_| {
            n += 1;
            Ok(())
        })
        .unwrap();
    assert_eq!(n, 50);
    assert!(stats.store_bytes > 0);
    assert_eq!(count(), 0, "the store is removed after the backward pass");
}
