//! Importing recorded data into the dataset format.

pub mod common;
pub mod csv_map;
pub mod kfgins;
pub mod mat;
pub mod navego;
