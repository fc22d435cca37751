//! The layout of the error-state vector: which block sits where, as typed handles.
//!
//! Callers never index the state vector or the covariance by hand: a [`Block3`] or a
//! [`Scalar`] is the only way to a block, and it reads, writes and adds to vectors, covariance
//! blocks, Jacobian rows and system-matrix blocks. Handles are created only here, from the
//! configuration, so an offset cannot be made up elsewhere.
//!
//! Order: position, velocity, attitude (always, 9 states), then as configured: gyro
//! random-constant bias, gyro Gauss-Markov bias, accelerometer random-constant bias,
//! accelerometer Gauss-Markov bias, gyro scale factors, accelerometer scale factors, then per
//! sensor in dataset order its bias, scale factor, mounting misalignment and lever-arm states.

use nalgebra::{DMatrix, DVector, Matrix3, RowVector3, Vector3};

use super::config::FilterConfig;
use crate::dataset::records::SensorKind;

/// A block of three consecutive error states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block3(usize);

/// One error state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Scalar(usize);

impl Block3 {
    /// The indices of the block (for reports and store layouts).
    pub fn range(self) -> core::ops::Range<usize> {
        self.0..self.0 + 3
    }
    /// The block of `x`.
    pub fn get(self, x: &DVector<f64>) -> Vector3<f64> {
        Vector3::new(x[self.0], x[self.0 + 1], x[self.0 + 2])
    }
    /// Write the block of `x`.
    pub fn set(self, x: &mut DVector<f64>, v: &Vector3<f64>) {
        for k in 0..3 {
            x[self.0 + k] = v[k];
        }
    }
    /// Add to the block of `x`.
    pub fn add(self, x: &mut DVector<f64>, v: &Vector3<f64>) {
        for k in 0..3 {
            x[self.0 + k] += v[k];
        }
    }
    /// The 3x3 diagonal block of a covariance.
    pub fn cov(self, p: &DMatrix<f64>) -> Matrix3<f64> {
        p.fixed_view::<3, 3>(self.0, self.0).into_owned()
    }
    /// The 3x3 cross-covariance block between this block (rows) and `other` (columns).
    pub fn cross(self, other: Block3, p: &DMatrix<f64>) -> Matrix3<f64> {
        p.fixed_view::<3, 3>(self.0, other.0).into_owned()
    }
    /// The 1-sigma of each component.
    pub fn sigmas(self, p: &DMatrix<f64>) -> Vector3<f64> {
        Vector3::new(
            p[(self.0, self.0)].sqrt(),
            p[(self.0 + 1, self.0 + 1)].sqrt(),
            p[(self.0 + 2, self.0 + 2)].sqrt(),
        )
    }
    /// Its three scalar states.
    pub fn scalars(self) -> [Scalar; 3] {
        [Scalar(self.0), Scalar(self.0 + 1), Scalar(self.0 + 2)]
    }
    /// Set the diagonal block of a covariance to `m`.
    pub fn set_cov(self, p: &mut DMatrix<f64>, m: &Matrix3<f64>) {
        p.fixed_view_mut::<3, 3>(self.0, self.0).copy_from(m);
    }
    /// `P <- G P G^T` for the linear map `G` that is `m` on this block and the identity on
    /// every other state (its rows, then its columns: no n x n product).
    pub fn transform_cov(self, p: &mut DMatrix<f64>, m: &Matrix3<f64>) {
        let rows = m * p.fixed_rows::<3>(self.0);
        p.fixed_rows_mut::<3>(self.0).copy_from(&rows);
        let cols = p.fixed_columns::<3>(self.0) * m.transpose();
        p.fixed_columns_mut::<3>(self.0).copy_from(&cols);
    }
}

impl Scalar {
    /// The index (for reports and store layouts).
    pub fn index(self) -> usize {
        self.0
    }
    /// The state of `x`.
    pub fn get(self, x: &DVector<f64>) -> f64 {
        x[self.0]
    }
    /// Add to the state of `x`.
    pub fn add(self, x: &mut DVector<f64>, v: f64) {
        x[self.0] += v;
    }
    /// Its variance in `p`.
    pub fn var(self, p: &DMatrix<f64>) -> f64 {
        p[(self.0, self.0)]
    }
    /// Set its variance in `p`.
    pub fn set_var(self, p: &mut DMatrix<f64>, v: f64) {
        p[(self.0, self.0)] = v;
    }
}

/// A sensor's bias state: one for scalar sensors, three for vector ones (DVL).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BiasStates {
    /// A scalar bias (depth, height, heading, range) [m, rad].
    Scalar(Scalar),
    /// A vector bias in the sensor's axes (DVL) [m/s].
    Vector(Block3),
}

