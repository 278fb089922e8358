#![no_main]
//! Fuzzes the parser `nerf_tests::fuzz::run` drives for `npz_dataset`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    nerf_tests::fuzz::run("npz_dataset", data);
});
