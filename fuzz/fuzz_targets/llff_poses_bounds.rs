#![no_main]
//! Fuzzes the parser `nerf_tests::fuzz::run` drives for `llff_poses_bounds`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    nerf_tests::fuzz::run("llff_poses_bounds", data);
});
