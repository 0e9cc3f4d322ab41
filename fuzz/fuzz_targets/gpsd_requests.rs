#![no_main]
//! `cargo fuzz run gpsd_requests`: see `georef::fuzzing::gpsd_requests` for the
//! invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::gpsd_requests(data));
