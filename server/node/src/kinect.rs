//! `kinect[:INDEX][:raw]`: a Kinect v1 through libfreenect's synchronous wrapper
//! (`libfreenect_sync`, Debian `libfreenect-dev`), built only with the cargo feature `kinect`.
//!
//! The default mode asks libfreenect for `FREENECT_DEPTH_REGISTERED`: depth in millimetres,
//! already aligned to the 640×480 colour image with the device's own factory registration, so
//! the frame is registered like the simulator's VGA cameras. `:raw` asks for the 11-bit
//! disparity instead (the only depth mode of the fakenect playback library shipped with Debian's
//! libfreenect 0.5, and what older recordings hold); it is converted to millimetres here with
//! Magnenat's fit `z = 0.1236 m · tan(raw / 2842.5 + 1.1863)` and left in the IR camera's frame,
//! described by typical Kinect v1 intrinsics and IR-to-colour extrinsics (Burrus), so the
//! tracker maps depth into colour as it does for a Kinect v2.
//!
//! Frames are stamped with the system clock when libfreenect hands them over; depth and colour
//! are taken as a pair, depth first (each call blocks for the stream's next frame).
//!
//! This is the workspace's one FFI boundary, so the one module allowed `unsafe` (ARCHITECTURE.md);
//! every block says why it is sound.
#![allow(unsafe_code)]

use std::ffi::{c_int, c_void};

use boothcap_geometry::math::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use boothcap_vision::{ColorImage, DepthCamera, DepthImage, Intrinsics};

use crate::source::{Frame, FrameSource, SourceError, SourceInfo, system_now_ns};

/// libfreenect's C interface: the synchronous wrapper and the enum values it takes.
mod ffi {
    use std::ffi::{c_int, c_void};

    pub const RESOLUTION_MEDIUM: c_int = 1;
    pub const VIDEO_RGB: c_int = 0;
    pub const DEPTH_11BIT: c_int = 0;
    pub const DEPTH_REGISTERED: c_int = 4;
    /// The 11-bit stream's "no reading".
    pub const DEPTH_RAW_NO_VALUE: u16 = 2047;

    #[link(name = "freenect_sync")]
    unsafe extern "C" {
        pub fn freenect_sync_get_video_with_res(
            video: *mut *mut c_void,
            timestamp: *mut u32,
            index: c_int,
            res: c_int,
            fmt: c_int,
        ) -> c_int;
        pub fn freenect_sync_get_depth_with_res(
            depth: *mut *mut c_void,
            timestamp: *mut u32,
            index: c_int,
            res: c_int,
            fmt: c_int,
        ) -> c_int;
        pub fn freenect_sync_stop();
    }
}

const WIDTH: u32 = 640;
const HEIGHT: u32 = 480;
const PIXELS: usize = (WIDTH * HEIGHT) as usize;

/// Which depth stream the source reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthMode {
    /// Millimetres aligned to colour by libfreenect (real hardware).
    Registered,
    /// 11-bit disparity, converted here and left in the IR camera's frame.
    Raw,
}

/// Depth in metres of an 11-bit Kinect v1 disparity value, `None` for "no reading" and values
/// outside the fit's range (in front of 0.4 m or past 10 m).
pub fn raw_disparity_to_m(raw: u16) -> Option<f64> {
    if raw >= ffi::DEPTH_RAW_NO_VALUE {
        return None;
    }
    let z = 0.1236 * (f64::from(raw) / 2842.5 + 1.1863).tan();
    (0.4..=10.0).contains(&z).then_some(z)
}

/// The 11-bit disparity whose depth is nearest to `z_m` (the inverse of
/// [`raw_disparity_to_m`], for writing test recordings).
pub fn m_to_raw_disparity(z_m: f64) -> u16 {
    let raw = ((z_m / 0.1236).atan() - 1.1863) * 2842.5;
    raw.round()
        .clamp(0.0, f64::from(ffi::DEPTH_RAW_NO_VALUE - 1)) as u16
}

/// Typical Kinect v1 IR (depth) intrinsics at 640×480 (Burrus's calibration).
pub fn kinect_v1_ir_intrinsics() -> Intrinsics {
    Intrinsics {
        width: WIDTH,
        height: HEIGHT,
        fx: 594.214,
        fy: 591.041,
        cx: 339.308,
        cy: 242.739,
    }
}

