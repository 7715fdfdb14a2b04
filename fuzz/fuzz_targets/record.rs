#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| acssil_fuzz::record(data));
