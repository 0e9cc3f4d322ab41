#![no_main]
//! `cargo fuzz run nmea`: see `georef::fuzzing::nmea` for the invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::nmea(data));
