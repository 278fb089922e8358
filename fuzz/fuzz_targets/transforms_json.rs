#![no_main]
//! Fuzzes the parser `nerf_tests::fuzz::run` drives for `transforms_json`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    nerf_tests::fuzz::run("transforms_json", data);
});
