#![no_main]
//! Fuzzes the parser `nerf_tests::fuzz::run` drives for `colmap_images_txt`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    nerf_tests::fuzz::run("colmap_images_txt", data);
});
