//! Error-state (indirect) extended Kalman filter with feedback (NavLab paper section 3).
//!
//! The navigation equations ([`crate::strapdown`]) run at IMU rate on increments compensated
//! with the estimated IMU errors; the filter estimates the errors of that solution and feeds
//! every estimate back at once (the error state is zero between updates).
//!
//! - [`error_state`]: what the error state means, how a correction is applied, how an error is
//!   measured (one convention for the filter, the smoother and the Monte Carlo draws);
//! - [`layout`]: where each block of the error state sits, as typed handles;
//! - [`config`]: the assumed IMU and sensor error models, initial uncertainty, timing options;
//! - [`engine`]: the filter itself (propagation, covariance, updates, gating);
//! - [`models`]: the measurement models, each linearised at an explicit point;
//! - [`estimator`]: the record-stream driver (real timing: IMU gaps, late and out-of-order
//!   measurements by replay, outputs);
//! - [`settings`]: the `[estimator]` table of a scenario or settings file;
//! - [`output`]: the `filter.csv` / `smoothed.csv` columns.
//!
//! Error states, all in the wander-azimuth frame L of the estimate: position `dp` [m]
//! (horizontal, equivalent to two small angles of L through the ellipsoid's curvature tensor,
//! nonsingular everywhere), velocity `dv` [m/s], psi-angle attitude `psi` [rad]; then as
//! configured gyro and accelerometer random-constant and Gauss-Markov biases and scale factors
//! in B, and per sensor its bias, scale factor, mounting misalignment and lever-arm error.

pub mod config;
pub mod engine;
pub mod error_state;
pub mod estimator;
pub mod layout;
pub mod models;
pub mod output;
pub mod settings;

pub use config::{
    DEFAULT_SLIP_S, FilterConfig, ImuErrorModel, InitialSigmas, SensorModel, TimingOptions,
};
pub use engine::{Compensation, Filter, FilterError, Gate, LogEntry, UpdateOutcome};
pub use error_state::{NavError, inject, nav_error, with_error};
pub use layout::StateLayout;
