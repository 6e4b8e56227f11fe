#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| sd360_core::fuzz::image(data));
