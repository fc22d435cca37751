//! Integration tests of aidnav-core: one binary, one module per topic.

mod align;
mod common;
mod dataset;
mod error_state;
mod estimator;
mod export;
mod gade_examples;
mod gating;
mod geodesy;
mod gravity;
mod hostile_dataset;
mod hostile_readers;
mod land;
mod preproc;
mod rest;
mod simulator;
mod smoother;
mod strapdown_analytic;
mod timing;
