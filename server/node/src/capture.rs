//! The capture pipeline: a frame in, protocol messages out (a marker batch for every frame,
//! a cloud and a preview at their low rates).

use boothcap_protocol::{CloudMsg, Data, MarkerBatch, MarkerSample, Preview};
use boothcap_vision::cloud::{deproject, voxel_downsample};
use boothcap_vision::{ColorImage, Intrinsics, MarkerSpec, Tracker};

use crate::source::Frame;

/// Rates and sizes of the low-rate messages.
#[derive(Clone, Debug)]
pub struct CaptureConfig {
    pub cloud_hz: f64,
    pub preview_hz: f64,
    pub voxel_m: f32,
    /// Width of the preview JPEG, pixels (height keeps the aspect).
    pub preview_width: u32,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        Self {
            cloud_hz: 1.0,
            preview_hz: 2.0,
            voxel_m: 0.02,
            preview_width: 320,
        }
    }
}

/// Tracker plus the bookkeeping of sequence numbers and rates.
pub struct Capture {
    tracker: Tracker,
    intrinsics: Intrinsics,
    config: CaptureConfig,
    marker_seq: u64,
    cloud_seq: u64,
    preview_seq: u64,
    last_cloud_ns: Option<i64>,
    last_preview_ns: Option<i64>,
    mask: Vec<bool>,
}

impl Capture {
    /// `first_seq` is the first marker-batch sequence number (see `NodeOptions`).
    pub fn new(
        specs: Vec<MarkerSpec>,
        intrinsics: Intrinsics,
        config: CaptureConfig,
        first_seq: u64,
    ) -> Self {
        Self {
            tracker: Tracker::new(specs, intrinsics),
            intrinsics,
            config,
            marker_seq: first_seq,
            cloud_seq: 0,
            preview_seq: 0,
            last_cloud_ns: None,
            last_preview_ns: None,
            mask: Vec::new(),
        }
    }

    pub fn marker_names(&self) -> Vec<String> {
        self.tracker
            .specs()
            .iter()
            .map(|s| s.name.clone())
            .collect()
    }

    fn due(last: Option<i64>, t_ns: i64, hz: f64) -> bool {
        hz > 0.0 && last.is_none_or(|l| (t_ns - l) as f64 >= 1e9 / hz)
    }

    /// Processes one frame into the messages to send.
    pub fn process(&mut self, frame: &Frame) -> Vec<Data> {
        let observations = self
            .tracker
            .track(frame.color.view(), Some(frame.depth.view()));
        let markers = observations
            .iter()
            .map(|o| {
                let name = self.tracker.specs()[o.marker].name.clone();
                let (position_m, sigma_m) = match o.position_m {
                    Some(p) => (
                        [p.x as f32, p.y as f32, p.z as f32],
                        [o.sigma_m.x as f32, o.sigma_m.y as f32, o.sigma_m.z as f32],
                    ),
                    None => ([f32::NAN; 3], [0.0; 3]),
                };
                MarkerSample {
                    name,
                    flags: o.flags,
                    u_px: o.u as f32,
                    v_px: o.v as f32,
                    area_px: o.area_px,
                    position_m,
                    sigma_m,
                }
            })
            .collect();
        let t = frame.t_capture_ns;
        let mut out = vec![Data::Markers(MarkerBatch {
            seq: self.marker_seq,
            t_capture_ns: t,
            markers,
        })];
        self.marker_seq += 1;
        if Self::due(self.last_cloud_ns, t, self.config.cloud_hz) {
            self.last_cloud_ns = Some(t);
            let points = deproject(
                frame.depth.view(),
                Some(frame.color.view()),
                &self.intrinsics,
            );
            let points = voxel_downsample(&points, self.config.voxel_m);
            self.cloud_seq += 1;
            out.push(Data::Cloud(CloudMsg::quantise(
                self.cloud_seq,
                t,
                0.001,
                points
                    .iter()
                    .map(|p| ([p.position_m.x, p.position_m.y, p.position_m.z], p.rgb)),
            )));
        }
        if Self::due(self.last_preview_ns, t, self.config.preview_hz) {
            self.last_preview_ns = Some(t);
            if let Some(p) = self.preview(frame, t) {
                out.push(Data::Preview(p));
            }
        }
        out
    }

    /// A small JPEG of the colour frame with every marker's mask tinted in.
    fn preview(&mut self, frame: &Frame, t: i64) -> Option<Preview> {
        let mut img: ColorImage = ColorImage {
            width: frame.color.width,
            height: frame.color.height,
            data: frame.color.data.clone(),
        };
        for marker in 0..self.tracker.specs().len() {
            self.tracker
                .mask(frame.color.view(), marker, &mut self.mask);
            for (i, on) in self.mask.iter().enumerate() {
                if *on {
                    let px = &mut img.data[i * 3..i * 3 + 3];
                    px.copy_from_slice(&[255, 0, 255]);
                }
            }
        }
        let w = self.config.preview_width.min(img.width).max(1);
        let h =
            ((u64::from(img.height) * u64::from(w)) / u64::from(img.width.max(1))).max(1) as u32;
        let small = image::imageops::resize(
            &img.to_rgb_image(),
            w,
            h,
            image::imageops::FilterType::Triangle,
        );
        let mut jpeg = Vec::new();
        let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 70);
        small.write_with_encoder(encoder).ok()?;
        self.preview_seq += 1;
        Some(Preview {
            seq: self.preview_seq,
            t_capture_ns: t,
            width: w as u16,
            height: h as u16,
            jpeg,
        })
    }
}
