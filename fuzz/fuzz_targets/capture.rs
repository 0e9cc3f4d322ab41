#![no_main]
//! `cargo fuzz run capture`: see `georef::fuzzing::capture` for the invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::capture(data));
