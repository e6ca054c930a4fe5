//! The capture pipeline: a frame in, protocol messages out (a marker batch for every frame,
//! a cloud and a preview at their low rates).

use boothcap_geometry::math::Point3;
use boothcap_protocol::{CloudMsg, Data, MarkerBatch, MarkerSample, NodeConfig, Preview};
use boothcap_vision::{CloudBuilder, ColorImage, DepthCamera, Intrinsics, MarkerSpec, Tracker};

use crate::Frame;

/// Rates and sizes of the low-rate messages.
#[derive(Clone, Debug)]
pub struct CaptureConfig {
    pub cloud_hz: f64,
    pub preview_hz: f64,
    pub voxel_m: f32,
    /// The box clouds are cropped to, in the depth camera's frame (min, max corners), metres;
    /// `None` for the camera's whole view out to [`CaptureConfig::max_range_m`].
    pub crop_box_m: Option<(Point3<f32>, Point3<f32>)>,
    /// The far end of the default crop box (Kinect v2 reads 0.5–4.5 m).
    pub max_range_m: f32,
    /// Width of the preview JPEG, pixels (height keeps the aspect).
    pub preview_width: u32,
}

impl CaptureConfig {
    /// The crop box of clouds for a depth camera with intrinsics `depth_k`: the configured one,
    /// or the camera's view frustum from 0.1 m to the maximum range.
    pub fn crop_box_for(&self, depth_k: &Intrinsics) -> (Point3<f32>, Point3<f32>) {
        self.crop_box_m.unwrap_or_else(|| {
            let far = f64::from(self.max_range_m);
            let half = |c: f64, size: u32, f: f64| (c + 0.5).max(f64::from(size) - 0.5 - c) / f;
            let x = (half(depth_k.cx, depth_k.width, depth_k.fx) * far) as f32;
            let y = (half(depth_k.cy, depth_k.height, depth_k.fy) * far) as f32;
            (
                Point3::new(-x, -y, 0.1),
                Point3::new(x, y, self.max_range_m),
            )
        })
    }
}

impl Default for CaptureConfig {
    fn default() -> Self {
        Self {
            cloud_hz: 1.0,
            preview_hz: 2.0,
            voxel_m: 0.02,
            crop_box_m: None,
            max_range_m: 4.5,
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
    clouds: CloudBuilder,
    /// The depth camera when depth is not registered to colour.
    depth_camera: Option<DepthCamera>,
    /// The colour camera's lens, as its source reports it: clouds of depth registered to colour
    /// are undistorted with it.
    lens: boothcap_vision::Distortion,
    /// The frames' exposure grid, which takes the arrival jitter out of their stamps.
    frame_clock: boothcap_geometry::frame_clock::FrameClock,
    /// The colour camera's rolling-shutter readout, first row to last, as its source reports
    /// it, ns (0: a global shutter).
    readout_ns: i64,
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
            clouds: CloudBuilder::new(),
            depth_camera: None,
            lens: boothcap_vision::Distortion::default(),
            frame_clock: Default::default(),
            readout_ns: 0,
        }
    }

    /// The colour camera reads its rows out over `readout_ns` (a rolling shutter, as its
    /// source reports it): each marker is stamped with its centroid row's instant, row `v` of
    /// `H` being exposed `(v + 0.5 − H/2) / H · readout_ns` after the frame's instant (its
    /// middle row's), carried as the sample's `t_offset_ns`.
    pub fn with_readout(mut self, readout_ns: i64) -> Self {
        self.readout_ns = readout_ns.clamp(0, 1_000_000_000);
        self
    }

    /// When the row through `v_px` of an image `height` rows high was exposed, after the
    /// frame's instant, ns.
    fn row_offset_ns(&self, v_px: f64, height: u32) -> i32 {
        if self.readout_ns == 0 || height == 0 {
            return 0;
        }
        let h = f64::from(height);
        let row = (v_px + 0.5).clamp(0.0, h);
        ((row / h - 0.5) * self.readout_ns as f64).round() as i32
    }

