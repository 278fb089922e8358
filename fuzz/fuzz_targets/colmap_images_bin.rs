#![no_main]
//! Fuzzes the parser `nerf_tests::fuzz::run` drives for `colmap_images_bin`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    nerf_tests::fuzz::run("colmap_images_bin", data);
});
