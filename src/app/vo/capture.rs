//! `--format capture`: camera frames, LN-200 gyro and truth from a georef capture.

use super::Dataset;
use anyhow::{Result, bail};
use std::path::Path;

pub fn open(path: &Path) -> Result<Dataset> {
    bail!("{}: --format capture is not built yet", path.display())
}
