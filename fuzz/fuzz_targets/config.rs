#![no_main]
//! See `armcal::fuzzing::config` for what this target feeds.

libfuzzer_sys::fuzz_target!(|data: &[u8]| armcal::fuzzing::config(data));
