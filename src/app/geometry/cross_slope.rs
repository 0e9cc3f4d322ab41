//! `georef geometry cross-slope`.

use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct CrossSlopeArgs {
    /// The capture (MCAP) with `/laser/raw` and the IMU.
    #[arg(long)]
    pub capture: PathBuf,
    /// Output CSV.
    #[arg(long)]
    pub out: PathBuf,
    /// Folder for plots.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

pub fn run(_a: CrossSlopeArgs) -> Result<()> {
    bail!("geometry cross-slope: not built yet")
}
