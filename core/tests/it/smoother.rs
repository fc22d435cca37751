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
