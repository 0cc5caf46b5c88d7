//! Helpers shared by the store tests.

pub mod nifti;
pub mod noise;
