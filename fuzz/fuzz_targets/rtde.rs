#![no_main]
//! See `armcal::fuzzing::rtde` for what this target feeds.

libfuzzer_sys::fuzz_target!(|data: &[u8]| armcal::fuzzing::rtde(data));