/// The error states that belong to one aiding sensor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SensorStates {
    /// Bias.
    pub bias: Option<BiasStates>,
    /// Scale factor (DVL, odometer) [-].
    pub scale: Option<Scalar>,
    /// Mounting misalignment: the small rotation from B to the sensor's axes [rad].
    pub mounting: Option<Block3>,
    /// Lever-arm error: the true lever arm minus the configured one, in B [m].
    pub lever: Option<Block3>,
}

/// Where each block of the error state sits.
#[derive(Clone, Debug, PartialEq)]
pub struct StateLayout {
    n: usize,
    /// Position error [m] (L: x, y horizontal, z down).
    pub pos: Block3,
    /// Velocity error [m/s] (L).
    pub vel: Block3,
    /// Attitude error psi [rad] (L).
    pub att: Block3,
    /// Gyro random-constant bias [rad/s] (B).
    pub gyro_bias: Option<Block3>,
    /// Gyro Gauss-Markov bias [rad/s] (B).
    pub gyro_gm: Option<Block3>,
    /// Accelerometer random-constant bias [m/s^2] (B).
    pub accel_bias: Option<Block3>,
    /// Accelerometer Gauss-Markov bias [m/s^2] (B).
    pub accel_gm: Option<Block3>,
    /// Gyro scale factors [-].
    pub gyro_scale: Option<Block3>,
    /// Accelerometer scale factors [-].
    pub accel_scale: Option<Block3>,
    /// Per sensor, in dataset order.
    pub sensors: Vec<SensorStates>,
}

impl StateLayout {
    /// The layout of a configuration.
    pub fn new(cfg: &FilterConfig) -> Self {
        let mut n = 9;
        let mut b3 = |on: bool| {
            on.then(|| {
                n += 3;
                Block3(n - 3)
            })
        };
        let m = &cfg.imu;
        let gyro_bias = b3(m.gyro_bias_sigma > 0.0);
        let gyro_gm = b3(m.gyro_gm.0 > 0.0);
        let accel_bias = b3(m.accel_bias_sigma > 0.0);
        let accel_gm = b3(m.accel_gm.0 > 0.0);
        let gyro_scale = b3(m.gyro_scale_sigma > 0.0);
        let accel_scale = b3(m.accel_scale_sigma > 0.0);
        let mut sensors = Vec::with_capacity(cfg.sensors.len());
        for s in &cfg.sensors {
            let kind = s.info.kind;
            let mut st = SensorStates::default();
            if s.bias_sigma > 0.0 && kind.has_bias_state() {
                st.bias = Some(if kind == SensorKind::Dvl {
                    n += 3;
                    BiasStates::Vector(Block3(n - 3))
                } else {
                    n += 1;
                    BiasStates::Scalar(Scalar(n - 1))
                });
            }
            if s.scale_sigma > 0.0 && kind.has_scale_state() {
                n += 1;
                st.scale = Some(Scalar(n - 1));
            }
            if s.mounting_sigma_rad > 0.0 && kind.has_mounting_state() {
                n += 3;
                st.mounting = Some(Block3(n - 3));
            }
            if s.lever_arm_sigma_m > 0.0 && kind.has_lever_arm() {
                n += 3;
                st.lever = Some(Block3(n - 3));
            }
            sensors.push(st);
        }
        Self {
            n,
            pos: Block3(0),
            vel: Block3(3),
            att: Block3(6),
            gyro_bias,
            gyro_gm,
            accel_bias,
            accel_gm,
            gyro_scale,
            accel_scale,
            sensors,
        }
    }

    /// Number of states.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The IMU and sensor blocks (everything after the navigation states), additive.
    pub fn additive(&self) -> core::ops::Range<usize> {
        9..self.n
    }

    /// Every 3-block of the IMU model with its role, in layout order.
    pub fn imu_blocks(&self) -> [(ImuBlock, Option<Block3>); 6] {
        [
            (ImuBlock::GyroBias, self.gyro_bias),
            (ImuBlock::GyroGm, self.gyro_gm),
            (ImuBlock::AccelBias, self.accel_bias),
            (ImuBlock::AccelGm, self.accel_gm),
            (ImuBlock::GyroScale, self.gyro_scale),
            (ImuBlock::AccelScale, self.accel_scale),
        ]
    }

    /// A 3-block of `x`, zero where the block is not estimated.
    pub fn get_or_zero(&self, b: Option<Block3>, x: &DVector<f64>) -> Vector3<f64> {
        b.map_or_else(Vector3::zeros, |b| b.get(x))
    }

    /// Total gyro bias (constant plus Gauss-Markov) of `x` [rad/s].
    pub fn gyro_bias_total(&self, x: &DVector<f64>) -> Vector3<f64> {
        self.get_or_zero(self.gyro_bias, x) + self.get_or_zero(self.gyro_gm, x)
    }
    /// Total accelerometer bias of `x` [m/s^2].
    pub fn accel_bias_total(&self, x: &DVector<f64>) -> Vector3<f64> {
        self.get_or_zero(self.accel_bias, x) + self.get_or_zero(self.accel_gm, x)
    }

