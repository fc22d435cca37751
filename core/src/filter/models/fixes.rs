//! Models of where the vehicle is and how it points: position fixes, depth and height, heading,
//! and range to a transponder.

use super::*;

/// A position fix (GNSS, USBL): horizontal, optionally with height.
#[derive(Clone, Debug)]
pub struct PositionFix {
    /// The fix, ECEF [m].
    pub fix_e: Vec3<E>,
    /// The fix's height [m].
    pub fix_h: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
    /// Horizontal sigma per axis [m].
    pub sigma_horizontal_m: f64,
    /// Height sigma [m], when the height is measured.
    pub sigma_height_m: Option<f64>,
}

impl MeasurementModel for PositionFix {
    fn dim(&self) -> usize {
        if self.sigma_height_m.is_some() { 3 } else { 2 }
    }
    fn noise(&self) -> DMatrix<f64> {
        let s = self.sigma_horizontal_m.powi(2);
        let mut r = DMatrix::from_diagonal_element(self.dim(), self.dim(), s);
        if let Some(v) = self.sigma_height_m {
            r[(2, 2)] = v * v;
        }
        r
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let dim = self.dim();
        let nav = &at.nav;
        let lever = lever_of(&self.lever_b, &self.states, &at.est);
        let cl = nav.c_lb.matrix() * lever;
        let d_l = (nav.c_el.transpose() * (self.fix_e - sensor_ecef(nav, &lever))).into_vector();
        // Vertical: the height difference (down positive), as the error state's dp_z.
        let h_sensor = nav.h - cl.z;
        let nu = [d_l.x, d_l.y, -(self.fix_h - h_sensor)];
        let mut h = Jacobian::zeros(dim, at.layout);
        h.set3(0, at.layout.pos, &Matrix3::identity(), dim);
        h.set3(0, at.layout.att, &(-skew(&cl)), dim);
        if let Some(b) = self.states.lever {
            h.set3(0, b, nav.c_lb.matrix(), dim);
        }
        Linearized {
            innovation: DVector::from_column_slice(&nu[..dim]),
            h: h.into_matrix(),
        }
    }
}

/// Depth below (sign +1) or height above (sign -1) the ellipsoid of the sensor, with bias.
#[derive(Clone, Debug)]
pub struct Vertical {
    /// Measured depth or height [m].
    pub z: f64,
    /// +1 for depth, -1 for height.
    pub sign: f64,
    /// Sigma [m].
    pub sigma_m: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Vertical {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_m.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let cl = nav.c_lb.matrix() * self.lever_b;
        let h_sensor = nav.h - cl.z;
        let pred = -self.sign * h_sensor + bias_scalar(&self.states, &at.est);
        let mut h = Jacobian::zeros(1, at.layout);
        // dp_z is down: the true height is h - dp_z.
        h.set_row3(0, at.layout.pos, &RowVector3::new(0.0, 0.0, self.sign));
        let row = -skew(&cl).row(2) * self.sign;
        h.set_row3(0, at.layout.att, &row);
        if let Some(BiasStates::Scalar(b)) = self.states.bias {
            h.set1(0, b, 1.0);
        }
        Linearized {
            innovation: DVector::from_element(1, self.z - pred),
            h: h.into_matrix(),
        }
    }
}

/// Heading of B relative to north, with bias.
#[derive(Clone, Debug)]
pub struct Heading {
    /// Measured heading [rad].
    pub heading_rad: f64,
    /// Sigma [rad].
    pub sigma_rad: f64,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Heading {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_rad.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let c_nl = *nav.c_nl().matrix();
        let yaw =
            |psi: &Vector3<f64>| Euler::from_dcm(&(c_nl * exp_so3(psi) * nav.c_lb.matrix())).yaw;
        let pred = yaw(&Vector3::zeros()) + bias_scalar(&self.states, &at.est);
        let mut h = Jacobian::zeros(1, at.layout);
        let eps = 1e-6;
        let mut row = RowVector3::zeros();
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = eps;
            row[j] = crate::rotation::wrap_pi(yaw(&d) - yaw(&-d)) / (2.0 * eps);
        }
        h.set_row3(0, at.layout.att, &row);
        if let Some(BiasStates::Scalar(b)) = self.states.bias {
            h.set1(0, b, 1.0);
        }
        Linearized {
            innovation: DVector::from_element(1, crate::rotation::wrap_pi(self.heading_rad - pred)),
            h: h.into_matrix(),
        }
    }
}

/// Range from the sensor to a transponder at a known position, with bias.
#[derive(Clone, Debug)]
pub struct Range {
    /// Measured range [m].
    pub range_m: f64,
    /// Sigma [m].
    pub sigma_m: f64,
    /// Transponder, ECEF [m].
    pub transponder_e: Vec3<E>,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Range {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_m.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let lever = lever_of(&self.lever_b, &self.states, &at.est);
        let d_e = self.transponder_e - sensor_ecef(nav, &lever);
        let range = d_e.norm();
        let u_l = (nav.c_el.transpose() * d_e).into_vector() / range.max(1e-9);
        let cl = nav.c_lb.matrix() * lever;
        let mut h = Jacobian::zeros(1, at.layout);
        h.set_row3(0, at.layout.pos, &(-u_l.transpose()));
        // d range / d psi = -u^T (-[cl x]) = u^T [cl x]
        h.set_row3(0, at.layout.att, &(u_l.transpose() * skew(&cl)));
        if let Some(b) = self.states.lever {
            h.set_row3(0, b, &(-u_l.transpose() * nav.c_lb.matrix()));
        }
        if let Some(BiasStates::Scalar(b)) = self.states.bias {
            h.set1(0, b, 1.0);
        }
        let pred = range + bias_scalar(&self.states, &at.est);
        Linearized {
            innovation: DVector::from_element(1, self.range_m - pred),
            h: h.into_matrix(),
        }
    }
}