    /// The colour camera's lens distorts with `lens` (its source's calibration): ball centres
    /// are put on the undistorted rays ([`Tracker::with_distortion`]), and so are the points of
    /// clouds whose depth is registered to colour (through the same lens).
    pub fn with_distortion(mut self, lens: boothcap_vision::Distortion) -> Self {
        self.tracker = self.tracker.with_distortion(lens);
        self.lens = lens;
        self
    }

    /// Depth frames come from a camera of their own, not registered to colour (Kinect v2): the
    /// tracker maps depth pixels into colour, and clouds are deprojected with the depth camera's
    /// intrinsics and carry no colour (black; the dashboard can colour clouds per camera).
    pub fn with_depth_camera(mut self, depth_camera: DepthCamera) -> Self {
        self.tracker = self.tracker.with_depth_camera(depth_camera);
        self.depth_camera = Some(depth_camera);
        self
    }

    pub fn marker_names(&self) -> Vec<String> {
        self.tracker
            .specs()
            .iter()
            .map(|s| s.name.clone())
            .collect()
    }

    /// The tracking configuration in use, as the node reports it to the aggregator.
    pub fn node_config(&self) -> NodeConfig {
        NodeConfig {
            markers: self.tracker.specs().iter().map(|s| s.to_string()).collect(),
            cloud_hz: self.config.cloud_hz,
            preview_hz: self.config.preview_hz,
            voxel_m: f64::from(self.config.voxel_m),
        }
    }

