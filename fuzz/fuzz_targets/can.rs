#![no_main]
//! `cargo fuzz run can`: see `georef::fuzzing::can` for the invariants checked.

libfuzzer_sys::fuzz_target!(|data: &[u8]| georef::fuzzing::can(data));
