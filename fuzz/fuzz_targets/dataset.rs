#![no_main]
//! See `armcal::fuzzing::dataset` for what this target feeds.

libfuzzer_sys::fuzz_target!(|data: &[u8]| armcal::fuzzing::dataset(data));
