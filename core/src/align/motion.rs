//! In-motion alignment: a window of IMU samples and position fixes fitted by Gauss-Newton
//! for the initial attitude, velocity and sensor biases, with the fit's own covariance.

use super::*;

/// The result of a window fit.
pub(super) struct Fit {
    pub(super) nav: NavState,
    pub(super) pos_sigma: [f64; 3],
    pub(super) vel_sigma: [f64; 3],
    /// Attitude sigma about the axes of the level frame (x, y: level; z: heading) [rad].
    pub(super) att_sigma: Vector3<f64>,
    pub(super) heading_sigma: f64,
    pub(super) chi2_per_dof: f64,
}

/// Position, velocity and attitude of the model at a fix time.
#[derive(Clone, Copy, Debug)]
pub(super) struct Point {
    r: Vector3<f64>,
    v: Vector3<f64>,
    c: Matrix3<f64>,
}

/// Unknowns of the fit: position, velocity, attitude step, accelerometer bias, gyro bias.
pub(super) const NX: usize = 15;

/// Sigma of the weak prior on the fit's attitude step [rad].
pub(super) const ATTITUDE_PRIOR_RAD: f64 = 1.0;

/// One IMU sample as the backward integration uses it (rotations precomputed).
pub(super) struct Step {
    t: f64,
    dt: f64,
    /// `exp(-[dtheta x])`.
    back: Matrix3<f64>,
    /// `exp(-[dtheta x] / 2)`.
    half: Matrix3<f64>,
    dv: Vector3<f64>,
    /// `exp([omega_ie dt x])`.
    earth: Matrix3<f64>,
}

/// The window's data in the frame T.
pub(super) struct Problem {
    /// The samples up to `t_a`, latest first.
    steps: Vec<Step>,
    /// Fix times and positions in T [s, m], their sigmas.
    fixes: Vec<(f64, Vector3<f64>, f64, Option<f64>)>,
    lever: Vector3<f64>,
    omega_ie: Vector3<f64>,
    g: Vector3<f64>,
    nhc: Option<f64>,
    accel_bias_sigma: f64,
    gyro_bias_sigma: f64,
}

impl Problem {
    /// The model at the fix times, integrating backwards from the state `x` at `t_a` with the
    /// attitude `exp([phi x]) c0`.
    fn trajectory(&self, x: &[f64; NX], c0: &Matrix3<f64>) -> Vec<Point> {
        let phi = Vector3::new(x[6], x[7], x[8]);
        let ba = Vector3::new(x[9], x[10], x[11]);
        let bg = Vector3::new(x[12], x[13], x[14]);
        let mut p = Point {
            r: Vector3::new(x[0], x[1], x[2]),
            v: Vector3::new(x[3], x[4], x[5]),
            c: exp_so3(&phi) * c0,
        };
        let mut out = vec![p; self.fixes.len()];
        // Fixes from the last backwards.
        let mut k = self.fixes.len();
        for s in &self.steps {
            let (t, dt) = (s.t, s.dt);
            // exp(-[(dtheta - b_g dt) x]) to first order in the (tiny) b_g dt.
            let corr = Matrix3::identity() + crate::rotation::skew(&(bg * dt));
            let corr_half = Matrix3::identity() + crate::rotation::skew(&(bg * (0.5 * dt)));
            let c_prev = s.earth * p.c * s.back * corr;
            let dv = p.c * s.half * corr_half * (s.dv - ba * dt);
            let v_prev = p.v - dv - (self.g - 2.0 * self.omega_ie.cross(&p.v)) * dt;
            let r_prev = p.r - (p.v + v_prev) * (0.5 * dt);
            let prev = Point {
                r: r_prev,
                v: v_prev,
                c: c_prev,
            };
            let t_prev = t - dt;
            while k > 0 && self.fixes[k - 1].0 > t_prev - 1e-9 {
                let tf = self.fixes[k - 1].0;
                let w = ((t - tf) / dt).clamp(0.0, 1.0);
                out[k - 1] = Point {
                    r: p.r * (1.0 - w) + prev.r * w,
                    v: p.v * (1.0 - w) + prev.v * w,
                    c: if w < 0.5 { p.c } else { prev.c },
                };
                k -= 1;
            }
            p = prev;
            if k == 0 {
                break;
            }
        }
        out
    }