    /// Applies a configuration pushed by the aggregator: the marker specs (tracks of markers
    /// whose spec is unchanged carry on) and the cloud and preview rates. Nothing is applied
    /// when a spec does not parse or a number is out of range.
    pub fn apply(&mut self, config: &NodeConfig) -> Result<(), String> {
        let specs = parse_config(config)?;
        self.tracker.set_specs(specs);
        self.config.cloud_hz = config.cloud_hz;
        self.config.preview_hz = config.preview_hz;
        self.config.voxel_m = config.voxel_m as f32;
        Ok(())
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
                    t_offset_ns: self.row_offset_ns(o.v, frame.color.height),
                }
            })
            .collect();
        // Sources stamp frames when they arrive, a few milliseconds of USB and driver jitter
        // after a fixed latency; the frame's place on the camera's exposure grid has none.
        let t = self.frame_clock.stamp(frame.t_capture_ns);
        let mut out = vec![Data::Markers(MarkerBatch {
            seq: self.marker_seq,
            t_capture_ns: t,
            markers,
        })];
        self.marker_seq += 1;
        if Self::due(self.last_cloud_ns, t, self.config.cloud_hz) {
            self.last_cloud_ns = Some(t);
            let (depth_k, color) = match &self.depth_camera {
                Some(dc) => (dc.intrinsics, None),
                None => (self.intrinsics, Some(frame.color.view())),
            };
            let (min, max) = self.config.crop_box_for(&depth_k);
            let mut points = self.clouds.build(
                frame.depth.view(),
                color,
                &depth_k,
                min,
                max,
                self.config.voxel_m,
            );
            // A Kinect v2's depth camera has a lens of its own, which no source reports yet.
            if self.depth_camera.is_none() {
                boothcap_vision::undistort_points(&mut points, &self.lens);
            }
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

    /// A small JPEG of the colour frame as the camera saw it. The mask is not painted in: the
    /// dashboard picks marker colours from these pixels and draws the masks itself.
    fn preview(&mut self, frame: &Frame, t: i64) -> Option<Preview> {
        let img: ColorImage = ColorImage {
            width: frame.color.width,
            height: frame.color.height,
            data: frame.color.data.clone(),
        };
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

/// The marker specs of a configuration, checked: at least one, names unique, and rates and
/// voxel size finite and not negative.
pub fn parse_config(config: &NodeConfig) -> Result<Vec<MarkerSpec>, String> {
    if config.markers.is_empty() {
        return Err("config: no markers".into());
    }
    let mut specs: Vec<MarkerSpec> = Vec::with_capacity(config.markers.len());
    for text in &config.markers {
        let spec: MarkerSpec = text
            .parse()
            .map_err(|e| format!("config: marker `{text}`: {e}"))?;
        if specs.iter().any(|s| s.name == spec.name) {
            return Err(format!("config: marker {:?} given twice", spec.name));
        }
        specs.push(spec);
    }
    for (field, v) in [
        ("cloud_hz", config.cloud_hz),
        ("preview_hz", config.preview_hz),
    ] {
        if !(v.is_finite() && (0.0..=60.0).contains(&v)) {
            return Err(format!("config: {field} must be 0 to 60, got {v}"));
        }
    }
    if !(config.voxel_m.is_finite() && config.voxel_m > 0.0 && config.voxel_m <= 1.0) {
        return Err(format!(
            "config: voxel_m must be above 0 and at most 1, got {}",
            config.voxel_m
        ));
    }
    Ok(specs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use boothcap_geometry::math::Vector3;
    use boothcap_sim::Renderer;
    use boothcap_vision::{crop, deproject, voxel_downsample};

    #[test]
    fn rolling_shutter_rows_are_stamped_at_their_instant() {
        // One camera of the booth sees the ball rise and fall at 1.5 m/s through the whole
        // image, its colour rows read out over 20.4 ms while its source reports the factory
        // 20 ms. Each marker's lateral position (x, y in the camera frame; the depth camera
        // exposes at the frame's instant) is compared with the truth at the frame's instant
        // and at the instant its stamp says.
        let mut scenario = boothcap_sim::booth(1);
        let cam = &mut scenario.cameras[0];
        cam.optics = Default::default();
        cam.gloss = Default::default();
        cam.exposure_ns = 0;
        cam.colour_sensor = None;
        cam.colour_delay_ns = 0;
        (cam.readout_ns, cam.factory_readout_ns) = (20_400_000, 20_000_000);
        let cam = cam.clone();
        let centre = cam.booth_from_camera * Point3::new(0.0, 0.0, 2.3);
        scenario.motion = boothcap_sim::Motion::Polyline {
            waypoints_m: vec![
                centre + Vector3::new(0.0, 0.0, 0.7),
                centre - Vector3::new(0.0, 0.0, 0.4),
            ],
            speed_mps: 1.5,
        };
        scenario.noise = boothcap_sim::NoiseModel::none();
        let mut renderer = Renderer::new(&scenario, 0).expect("renderer");
        let specs: Vec<MarkerSpec> = scenario.markers.iter().map(|m| m.spec.clone()).collect();
        let config = CaptureConfig {
            cloud_hz: 0.0,
            preview_hz: 0.0,
            ..CaptureConfig::default()
        };
        let mut capture =
            Capture::new(specs, cam.intrinsics, config, 1).with_readout(cam.factory_readout_ns);
        let camera_from_booth = cam.booth_from_camera.inverse();
        let lateral = |p: Point3<f64>, t_ns: i64| {
            let truth = camera_from_booth * scenario.motion.position_at(t_ns);
            (p - truth).xy().norm()
        };
        let (mut without, mut with, mut far_rows) = (Vec::new(), Vec::new(), 0);
        for k in 0..40i64 {
            let t = scenario.start_ns + k * 33_333_333;
            let (color, depth) = renderer.render(t);
            let frame = Frame {
                t_capture_ns: t,
                color,
                depth,
            };
            let Some(Data::Markers(batch)) = capture.process(&frame).into_iter().next() else {
                continue;
            };
            for m in batch.markers.iter().filter(|m| m.has_position()) {
                let p = Point3::from(m.position_m.map(f64::from));
                let want = (f64::from(m.v_px) + 0.5) / 480.0 - 0.5;
                assert!(
                    (f64::from(m.t_offset_ns) - want * 20e6).abs() < 1e3,
                    "{m:?}"
                );
                if m.t_offset_ns.abs() > 4_000_000 {
                    far_rows += 1;
                }
                without.push(lateral(p, t));
                with.push(lateral(p, m.t_seen_ns(t)));
            }
        }
        let rms = |e: &[f64]| (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
        println!(
            "rolling shutter, {} markers ({far_rows} more than 4 ms off): lateral RMS {:.2} mm \
             at the frame's instant, {:.2} mm at the row's",
            with.len(),
            rms(&without) * 1e3,
            rms(&with) * 1e3
        );
        assert!(with.len() >= 30 && far_rows >= 8, "{} markers", with.len());
        // Biased by up to 1.5 m/s · 10 ms without the row's time; within a millimetre with it
        // (the 2 % readout error the source does not know leaves ±0.2 ms).
        assert!(rms(&without) > 0.005, "{:.4} m", rms(&without));
        assert!(rms(&with) < 0.001, "{:.4} m", rms(&with));
    }

    #[test]
    fn clouds_are_the_cropped_voxel_grid_of_the_frame() {
        // Camera 1 of the three-camera booth, its first frame (what the node's `sim:booth:1`
        // source would deliver, without the real-time pacing).
        let scenario = boothcap_sim::booth(3);
        let mut renderer = Renderer::new(&scenario, 1).expect("booth");
        let cam = renderer.camera();
        let intrinsics = cam.colour_intrinsics();
        let t_ns = cam.frame_capture_ns(0);
        let t_true_ns = cam.true_time_ns(t_ns);
        let markers: Vec<MarkerSpec> = scenario.markers.iter().map(|m| m.spec.clone()).collect();
        let (color, depth) = renderer.render(t_true_ns);
        let frame = Frame {
            t_capture_ns: t_ns,
            color,
            depth,
        };
        let config = CaptureConfig {
            crop_box_m: Some((Point3::new(-1.0, -0.8, 0.5), Point3::new(1.0, 0.8, 3.0))),
            ..CaptureConfig::default()
        };
        let mut capture = Capture::new(markers, intrinsics, config.clone(), 1);
        let out = capture.process(&frame);
        let cloud = out
            .iter()
            .find_map(|d| match d {
                Data::Cloud(c) => Some(c),
                _ => None,
            })
            .expect("the first frame carries a cloud");
        let (min, max) = config.crop_box_m.expect("box");
        let mut expected = deproject(frame.depth.view(), Some(frame.color.view()), &intrinsics);
        crop(&mut expected, min, max);
        let expected = voxel_downsample(&expected, config.voxel_m);
        assert!(expected.len() > 500, "{} voxels", expected.len());
        assert_eq!(cloud.points.len(), expected.len());
        for (got, want) in cloud.points.iter().zip(&expected) {
            let p = want.position_m;
            let q = cloud.position_m(got);
            // Quantised to the message's millimetre.
            for k in 0..3 {
                assert!(
                    (q[k] - [p.x, p.y, p.z][k]).abs() <= 0.0006,
                    "{q:?} vs {p:?}"
                );
            }
            assert_eq!(got.rgb, want.rgb);
        }

        // The default box is the whole view to 4.5 m: nothing in range is cut away.
        let k = intrinsics;
        let (min, max) = CaptureConfig::default().crop_box_for(&k);
        let corner = k.deproject(0.0, 0.0, 4.49);
        let far_corner = k.deproject(f64::from(k.width - 1), f64::from(k.height - 1), 4.49);
        for c in [corner, far_corner] {
            assert!(c.x as f32 >= min.x && c.x as f32 <= max.x, "{c:?}");
            assert!(c.y as f32 >= min.y && c.y as f32 <= max.y, "{c:?}");
        }
        assert_eq!((min.z, max.z), (0.1, 4.5));
    }
}
