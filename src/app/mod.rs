//! The command implementations behind the `georef` binary, as library functions so
//! tests and benchmarks run exactly what the command line runs.

pub mod calibrate;
pub mod capture_replay;
pub mod capture_sim;
pub mod capture_tools;
pub mod euroc_eval;
pub mod euroc_export;
pub mod eval;
pub mod geometry;
pub mod installation;
pub mod kitti;
pub mod monitor;
pub mod replay;
pub mod scenario;
pub mod simulate;
pub mod vo;
