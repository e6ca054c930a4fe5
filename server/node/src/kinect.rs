//! `kinect[:INDEX][:raw]`: a Kinect v1 through libfreenect's callback API (Debian
//! `libfreenect-dev`), built only with the cargo feature `kinect`.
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
//! One grab thread owns the libfreenect context and device and runs its event loop; the depth
//! and video callbacks copy each frame while libfreenect guarantees its buffer, and a frame
//! goes to the node once a depth and a colour image have both arrived since the last one,
//! stamped with the system clock at the depth image's arrival. When the event loop fails (an
//! unplugged device, the end of a fakenect recording) or no frame comes for [`STALL_TIMEOUT`],
//! the source says so and ends.
//!
//! This is the workspace's one FFI boundary, so the one module allowed `unsafe` (ARCHITECTURE.md);
//! every block says why it is sound.
#![allow(unsafe_code)]

use std::ffi::{c_int, c_void};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::time::Duration;

use boothcap_geometry::math::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use boothcap_vision::{ColorImage, DepthCamera, DepthImage, Intrinsics};

use crate::source::{Frame, FrameSource, SourceError, SourceInfo, system_now_ns};

/// libfreenect's C interface: the callback API and the enum values it takes.
mod ffi {
    use std::ffi::{c_int, c_void};

    pub const RESOLUTION_MEDIUM: c_int = 1;
    pub const VIDEO_RGB: c_int = 0;
    pub const DEPTH_11BIT: c_int = 0;
    pub const DEPTH_REGISTERED: c_int = 4;
    pub const DEVICE_CAMERA: c_int = 0x02;
    /// The 11-bit stream's "no reading".
    pub const DEPTH_RAW_NO_VALUE: u16 = 2047;

    /// `freenect_frame_mode`, passed by value.
    #[repr(C)]
    #[derive(Clone, Copy, Debug)]
    pub struct FrameMode {
        pub reserved: u32,
        pub resolution: c_int,
        pub format: i32,
        pub bytes: i32,
        pub width: i16,
        pub height: i16,
        pub data_bits_per_pixel: i8,
        pub padding_bits_per_pixel: i8,
        pub framerate: i8,
        pub is_valid: i8,
    }

    pub type FrameCallback = extern "C" fn(dev: *mut c_void, data: *mut c_void, timestamp: u32);

