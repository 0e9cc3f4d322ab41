#![no_main]
//! `cargo fuzz run ln200_payload`: see `georef::fuzzing::ln200_payload` for the invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::ln200_payload(data));
