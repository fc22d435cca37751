//! aidnav-core: the navigation mathematics of aidnav, after FFI's NavLab.
//!
//! - [`frames`]: frame-tagged vectors and rotation matrices (`Rot<A, B>` is `c_ab`).
//! - [`rotation`]: rotation-vector exponential/logarithm, quaternions, orthonormalisation,
//!   roll/pitch/yaw for input and output.
//! - [`earth`]: WGS-84 ellipsoid, normal gravity, radii, latitude-free curvature, Earth rate.
//! - [`nvector`]: n-vector position (Gade 2010), exact ECEF conversions in both directions.
//! - [`strapdown`]: the navigation equations in the wander-azimuth frame.
//! - [`analytic`]: closed-form reference motions with exact IMU increments.
//! - [`sim`]: trajectory and sensor simulator, scenario files.
//! - [`dataset`]: the MCAP dataset format (CDR + ros2msg), CSV output.
//! - [`policy`]: the one policy for bad input (what is fatal, what is refused and counted).
//! - [`manifest`]: run manifests, so that outputs of different runs are never mixed.
//!
//! Units are SI inside (m, s, rad); frames follow `DESIGN.md`: `c_ab` maps components in B
//! to components in A, and names read `<quantity>_<from><to>_<decomposed-in>`.
#![deny(missing_docs)]

pub mod align;
pub mod analytic;
pub mod dataset;
pub mod earth;
pub mod export;
pub mod filter;
pub mod frames;
pub mod import;
pub mod manifest;
pub mod montecarlo;
pub mod nvector;
pub mod offline;
pub mod policy;
pub mod preproc;
pub mod rotation;
pub mod sim;
pub mod smoother;
pub mod stats;
pub mod strapdown;

pub use frames::{B, E, Frame, I, L, N, Rot, Vec3};
