#![no_main]
//! Fuzzes the parser `nerf_tests::fuzz::run` drives for `colmap_points3d_txt`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    nerf_tests::fuzz::run("colmap_points3d_txt", data);
});
