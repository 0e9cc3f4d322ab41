//! Sensor drivers and their wire formats. Each device's protocol is a pure codec here
//! (tested without hardware); the tokio driver tasks that read the ports follow with the
//! daemon issue.

pub mod can;
pub mod dmi;
pub mod events;
pub mod laser;
pub mod ln200;
pub mod nmea;