    /// Whitened residuals at `x`.
    fn residuals(&self, x: &[f64; NX], c0: &Matrix3<f64>) -> Vec<f64> {
        let pts = self.trajectory(x, c0);
        let mut e = Vec::with_capacity(self.fixes.len() * 5 + 3);
        for ((_, p_fix, sh, sv), pt) in self.fixes.iter().zip(&pts) {
            let d = p_fix - (pt.r + pt.c * self.lever);
            e.push(d.x / sh);
            e.push(d.y / sh);
            if let Some(sv) = sv {
                e.push(d.z / sv);
            }
            if let Some(s) = self.nhc {
                let vb = pt.c.transpose() * pt.v;
                e.push(vb.y / s);
                e.push(vb.z / s);
            }
        }
        for k in 0..3 {
            e.push(x[9 + k] / self.accel_bias_sigma.max(1e-12));
            e.push(x[12 + k] / self.gyro_bias_sigma.max(1e-15));
        }
        // A weak prior (1 rad) on the attitude step keeps the equations regular where the data
        // do not see the heading (at rest, straight motion without the vehicle constraint): the
        // heading sigma then says so, and the window grows.
        for k in 0..3 {
            e.push(x[6 + k] / ATTITUDE_PRIOR_RAD);
        }
        e
    }
}
/// Fit the state at the first IMU epoch at or after the last fix of `fixes`.
pub(super) fn fit_window(
    imu: &[ImuSample],
    fixes: &[Fix],
    c_et: &Rot<E, L>,
    g: f64,
    lever_b: &Vector3<f64>,
    s: &AlignSettings,
) -> Result<Fit, AlignError> {
    let last = fixes.last().expect("fixes").t;
    let t_a = imu
        .iter()
        .find(|i| i.t >= last - 1e-9)
        .map_or(last, |i| i.t);
    let window_imu: Vec<ImuSample> = imu
        .iter()
        .copied()
        .filter(|i| i.t <= t_a + 1e-9 && i.t > fixes[0].t - 1.0)
        .collect();
    let r0 = fixes[0].r_e;
    let to_t = |r: &Vec3<E>| (c_et.transpose() * (*r - r0)).into_vector();
    let omega_ie = earth_rate_l(c_et).into_vector();
    let steps = window_imu
        .iter()
        .rev()
        .map(|i| {
            let dth = i.inc.dtheta_ib_b.into_vector();
            Step {
                t: i.t,
                dt: i.inc.dt,
                back: exp_so3(&-dth),
                half: exp_so3(&(-dth * 0.5)),
                dv: i.inc.dv_ib_b.into_vector(),
                earth: exp_so3(&(omega_ie * i.inc.dt)),
            }
        })
        .collect();
    let pb = Problem {
        steps,
        fixes: fixes
            .iter()
            .map(|f| (f.t, to_t(&f.r_e), f.sigma_h, f.sigma_v))
            .collect(),
        lever: *lever_b,
        omega_ie,
        g: Vector3::new(0.0, 0.0, g),
        nhc: s.nhc_sigma_mps,
        accel_bias_sigma: s.accel_bias_sigma_mps2,
        gyro_bias_sigma: s.gyro_bias_sigma_rad_s,
    };
    // Starting point: the last fix's position, the displacement rate of the last second or
    // more, level from the window's mean specific force, headings 60 deg apart.
    let n = pb.fixes.len();
    let pn = pb.fixes[n - 1].1;
    let k0 = pb
        .fixes
        .iter()
        .rposition(|f| f.0 <= pb.fixes[n - 1].0 - 1.0)
        .unwrap_or(0);
    let dtf = (pb.fixes[n - 1].0 - pb.fixes[k0].0).max(1e-3);
    let v0 = (pn - pb.fixes[k0].1) / dtf;
    let (sum_dv, span) = window_imu
        .iter()
        .rev()
        .take_while(|i| i.t >= t_a - 1.0)
        .fold((Vector3::zeros(), 0.0), |(v, t), i| {
            (v + i.inc.dv_ib_b.vector(), t + i.inc.dt)
        });
    let f = sum_dv / span.max(1e-9);
    if !(7.0..=12.6).contains(&f.norm()) {
        return Err(AlignError::NotGravity(f.norm()));
    }
    let (roll, pitch) = level_from_specific_force(&f);
    let course = v0.y.atan2(v0.x);
    let mut best: Option<GnFit> = None;
    // The best fit that moves the vehicle backward (cost, forward speed), for the error.
    let mut backward: Option<(f64, f64)> = None;
    for k in 0..6 {
        let heading = course + k as f64 * std::f64::consts::FRAC_PI_3;
        let c0 = crate::rotation::Euler {
            roll,
            pitch,
            yaw: heading,
        }
        .to_dcm();
        let mut x = [0.0; NX];
        x[0..3].copy_from_slice(pn.as_slice());
        x[3..6].copy_from_slice(v0.as_slice());
        let Some((cost, x, c, jtj)) = gauss_newton(&pb, x, c0) else {
            continue;
        };
        // A land vehicle is taken to move forward at the alignment epoch: the constraint alone
        // cannot tell forward from backward.
        let v_b = c.transpose() * Vector3::new(x[3], x[4], x[5]);
        if pb.nhc.is_some() && v_b.x < 0.0 {
            if backward.is_none_or(|b: (f64, f64)| cost < b.0) {
                backward = Some((cost, v_b.x));
            }
            continue;
        }
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, x, c, jtj));
        }
    }
    let rows = pb.residuals(&[0.0; NX], &Matrix3::identity()).len();
    let dof = rows.saturating_sub(NX).max(1) as f64;
    let (cost, x, c, jtj) = best.ok_or_else(|| {
        AlignError::NoFit(match backward {
            // Converged, but only backward: with the constraint a poor fit can turn the
            // vehicle round (the rover's fixes at 2 cm gave chi^2/dof 67.5).
            Some((cost, v)) => format!(
                "every fit that converged moves the vehicle backward (forward speed {v:.2} m/s) at chi^2/dof {:.1}{}",
                cost / dof,
                if cost / dof > 10.0 {
                    "; the fixes disagree with the IMU far more than their sigmas allow (a fix sigma too small for what this IMU's model can follow over the window?)"
                } else {
                    ""
                }
            ),
            None => "no starting heading converged".into(),
        })
    })?;
    let chi2 = cost / dof;
    let cov = jtj
        .clone()
        .try_inverse()
        .ok_or_else(|| AlignError::NoFit("singular normal equations".into()))?
        * chi2.max(1.0);
    let sd = |i: usize| cov[(i, i)].max(0.0).sqrt();
    let att_sigma = Vector3::new(sd(6), sd(7), sd(8));
    // The state at t_a in E.
    let r_e = r0 + *c_et * Vec3::new(x[0], x[1], x[2]);
    let pos = Position::from_ecef(&r_e).map_err(|e| AlignError::NoFit(e.to_string()))?;
    let c_el = c_el_from_n_and_wander(&pos.n_eb_e, 0.0);
    let c_lt: Rot<L, L> = c_el.transpose() * *c_et;
    let v_l = c_lt * Vec3::<L>::new(x[3], x[4], x[5]);
    let c_tb: Rot<L, B> =
        Rot::try_from_matrix(c, 1e-6).ok_or_else(|| AlignError::NoFit("attitude".into()))?;
    let nav = NavState {
        t: t_a,
        c_el,
        h: pos.h,
        v_eb_l: v_l,
        c_lb: c_lt * c_tb,
    };
    Ok(Fit {
        nav,
        pos_sigma: [sd(0), sd(1), sd(2)],
        vel_sigma: [sd(3), sd(4), sd(5)],
        heading_sigma: att_sigma.z,
        att_sigma,
        chi2_per_dof: chi2,
    })
}

