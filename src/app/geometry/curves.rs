//! `georef geometry curves`.

use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct CurvesArgs {
    /// Navigation solution (KF-GINS nav format).
    #[arg(long)]
    pub nav: PathBuf,
    /// IMU increments (KF-GINS imu format).
    #[arg(long)]
    pub imu: Option<PathBuf>,
    /// DMI ticks, CSV `sow,ticks`.
    #[arg(long)]
    pub dmi: Option<PathBuf>,
    /// Output CSV.
    #[arg(long)]
    pub out: PathBuf,
    /// Folder for plots.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

pub fn run(_a: CurvesArgs) -> Result<()> {
    bail!("geometry curves: not built yet")
}