/// Typical Kinect v1 colour intrinsics at 640×480 (Burrus's calibration), for raw mode.
pub fn kinect_v1_rgb_intrinsics() -> Intrinsics {
    Intrinsics {
        width: WIDTH,
        height: HEIGHT,
        fx: 529.215,
        fy: 525.564,
        cx: 328.942,
        cy: 267.481,
    }
}

/// Typical Kinect v1 `color_from_depth` (Burrus's calibration): the colour camera about 2.5 cm
/// from the IR camera, turned by about 1°.
pub fn kinect_v1_color_from_depth() -> Isometry3<f64> {
    let r = Matrix3::new(
        0.999_846_288,
        0.001_263_536,
        -0.017_487_233, //
        -0.001_477_910,
        0.999_923_857,
        -0.012_251_380, //
        0.017_470_421,
        0.012_275_341,
        0.999_772_024,
    );
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Isometry3::from_parts(
        Translation3::new(0.019_985_2, -0.000_744_2, -0.010_916_7),
        rotation,
    )
}

/// A Kinect v1 read through libfreenect.
pub struct KinectSource {
    index: c_int,
    mode: DepthMode,
    /// Millimetres of every 11-bit value, for raw mode.
    raw_to_mm: Vec<u16>,
}

impl KinectSource {
    /// Opens device `index` and waits for its first depth and colour frames, so a missing or
    /// unusable device is an error here rather than a silent node.
    pub fn open(index: usize, mode: DepthMode) -> Result<Self, SourceError> {
        let index = c_int::try_from(index).map_err(|_| SourceError::Spec {
            spec: format!("kinect:{index}"),
            why: "device index out of range".into(),
        })?;
        let raw_to_mm = (0..=u16::MAX)
            .take(2048)
            .map(|raw| raw_disparity_to_m(raw).map_or(0, |z| (z * 1000.0).round() as u16))
            .collect();
        let mut source = Self {
            index,
            mode,
            raw_to_mm,
        };
        // The first call starts the device; its frame is dropped.
        source.grab()?;
        Ok(source)
    }

    fn error(&self, why: String) -> SourceError {
        SourceError::Kinect {
            index: self.index as usize,
            why,
        }
    }

    /// One depth frame then one colour frame, copied out of libfreenect's buffers.
    fn grab(&mut self) -> Result<Frame, SourceError> {
        let format = match self.mode {
            DepthMode::Registered => ffi::DEPTH_REGISTERED,
            DepthMode::Raw => ffi::DEPTH_11BIT,
        };
        let mut depth_ptr: *mut c_void = std::ptr::null_mut();
        let mut depth_ts = 0u32;
        // SAFETY: the wrapper writes a pointer to its own buffer of 640×480 u16 (both formats
        // asked for are one u16 per pixel at this resolution), valid until the next call on
        // this stream, and the timestamp; both out-pointers are live locals.
        let rc = unsafe {
            ffi::freenect_sync_get_depth_with_res(
                &mut depth_ptr,
                &mut depth_ts,
                self.index,
                ffi::RESOLUTION_MEDIUM,
                format,
            )
        };
        if rc != 0 || depth_ptr.is_null() {
            return Err(self.error(format!(
                "libfreenect gave no depth frame (code {rc}): is a Kinect v1 plugged in, with \
                 permission to its USB device{}?",
                if self.mode == DepthMode::Registered {
                    ", and does this libfreenect support registered depth (else use kinect:N:raw)"
                } else {
                    ""
                }
            )));
        }
        let t_capture_ns = system_now_ns();
        // SAFETY: see above; the slice is copied before any other call into the wrapper.
        let depth_raw = unsafe { std::slice::from_raw_parts(depth_ptr as *const u16, PIXELS) };
        let mut depth = DepthImage::new(WIDTH, HEIGHT, 0.001);
        match self.mode {
            DepthMode::Registered => depth.data.copy_from_slice(depth_raw),
            DepthMode::Raw => {
                for (out, &raw) in depth.data.iter_mut().zip(depth_raw) {
                    *out = self.raw_to_mm.get(usize::from(raw)).copied().unwrap_or(0);
                }
            }
        }

        let mut video_ptr: *mut c_void = std::ptr::null_mut();
        let mut video_ts = 0u32;
        // SAFETY: as for depth: a buffer of 640×480 RGB bytes, valid until the next call.
        let rc = unsafe {
            ffi::freenect_sync_get_video_with_res(
                &mut video_ptr,
                &mut video_ts,
                self.index,
                ffi::RESOLUTION_MEDIUM,
                ffi::VIDEO_RGB,
            )
        };
        if rc != 0 || video_ptr.is_null() {
            return Err(self.error(format!("libfreenect gave no colour frame (code {rc})")));
        }
        // SAFETY: see above.
        let rgb = unsafe { std::slice::from_raw_parts(video_ptr as *const u8, PIXELS * 3) };
        let mut color = ColorImage::new(WIDTH, HEIGHT);
        color.data.copy_from_slice(rgb);
        tracing::trace!(
            "kinect {}: depth ts {depth_ts}, colour ts {video_ts}",
            self.index
        );
        Ok(Frame {
            t_capture_ns,
            color,
            depth,
        })
    }
}

