//! The synthetic demo dataset (being written).

pub mod builder;
pub mod objects;
