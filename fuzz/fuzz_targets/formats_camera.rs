//! Fuzz target: the camera-file readers of `boothcap-formats` (boothcap's camera JSON and PCL's
//! `intrinsics.xml`, for `track --camera` and `replay:` sources). Any text gives a camera or an
//! error, never a panic.
#![no_main]

use boothcap_formats::camera::{read_camera_file, read_camera_json, read_pcl_intrinsics};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let text = String::from_utf8_lossy(bytes);
    let _ = read_camera_file(&text);
    let _ = read_camera_json(&text);
    let _ = read_pcl_intrinsics(&text);
});