impl Drop for KinectSource {
    fn drop(&mut self) {
        // SAFETY: stops the wrapper's thread and closes its devices; no buffer of it is kept.
        unsafe { ffi::freenect_sync_stop() };
    }
}

impl FrameSource for KinectSource {
    fn info(&self) -> SourceInfo {
        let (intrinsics, depth_camera) = match self.mode {
            DepthMode::Registered => (Intrinsics::kinect_v1(), None),
            DepthMode::Raw => (
                kinect_v1_rgb_intrinsics(),
                Some(DepthCamera {
                    intrinsics: kinect_v1_ir_intrinsics(),
                    color_from_depth: kinect_v1_color_from_depth(),
                }),
            ),
        };
        SourceInfo {
            model: match self.mode {
                DepthMode::Registered => "kinect-v1".to_owned(),
                DepthMode::Raw => "kinect-v1-raw".to_owned(),
            },
            intrinsics,
            depth_registered: depth_camera.is_none(),
            depth_camera,
            booth_from_camera: None,
            markers: Vec::new(),
        }
    }

    fn now_ns(&self) -> i64 {
        system_now_ns()
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        self.grab().map(Some)
    }
}

/// Parses the argument of `kinect[:INDEX][:raw]`.
pub fn parse_arg(arg: &str) -> Result<(usize, DepthMode), String> {
    let mut index = 0;
    let mut mode = DepthMode::Registered;
    for part in arg.split(':').filter(|p| !p.is_empty()) {
        match part {
            "raw" => mode = DepthMode::Raw,
            "registered" => mode = DepthMode::Registered,
            n => {
                index = n.parse().map_err(|_| {
                    format!("{n:?} is neither a device index nor a depth mode (raw, registered)")
                })?
            }
        }
    }
    Ok((index, mode))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disparity_fit_round_trips_over_the_working_range() {
        for z in [0.5, 0.8, 1.0, 1.5, 2.0, 3.0, 4.0] {
            let raw = m_to_raw_disparity(z);
            let back = raw_disparity_to_m(raw).expect("in range");
            // One disparity step is a few mm at 4 m (the sensor's own quantisation).
            let step = raw_disparity_to_m(raw + 1).expect("in range") - back;
            assert!((back - z).abs() <= step, "z {z}: raw {raw} gives {back}");
        }
        assert_eq!(raw_disparity_to_m(2047), None);
        assert_eq!(raw_disparity_to_m(0), None, "0 is in front of 0.4 m");
    }

    #[test]
    fn ir_to_colour_extrinsic_is_a_rotation_of_about_one_degree() {
        let c = kinect_v1_color_from_depth();
        let angle_deg = c.rotation.angle().to_degrees();
        assert!((0.5..1.5).contains(&angle_deg), "{angle_deg}");
        assert!((c.translation.vector.norm() - 0.0228).abs() < 1e-3);
    }

    #[test]
    fn parses_index_and_mode() {
        assert_eq!(parse_arg(""), Ok((0, DepthMode::Registered)));
        assert_eq!(parse_arg("1"), Ok((1, DepthMode::Registered)));
        assert_eq!(parse_arg("raw"), Ok((0, DepthMode::Raw)));
        assert_eq!(parse_arg("2:raw"), Ok((2, DepthMode::Raw)));
        assert!(parse_arg("x").unwrap_err().contains("\"x\""));
    }
}
