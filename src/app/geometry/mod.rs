//! `georef geometry …`: roadway geometry from a survey run.

pub mod cross_slope;
pub mod curves;

use anyhow::Result;
use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum GeometryCommand {
    /// Horizontal curves from a navigation solution: segmentation into tangents,
    /// spirals and arcs; radius by every method; superelevation check.
    Curves(curves::CurvesArgs),
    /// Cross-slope from a capture's bumper lasers and the IMU roll.
    CrossSlope(cross_slope::CrossSlopeArgs),
}

pub fn run(cmd: GeometryCommand) -> Result<()> {
    match cmd {
        GeometryCommand::Curves(a) => curves::run(a),
        GeometryCommand::CrossSlope(a) => cross_slope::run(a),
    }
}