/// A converged fit: cost (sum of squared whitened residuals), state, attitude and `J^T J`.
type GnFit = (f64, [f64; NX], Matrix3<f64>, DMatrix<f64>);

/// Gauss-Newton from `x` (attitude `c0`, re-linearised multiplicatively): the final cost (sum
/// of squared whitened residuals), state, attitude and `J^T J`. `None` if it diverges.
pub(super) fn gauss_newton(pb: &Problem, mut x: [f64; NX], mut c0: Matrix3<f64>) -> Option<GnFit> {
    let steps = [
        1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5, 1e-7, 1e-7, 1e-7,
    ];
    let jacobian = |x: &[f64; NX], c0: &Matrix3<f64>, rows: usize| {
        let mut j = DMatrix::zeros(rows, NX);
        for (k, h) in steps.iter().enumerate() {
            let mut xp = *x;
            let mut xm = *x;
            xp[k] += h;
            xm[k] -= h;
            let ep = pb.residuals(&xp, c0);
            let em = pb.residuals(&xm, c0);
            for r in 0..rows {
                j[(r, k)] = (ep[r] - em[r]) / (2.0 * h);
            }
        }
        j
    };
    // Gauss-Newton with a backtracking line search: a step that does not lower the cost is
    // halved (up to 20 times), so the fit cannot oscillate or diverge from a start far from the
    // minimum (a land vehicle's constraint makes the problem strongly non-linear in heading).
    let apply = |x: &[f64; NX], c0: &Matrix3<f64>, step: &DVector<f64>, scale: f64| {
        let mut x = *x;
        for k in 0..NX {
            x[k] += scale * step[k];
        }
        // Fold the attitude step into c0.
        let c = exp_so3(&Vector3::new(x[6], x[7], x[8])) * c0;
        x[6] = 0.0;
        x[7] = 0.0;
        x[8] = 0.0;
        (x, c)
    };
    let mut e0 = DVector::from_vec(pb.residuals(&x, &c0));
    let mut cost = e0.norm_squared();
    for _ in 0..60 {
        if !cost.is_finite() {
            return None;
        }
        let j = jacobian(&x, &c0, e0.len());
        let jtj = j.transpose() * &j;
        let step = jtj.clone().lu().solve(&(-(j.transpose() * &e0)))?;
        if !step.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mut scale = 1.0;
        let mut next = None;
        for _ in 0..20 {
            let (xn, cn) = apply(&x, &c0, &step, scale);
            let en = DVector::from_vec(pb.residuals(&xn, &cn));
            let costn = en.norm_squared();
            if costn.is_finite() && costn <= cost {
                next = Some((xn, cn, en, costn));
                break;
            }
            scale *= 0.5;
        }
        let Some((xn, cn, en, costn)) = next else {
            // No step lowers the cost: a minimum.
            return Some((cost, x, c0, jtj));
        };
        // Converged: the cost (a chi-square) no longer falls by a statistically meaningful
        // amount.
        let done = cost - costn <= 1e-3;
        (x, c0, e0, cost) = (xn, cn, en, costn);
        if done {
            let j = jacobian(&x, &c0, e0.len());
            return Some((cost, x, c0, j.transpose() * &j));
        }
    }
    None
}
