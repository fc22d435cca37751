//! Models of how the vehicle moves: DVL, GNSS velocity, the non-holonomic constraint, the
//! odometer, and zero velocity and zero angular rate at rest.

use super::*;

/// Doppler velocity log: velocity over ground of the sensor in its axes, with scale factor,
/// bias, mounting misalignment and lever arm.
#[derive(Clone, Debug)]
pub struct Dvl {
    /// Measured velocity [m/s].
    pub v: Vector3<f64>,
    /// Sigma per axis [m/s].
    pub sigma_mps: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Dvl {
    fn dim(&self) -> usize {
        3
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::identity(3, 3) * self.sigma_mps.powi(2)
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let st = &self.states;
        let est = &at.est;
        let (v_sensor, v_coef, hp) = point_velocity(at, &self.lever_b, st);
        let k = st.scale.map_or(0.0, |s| s.get(est));
        let b = match st.bias {
            Some(BiasStates::Vector(b)) => b.get(est),
            _ => Vector3::zeros(),
        };
        let pred = v_sensor * (1.0 + k) + b;
        let mut h = hp.into_matrix() * (1.0 + k);
        if let Some(s) = st.scale {
            h.column_mut(s.index()).copy_from(&v_coef);
        }
        if let Some(BiasStates::Vector(bb)) = st.bias {
            h.fixed_view_mut::<3, 3>(0, bb.range().start)
                .copy_from(&Matrix3::identity());
        }
        Linearized {
            innovation: DVector::from_column_slice((self.v - pred).as_slice()),
            h,
        }
    }
}

/// Velocity of the sensor (a GNSS antenna at the lever arm) relative to E, measured in
/// north, east, down and compared in L (the horizontal sigma is the same for north and east,
/// so the noise is unchanged by the wander rotation about the vertical).
#[derive(Clone, Debug)]
pub struct VelocityNed {
    /// Measured velocity [m/s] (N, E, D).
    pub v_n: Vector3<f64>,
    /// Horizontal sigma per axis [m/s].
    pub sigma_horizontal_mps: f64,
    /// Vertical sigma [m/s].
    pub sigma_vertical_mps: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for VelocityNed {
    fn dim(&self) -> usize {
        3
    }
    fn noise(&self) -> DMatrix<f64> {
        let h = self.sigma_horizontal_mps.powi(2);
        DMatrix::from_diagonal(&DVector::from_column_slice(&[
            h,
            h,
            self.sigma_vertical_mps.powi(2),
        ]))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let nav = &at.nav;
        let st = &self.states;
        let c_lb = *nav.c_lb.matrix();
        let w = omega_eb_b(at);
        let lever = lever_of(&self.lever_b, st, &at.est);
        let rot = c_lb * w.cross(&lever);
        let pred_l = nav.v_eb_l.into_vector() + rot;
        let z_l = nav.c_nl().matrix().transpose() * self.v_n;
        // rot = C_lb (omega_ib_b x l) - omega_ie_l x (C_lb l): the first turns with the attitude
        // error, the second through the lever arm alone.
        let omega_ie_l = crate::earth::earth_rate_l(&nav.c_el).into_vector();
        let ib = c_lb * at.omega_ib_b.cross(&lever);
        let mut h = Jacobian::zeros(3, at.layout);
        h.set3(0, at.layout.vel, &Matrix3::identity(), 3);
        h.set3(
            0,
            at.layout.att,
            &(-skew(&ib) + skew(&omega_ie_l) * skew(&(c_lb * lever))),
            3,
        );
        if let Some(lb) = st.lever {
            h.set3(0, lb, &(c_lb * skew(&w)), 3);
        }
        Linearized {
            innovation: DVector::from_column_slice((z_l - pred_l).as_slice()),
            h: h.into_matrix(),
        }
    }
}

/// The non-holonomic constraint of a land vehicle: the body point at the lever arm (a rear
/// axle's centre) has no sideways and no vertical velocity in the vehicle's axes (B turned by
/// the mounting misalignment). The constraint breaks in skids; the sigma is widened with the
/// lateral acceleration, `sigma^2 + (slip_s * |omega_z v_x|)^2` (a tyre's slip velocity grows
/// with the lateral acceleration it carries), and the gate rejects what is left.
#[derive(Clone, Debug)]
pub struct Nhc {
    /// Measured sideways and vertical velocity (zero on real data) [m/s].
    pub z: [f64; 2],
    /// Sigma of each [m/s].
    pub sigma_mps: f64,
    /// Slip velocity per lateral acceleration [s] (0: no widening).
    pub slip_s: f64,
    /// Lateral acceleration at the linearisation point where the model was built [m/s^2].
    pub lateral_accel: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Nhc {
    fn dim(&self) -> usize {
        2
    }
    fn noise(&self) -> DMatrix<f64> {
        let v = self.sigma_mps.powi(2) + (self.slip_s * self.lateral_accel).powi(2);
        DMatrix::identity(2, 2) * v
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let (v_sensor, _, hp) = point_velocity(at, &self.lever_b, &self.states);
        let h = hp.into_matrix().rows(1, 2).into_owned();
        Linearized {
            innovation: DVector::from_column_slice(&[
                self.z[0] - v_sensor.y,
                self.z[1] - v_sensor.z,
            ]),
            h,
        }
    }
}

/// Odometer or wheel speed: the forward speed of the body point at the lever arm (the wheel)
/// in the vehicle's axes, times `1 + k` with `k` the scale-factor error state.
#[derive(Clone, Debug)]
pub struct Odometer {
    /// Measured speed [m/s].
    pub speed_mps: f64,
    /// Sigma [m/s].
    pub sigma_mps: f64,
    /// Configured lever arm [m].
    pub lever_b: Vector3<f64>,
    /// The sensor's error states.
    pub states: SensorStates,
}

impl MeasurementModel for Odometer {
    fn dim(&self) -> usize {
        1
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.sigma_mps.powi(2))
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let st = &self.states;
        let (v_sensor, v_coef, hp) = point_velocity(at, &self.lever_b, st);
        let k = st.scale.map_or(0.0, |s| s.get(&at.est));
        let mut h = hp.into_matrix().rows(0, 1).into_owned() * (1.0 + k);
        if let Some(s) = st.scale {
            h[(0, s.index())] = v_coef.x;
        }
        Linearized {
            innovation: DVector::from_element(1, self.speed_mps - (1.0 + k) * v_sensor.x),
            h,
        }
    }
}

/// Zero angular rate (at rest): the body does not turn relative to E, so the compensated gyro
/// rate minus the Earth's rate is the gyro error. The rate compared is the raw mean gyro rate
/// since the previous zero-angular-rate update ([`Filter::rate_window`]; each update uses its
/// own samples, so their noises are independent), or over the last IMU step alone when that
/// window is longer than [`ZARU_MAX_WINDOW_S`] (it may hold motion from before the stop). It is
/// compensated at the linearisation point's estimates (so that iterations see their own bias
/// estimates); its white noise `N^2 / T` (`N` the configured angle random walk, `T` the window)
/// is added to the sigma.
#[derive(Clone, Debug)]
pub struct Zaru {
    /// Measured angular rate relative to E (zero on real data) [rad/s].
    pub omega: Vector3<f64>,
    /// Sigma per axis [rad/s].
    pub sigma_rad_s: f64,
    /// The gyro white noise variance over the last step [rad^2/s^2].
    pub step_noise_var: f64,
    /// The raw (uncompensated) mean gyro rate over the last step [rad/s].
    pub raw_rate: Vector3<f64>,
}

/// Longest gyro window a zero-angular-rate update averages [s].
pub const ZARU_MAX_WINDOW_S: f64 = 1.0;

impl MeasurementModel for Zaru {
    fn dim(&self) -> usize {
        3
    }
    fn takes_rate_window(&self) -> bool {
        true
    }
    fn declares_rest(&self) -> bool {
        true
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::identity(3, 3) * (self.sigma_rad_s.powi(2) + self.step_noise_var)
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let l = at.layout;
        let c_bl = at.nav.c_lb.matrix().transpose();
        let omega_ie_l = crate::earth::earth_rate_l(&at.nav.c_el).into_vector();
        let scale = l.get_or_zero(l.gyro_scale, &at.est);
        let omega_ib = (Vector3::repeat(1.0) - scale).component_mul(&self.raw_rate)
            - l.gyro_bias_total(&at.est);
        let pred = omega_ib - c_bl * omega_ie_l;
        let mut h = Jacobian::zeros(3, l);
        h.set3(0, l.att, &(-c_bl * skew(&omega_ie_l)), 3);
        for b in [l.gyro_bias, l.gyro_gm].into_iter().flatten() {
            h.set3(0, b, &(-Matrix3::identity()), 3);
        }
        if let Some(b) = l.gyro_scale {
            h.set3(0, b, &(-Matrix3::from_diagonal(&self.raw_rate)), 3);
        }
        Linearized {
            innovation: DVector::from_column_slice((self.omega - pred).as_slice()),
            h: h.into_matrix(),
        }
    }
}

/// Zero velocity: the vehicle is at rest.
#[derive(Clone, Debug)]
pub struct Zupt {
    /// Sigma per axis [m/s].
    pub sigma_mps: f64,
}

impl MeasurementModel for Zupt {
    fn dim(&self) -> usize {
        3
    }
    fn declares_rest(&self) -> bool {
        true
    }
    fn noise(&self) -> DMatrix<f64> {
        DMatrix::identity(3, 3) * self.sigma_mps.powi(2)
    }
    fn linearize(&self, at: &LinPoint<'_>) -> Linearized {
        let mut h = Jacobian::zeros(3, at.layout);
        h.set3(0, at.layout.vel, &Matrix3::identity(), 3);
        Linearized {
            innovation: DVector::from_column_slice((-at.nav.v_eb_l.into_vector()).as_slice()),
            h: h.into_matrix(),
        }
    }
}
