//! Roadway geometry from a survey run (the seed's Chapter 3): horizontal curves
//! (segmentation, radius by several methods, superelevation check) from a
//! navigation solution, and cross-slope from the bumper laser profile.

pub mod cross_slope;
pub mod curves;
pub mod curves_plot;
pub mod curves_truth;
