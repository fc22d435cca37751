//! Integration tests of aidnav-core: one binary, one module per topic.

mod gade_examples;
mod geodesy;
mod gravity;
mod strapdown_analytic;
