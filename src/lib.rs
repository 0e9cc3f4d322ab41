//! georef: geo-referenced position and orientation for a road survey vehicle by
//! fusing a strapdown IMU with GNSS, vision, DMI and tape events.
//!
//! Data flow: sensors (`datasets` readers for files, drivers later) → time ordering
//! → estimator (`ins`, `filter`) → outputs (`output`), with tools (`sim`, `eval`)
//! on the same core.

pub mod app;
pub mod attitude;
pub mod bus;
pub mod calib;
pub mod capture;
pub mod config;
pub mod daemon;
pub mod datasets;
pub mod drivers;
pub mod earth;
pub mod eval;
pub mod filter;
pub mod fusion;
#[doc(hidden)]
pub mod fuzzing;
pub mod geometry;
pub mod gpstime;
pub mod ins;
pub mod measurement;
pub mod output;
pub mod sim;
pub mod timeline;
pub mod vision;
