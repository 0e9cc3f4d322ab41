#![no_main]
//! `cargo fuzz run laser`: see `georef::fuzzing::laser` for the invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::laser(data));
