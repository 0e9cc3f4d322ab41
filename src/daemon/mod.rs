//! `georef run`: the daemon. Driver tasks (tokio) read the devices and publish decoded
//! samples and raw bytes on the bus; the fusion loop thread turns IMU and
//! measurements into a solution per IMU epoch; output tasks serve it (gpsd JSON, NMEA,
//! solution log); the recorder writes the raw bytes to MCAP; health goes to the log and
//! the bus. `georef replay` drives the same pipelines, bus and loop from a capture.

pub mod camera;
pub mod can;
pub mod config;
pub mod fusion;
pub mod fusion_loop;
pub mod link;
pub mod pipeline;
pub mod recorder;
pub mod replay;
pub mod run;
pub mod serial;
pub mod systemd;
pub mod vo_worker;
