//! Importing recorded data into the dataset format.

pub mod mat;
pub mod navego;