    #[link(name = "freenect")]
    unsafe extern "C" {
        pub fn freenect_init(ctx: *mut *mut c_void, usb_ctx: *mut c_void) -> c_int;
        pub fn freenect_shutdown(ctx: *mut c_void) -> c_int;
        pub fn freenect_select_subdevices(ctx: *mut c_void, subdevs: c_int);
        pub fn freenect_num_devices(ctx: *mut c_void) -> c_int;
        pub fn freenect_open_device(ctx: *mut c_void, dev: *mut *mut c_void, index: c_int)
        -> c_int;
        pub fn freenect_close_device(dev: *mut c_void) -> c_int;
        pub fn freenect_find_depth_mode(res: c_int, fmt: c_int) -> FrameMode;
        pub fn freenect_find_video_mode(res: c_int, fmt: c_int) -> FrameMode;
        pub fn freenect_set_depth_mode(dev: *mut c_void, mode: FrameMode) -> c_int;
        pub fn freenect_set_video_mode(dev: *mut c_void, mode: FrameMode) -> c_int;
        pub fn freenect_set_depth_callback(dev: *mut c_void, cb: FrameCallback);
        pub fn freenect_set_video_callback(dev: *mut c_void, cb: FrameCallback);
        pub fn freenect_set_user(dev: *mut c_void, user: *mut c_void);
        pub fn freenect_set_depth_buffer(dev: *mut c_void, buf: *mut c_void) -> c_int;
        pub fn freenect_set_video_buffer(dev: *mut c_void, buf: *mut c_void) -> c_int;
        pub fn freenect_get_user(dev: *mut c_void) -> *mut c_void;
        pub fn freenect_start_depth(dev: *mut c_void) -> c_int;
        pub fn freenect_start_video(dev: *mut c_void) -> c_int;
        pub fn freenect_stop_depth(dev: *mut c_void) -> c_int;
        pub fn freenect_stop_video(dev: *mut c_void) -> c_int;
        pub fn freenect_process_events(ctx: *mut c_void) -> c_int;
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

/// How long the source waits for a frame before it says the Kinect stopped delivering.
pub const STALL_TIMEOUT: Duration = Duration::from_secs(3);

/// How long opening waits for the first frame.
const START_TIMEOUT: Duration = Duration::from_secs(10);

/// A Kinect v1 read through libfreenect (see the module's documentation).
pub struct KinectSource {
    index: usize,
    mode: DepthMode,
    frames: Receiver<Result<Frame, SourceError>>,
    stop: Arc<AtomicBool>,
}

/// What the callbacks fill, owned by the grab thread and lent to libfreenect as the device's
/// user pointer.
struct Pending {
    mode: DepthMode,
    /// Millimetres of every 11-bit value, for raw mode.
    raw_to_mm: Vec<u16>,
    depth: Option<(i64, DepthImage)>,
    color: Option<ColorImage>,
}

impl Pending {
    /// The depth and colour pair, once both have come since the last one.
    fn take_pair(&mut self) -> Option<Frame> {
        if self.depth.is_none() || self.color.is_none() {
            return None;
        }
        let (t_capture_ns, depth) = self.depth.take()?;
        let color = self.color.take()?;
        Some(Frame {
            t_capture_ns,
            color,
            depth,
        })
    }
}

extern "C" fn on_depth(dev: *mut c_void, data: *mut c_void, _timestamp: u32) {
    let t_capture_ns = system_now_ns();
    if data.is_null() {
        return;
    }
    // SAFETY: the user pointer is the grab thread's `Pending`, alive while the device is open
    // and only touched on this thread (libfreenect calls back from `freenect_process_events`);
    // `data` is libfreenect's buffer of 640×480 u16 (both depth modes used are one u16 per
    // pixel), valid for the duration of the callback, and copied before it returns.
    let (pending, raw) = unsafe {
        let pending = &mut *(ffi::freenect_get_user(dev) as *mut Pending);
        (
            pending,
            std::slice::from_raw_parts(data as *const u16, PIXELS),
        )
    };
    let mut depth = DepthImage::new(WIDTH, HEIGHT, 0.001);
    match pending.mode {
        DepthMode::Registered => depth.data.copy_from_slice(raw),
        DepthMode::Raw => {
            for (out, &r) in depth.data.iter_mut().zip(raw) {
                *out = pending.raw_to_mm.get(usize::from(r)).copied().unwrap_or(0);
            }
        }
    }
    pending.depth = Some((t_capture_ns, depth));
}

extern "C" fn on_video(dev: *mut c_void, data: *mut c_void, _timestamp: u32) {
    if data.is_null() {
        return;
    }
    // SAFETY: as in `on_depth`; `data` is 640×480 RGB bytes for the duration of the callback.
    let (pending, rgb) = unsafe {
        let pending = &mut *(ffi::freenect_get_user(dev) as *mut Pending);
        (
            pending,
            std::slice::from_raw_parts(data as *const u8, PIXELS * 3),
        )
    };
    let mut color = ColorImage::new(WIDTH, HEIGHT);
    color.data.copy_from_slice(rgb);
    pending.color = Some(color);
}

/// The libfreenect context and open device, on the grab thread; closed on drop.
struct Device {
    ctx: *mut c_void,
    dev: *mut c_void,
    /// Boxed so its address, the device's user pointer, stays put.
    pending: Box<Pending>,
    /// The buffers libfreenect writes frames into (its own defaults are not there in every
    /// build: fakenect's are null); apart from `pending`, so a callback's view of the frame
    /// never aliases what it writes.
    depth_buffer: Box<[u16]>,
    video_buffer: Box<[u8]>,
    streaming: bool,
}

impl Device {
    fn open(index: usize, mode: DepthMode) -> Result<Self, String> {
        let raw_to_mm = (0..=u16::MAX)
            .take(2048)
            .map(|raw| raw_disparity_to_m(raw).map_or(0, |z| (z * 1000.0).round() as u16))
            .collect();
        let c_index = c_int::try_from(index).map_err(|_| "device index out of range".to_owned())?;
        let mut ctx: *mut c_void = std::ptr::null_mut();
        // SAFETY: `ctx` is a live out-pointer; a null USB context asks libfreenect for its own.
        if unsafe { ffi::freenect_init(&mut ctx, std::ptr::null_mut()) } < 0 || ctx.is_null() {
            return Err("libfreenect could not start (freenect_init failed)".into());
        }
        let mut device = Self {
            ctx,
            dev: std::ptr::null_mut(),
            pending: Box::new(Pending {
                mode,
                raw_to_mm,
                depth: None,
                color: None,
            }),
            depth_buffer: vec![0; PIXELS].into_boxed_slice(),
            video_buffer: vec![0; PIXELS * 3].into_boxed_slice(),
            streaming: false,
        };
        // SAFETY: `ctx` is the context just made; `dev` is a live out-pointer.
        let opened = unsafe {
            ffi::freenect_select_subdevices(ctx, ffi::DEVICE_CAMERA);
            let found = ffi::freenect_num_devices(ctx);
            if found <= c_index {
                return Err(format!(
                    "no Kinect v1 number {index}: libfreenect finds {} (is one plugged in, with \
                     permission to its USB device?)",
                    found.max(0)
                ));
            }
            ffi::freenect_open_device(ctx, &mut device.dev, c_index)
        };
        if opened < 0 || device.dev.is_null() {
            device.dev = std::ptr::null_mut();
            return Err(format!(
                "libfreenect could not open Kinect {index} (code {opened})"
            ));
        }
        let depth_format = match mode {
            DepthMode::Registered => ffi::DEPTH_REGISTERED,
            DepthMode::Raw => ffi::DEPTH_11BIT,
        };
        // SAFETY: `dev` is open; the modes are libfreenect's own; the user pointer is the boxed
        // `Pending`, which outlives the device (it is dropped after `close` in `Drop`).
        unsafe {
            let depth_mode = ffi::freenect_find_depth_mode(ffi::RESOLUTION_MEDIUM, depth_format);
            if depth_mode.is_valid == 0 || ffi::freenect_set_depth_mode(device.dev, depth_mode) < 0
            {
                return Err(match mode {
                    DepthMode::Registered => "this libfreenect cannot give registered depth; use \
                                              kinect:N:raw"
                        .to_owned(),
                    DepthMode::Raw => "this libfreenect cannot give 11-bit depth".to_owned(),
                });
            }
            let video_mode = ffi::freenect_find_video_mode(ffi::RESOLUTION_MEDIUM, ffi::VIDEO_RGB);
            if video_mode.is_valid == 0 || ffi::freenect_set_video_mode(device.dev, video_mode) < 0
            {
                return Err("this libfreenect cannot give 640×480 RGB video".into());
            }
            let user: *mut Pending = &mut *device.pending;
            ffi::freenect_set_user(device.dev, user as *mut c_void);
            // The buffers are sized for these modes and never reallocated while the device is
            // open (they are dropped after it closes).
            ffi::freenect_set_depth_buffer(
                device.dev,
                device.depth_buffer.as_mut_ptr() as *mut c_void,
            );
            ffi::freenect_set_video_buffer(
                device.dev,
                device.video_buffer.as_mut_ptr() as *mut c_void,
            );
            ffi::freenect_set_depth_callback(device.dev, on_depth);
            ffi::freenect_set_video_callback(device.dev, on_video);
            if ffi::freenect_start_depth(device.dev) < 0
                || ffi::freenect_start_video(device.dev) < 0
            {
                return Err("libfreenect could not start the streams".into());
            }
        }
        device.streaming = true;
        Ok(device)
    }

    /// Runs the event loop until a depth and colour pair is complete.
    fn next(&mut self) -> Result<Frame, String> {
        loop {
            // SAFETY: `ctx` is live; callbacks run inside, on this thread (see `on_depth`).
            let rc = unsafe { ffi::freenect_process_events(self.ctx) };
            if rc < 0 {
                return Err(format!(
                    "libfreenect's event loop failed (code {rc}): the Kinect was unplugged, or \
                     its recording ended"
                ));
            }
            if let Some(frame) = self.pending.take_pair() {
                return Ok(frame);
            }
        }
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        // SAFETY: stops and closes what `open` started, in reverse order, on the thread that
        // opened it; `pending` is dropped after this, when nothing refers to it any more.
        unsafe {
            if !self.dev.is_null() {
                if self.streaming {
                    ffi::freenect_stop_depth(self.dev);
                    ffi::freenect_stop_video(self.dev);
                }
                ffi::freenect_close_device(self.dev);
            }
            ffi::freenect_shutdown(self.ctx);
        }
    }
}

impl KinectSource {
    /// Opens device `index` and waits for its first depth and colour frames, so a missing or
    /// unusable device is an error here rather than a silent node.
    pub fn open(index: usize, mode: DepthMode) -> Result<Self, SourceError> {
        let error = |why: String| SourceError::Kinect { index, why };
        let (tx, frames) = sync_channel::<Result<Frame, SourceError>>(2);
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        std::thread::Builder::new()
            .name(format!("kinect-{index}"))
            .spawn(move || {
                // Everything libfreenect touches lives and dies on this thread.
                let mut device = match Device::open(index, mode) {
                    Ok(d) => d,
                    Err(why) => {
                        let _ = tx.send(Err(SourceError::Kinect { index, why }));
                        return;
                    }
                };
                while !stopping.load(Ordering::Relaxed) {
                    let frame = device
                        .next()
                        .map_err(|why| SourceError::Kinect { index, why });
                    let failed = frame.is_err();
                    if tx.send(frame).is_err() || failed {
                        return;
                    }
                }
            })
            .map_err(|e| error(format!("cannot start the grab thread: {e}")))?;
        let source = Self {
            index,
            mode,
            frames,
            stop,
        };
        // The first frame proves the device works (a Kinect takes a second or two to start
        // streaming); it is dropped.
        match source.frames.recv_timeout(START_TIMEOUT) {
            Ok(frame) => drop(frame?),
            Err(_) => {
                return Err(error(format!(
                    "no first frame within {} s",
                    START_TIMEOUT.as_secs()
                )));
            }
        }
        Ok(source)
    }
}

impl Drop for KinectSource {
    fn drop(&mut self) {
        // The grab thread stops after its current frame, or when its next send finds the
        // channel closed, and closes the device.
        self.stop.store(true, Ordering::Relaxed);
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
            // libfreenect reports no lens model: pinhole.
            distortion: Default::default(),
            depth_registered: depth_camera.is_none(),
            depth_camera,
            // libfreenect states no readout time for the colour sensor.
            colour_readout_ns: 0,
            booth_from_camera: None,
            correction_hint: None,
            markers: Vec::new(),
        }
    }

    fn now_ns(&self) -> i64 {
        system_now_ns()
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        match self.frames.recv_timeout(STALL_TIMEOUT) {
            Ok(frame) => frame.map(Some),
            Err(RecvTimeoutError::Timeout) => Err(SourceError::Kinect {
                index: self.index,
                why: format!(
                    "no frame for {} s: the Kinect stopped delivering",
                    STALL_TIMEOUT.as_secs()
                ),
            }),
            Err(RecvTimeoutError::Disconnected) => Err(SourceError::Kinect {
                index: self.index,
                why: "the grab thread ended".into(),
            }),
        }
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
