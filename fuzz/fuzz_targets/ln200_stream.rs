#![no_main]
//! `cargo fuzz run ln200_stream`: see `georef::fuzzing::ln200_stream` for the invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::ln200_stream(data));