    /// Covariance of the sum of two 3-blocks (a constant plus a Gauss-Markov bias), `None` when
    /// neither is estimated.
    pub fn sum_cov(
        &self,
        a: Option<Block3>,
        b: Option<Block3>,
        p: &DMatrix<f64>,
    ) -> Option<Matrix3<f64>> {
        match (a, b) {
            (Some(a), Some(b)) => {
                let c = a.cross(b, p);
                Some(a.cov(p) + b.cov(p) + c + c.transpose())
            }
            (Some(a), None) | (None, Some(a)) => Some(a.cov(p)),
            (None, None) => None,
        }
    }
}

/// The roles of the IMU error blocks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImuBlock {
    /// Gyro random-constant bias.
    GyroBias,
    /// Gyro Gauss-Markov bias.
    GyroGm,
    /// Accelerometer random-constant bias.
    AccelBias,
    /// Accelerometer Gauss-Markov bias.
    AccelGm,
    /// Gyro scale factors.
    GyroScale,
    /// Accelerometer scale factors.
    AccelScale,
}

/// A Jacobian `H` (rows: measurement components, columns: error states) written through
/// layout handles.
#[derive(Clone, Debug, PartialEq)]
pub struct Jacobian {
    h: DMatrix<f64>,
}

impl Jacobian {
    /// Zeros for `rows` measurement components.
    pub fn zeros(rows: usize, layout: &StateLayout) -> Self {
        Self {
            h: DMatrix::zeros(rows, layout.n),
        }
    }
    /// Rows `row..row + m.nrows()` (at most 3) of a 3-block: `m`'s rows.
    pub fn set3(&mut self, row: usize, b: Block3, m: &Matrix3<f64>, rows: usize) {
        for i in 0..rows {
            for j in 0..3 {
                self.h[(row + i, b.0 + j)] = m[(i, j)];
            }
        }
    }
    /// Add to rows of a 3-block.
    pub fn add3(&mut self, row: usize, b: Block3, m: &Matrix3<f64>, rows: usize) {
        for i in 0..rows {
            for j in 0..3 {
                self.h[(row + i, b.0 + j)] += m[(i, j)];
            }
        }
    }
    /// One row of a 3-block.
    pub fn set_row3(&mut self, row: usize, b: Block3, v: &RowVector3<f64>) {
        for j in 0..3 {
            self.h[(row, b.0 + j)] = v[j];
        }
    }
    /// The entry of a scalar state in one row.
    pub fn set1(&mut self, row: usize, s: Scalar, v: f64) {
        self.h[(row, s.0)] = v;
    }
    /// A column of rows for a scalar state.
    pub fn set_col(&mut self, row: usize, s: Scalar, v: &[f64]) {
        for (i, x) in v.iter().enumerate() {
            self.h[(row + i, s.0)] = *x;
        }
    }
    /// The matrix.
    pub fn matrix(&self) -> &DMatrix<f64> {
        &self.h
    }
    /// The matrix, owned.
    pub fn into_matrix(self) -> DMatrix<f64> {
        self.h
    }
}

/// The continuous-time system matrix `F` written through layout handles (accumulated in place
/// over a propagation interval).
#[derive(Debug)]
pub struct SystemMatrix<'a> {
    f: &'a mut DMatrix<f64>,
}

impl<'a> SystemMatrix<'a> {
    /// Write into `f` (n x n).
    pub fn new(f: &'a mut DMatrix<f64>) -> Self {
        Self { f }
    }
    /// `F[r, c] += m`.
    pub fn add(&mut self, r: Block3, c: Block3, m: &Matrix3<f64>) {
        let mut v = self.f.fixed_view_mut::<3, 3>(r.0, c.0);
        v += m;
    }
    /// `F[r, s] += col` for a scalar state `s`.
    pub fn add_col(&mut self, r: Block3, s: Scalar, col: &Vector3<f64>) {
        for k in 0..3 {
            self.f[(r.0 + k, s.0)] += col[k];
        }
    }
    /// `F[s, s] += v`.
    pub fn add_diag(&mut self, s: Scalar, v: f64) {
        self.f[(s.0, s.0)] += v;
    }
}

/// Diagonal process-noise densities written through layout handles.
#[derive(Debug)]
pub struct NoiseDiagonal<'a> {
    q: &'a mut DMatrix<f64>,
}

impl<'a> NoiseDiagonal<'a> {
    /// Write into `q` (n x n).
    pub fn new(q: &'a mut DMatrix<f64>) -> Self {
        Self { q }
    }
    /// Add `v` to the diagonal of a block.
    pub fn add3(&mut self, b: Block3, v: f64) {
        for k in 0..3 {
            self.q[(b.0 + k, b.0 + k)] += v;
        }
    }
    /// Add `v` to a scalar's diagonal entry.
    pub fn add1(&mut self, s: Scalar, v: f64) {
        self.q[(s.0, s.0)] += v;
    }
}
