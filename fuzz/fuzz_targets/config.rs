#![no_main]
//! `cargo fuzz run config`: see `georef::fuzzing::config` for the invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::config(data));
