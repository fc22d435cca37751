//! The simulator (NavLab paper section 2): trajectory, sensors, scenario files, and the run
//! that turns a scenario into a dataset.

pub mod builtin;
pub mod run;
pub mod scenario;
pub mod sensors;
pub mod timing;
pub mod trajectory;
