#![no_main]
//! See `armcal::fuzzing::detect_gray` for what this target feeds.

libfuzzer_sys::fuzz_target!(|data: &[u8]| armcal::fuzzing::detect_gray(data));
