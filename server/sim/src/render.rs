//! Per-camera frame rendering: ray casting against the analytic scene, with the static
//! background (depth, colour and noise σ) cached so a frame costs a copy, the noise and the
//! markers' screen boxes.

use crate::SimError;
use crate::motion::Motion;
use crate::noise::{NoiseModel, mix64};
use crate::scenario::{
    Scenario, SimCamera, SimCapsule, SimMarker, body_at, marker_positions, tool_pose,
};
use crate::scene::{Capsule, Lighting, Scene, ray_sphere};
use crate::tool::SimTool;
use boothcap_geometry::math::{Isometry3, Point3, Vector3};
use boothcap_vision::camera::{Distortion, Intrinsics};
use boothcap_vision::image::{ColorImage, DepthImage};

/// Depth images are in millimetres.
const METRES_PER_UNIT: f32 = 0.001;
/// Entries in the table of unit normal samples (a power of two, indexed by random bits).
const GAUSS_TABLE_LEN: usize = 4096;
/// Sub-samples per pixel side when anti-aliasing a marker's colour edge.
const SUPERSAMPLE: usize = 4;
/// Random start offsets into the colour noise buffer; each frame picks one.
const COLOUR_NOISE_PAD: usize = 3 * 4096;
/// Random start offsets into the per-pixel depth noise pool; each row of a frame picks one.
const PIXEL_NOISE_PAD: usize = 65_536;
/// Largest image the renderer accepts, pixels.
const MAX_PIXELS: u64 = 8192 * 8192;
/// Sub-exposures a blurred marker is drawn at (colour motion blur).
const BLUR_STEPS: usize = 8;
/// Bands of rows a rolling-shutter colour image is drawn in, each at its middle row's instant
/// (at 1 m/s and a 20 ms readout a band's ball moves 0.3 mm, under a tenth of a pixel).
const SHUTTER_BANDS: usize = 64;
/// Units of a sensor-noise sample: a unit normal times this, rounded to `i8` (±3.97σ).
const SENSOR_NOISE_UNIT: f64 = 32.0;
/// Neighbouring background depths further apart than this mark a depth edge, where the static
/// scene gets flying pixels, metres.
const DEPTH_EDGE_M: f32 = 0.02;

/// What was true at one instant: the markers' centres, what this camera saw of them, the
/// trigger and the camera's pose.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    pub t_true_ns: i64,
    /// Marker name and centre, booth frame, metres (every marker of the scenario, in order,
    /// including an unlit trigger LED).
    pub markers: Vec<(String, Point3<f64>)>,
    /// Per marker: whether this camera sees the marker's centre: in front of the camera, inside
    /// the image, not hidden by the scene, the painter's body or another marker (a ray cast
    /// from the camera to the centre), and for a trigger LED, lit.
    pub visible: Vec<bool>,
    /// Whether the painter sprays (the trigger LED is lit).
    pub trigger_on: bool,
    pub booth_from_camera: Isometry3<f64>,
    /// `booth_from_tool` (the tool point and the tool's orientation) when the scenario's tool
    /// turns ([`crate::Scenario::tool`]).
    pub booth_from_tool: Option<Isometry3<f64>>,
    /// The TCP (nozzle tip) in the booth frame when the scenario's tool turns.
    pub tcp_m: Option<Point3<f64>>,
}

/// Renders one camera of a scenario.
///
/// Frames are deterministic: the same scenario (seed included), camera index and `t_true_ns`
/// give bit-identical images, on any platform (the noise comes from SplitMix64 streams and
/// tables built from them, not from a library generator whose algorithm may change).
///
/// A camera with a colour camera of its own (Kinect v2) is two views: this one draws depth from
/// the depth camera's viewpoint, `colour_view` draws colour from the colour camera's.
pub struct Renderer {
    camera: SimCamera,
    /// How this view's pixels map to rays: the camera's true intrinsics and lens.
    lens: Lens,
    /// The camera's true depth errors.
    optics: crate::realism::SimOptics,
    /// The colour camera's view when colour is not registered to depth.
    colour_view: Option<Box<Renderer>>,
    /// Whether this view draws colour (false for the depth view of a split camera).
    draws_colour: bool,
    /// Whether this view draws depth (false for the colour view of a split camera).
    draws_depth: bool,
    camera_index: usize,
    camera_from_booth: Isometry3<f64>,
    markers: Vec<SimMarker>,
    motion: Motion,
    spray: Option<crate::scenario::SprayCycle>,
    tool: Option<SimTool>,
    body: Vec<SimCapsule>,
    /// The static scene, for visibility ray casts.
    scene: Scene,
    noise: NoiseModel,
    /// Unit direction towards the light in the camera frame.
    towards_light_camera: Vector3<f64>,
    lighting: Lighting,
    /// Seed of this camera's noise streams, mixed with each frame's time.
    camera_seed: u64,
    width: usize,
    height: usize,
    /// True z of the nearest static surface per pixel, metres; infinite where a ray hits nothing.
    bg_z_m: Vec<f32>,
    /// The static depth per pixel, millimetres (meaningful where `bg_sigma_mm >= 0`).
    bg_depth_mm: Vec<f32>,
    /// Depth noise σ per pixel, millimetres; negative where the sensor gives no reading.
    bg_sigma_mm: Vec<f32>,
    /// The noise-free static depth image, for frames without depth noise.
    bg_depth_clean: Vec<u16>,
    bg_rgb: Vec<u8>,
    /// Unit normal samples with exactly zero mean and unit variance.
    gauss: Vec<f32>,
    /// Rounded colour noise, `3·w·h + COLOUR_NOISE_PAD` entries; a frame uses a random window.
    /// In levels for the fixed noise; in `1/SENSOR_NOISE_UNIT` σ with a colour sensor model.
    colour_noise: Vec<i8>,
    /// With a colour sensor model: the noisy level for each (level, noise sample) pair,
    /// `256 · level + sample as u8`, the sample's σ depending on the level (shot noise).
    sensor_lut: Vec<u8>,
    /// Independent unit normal samples, `w·h + PIXEL_NOISE_PAD`; each frame row reads a random window.
    pixel_noise_pool: Vec<f32>,
    /// Per-frame combined unit depth noise per pixel (scratch).
    unit_noise: Vec<f32>,
    /// Per-frame z-buffer (scratch): the static scene's z with the body drawn over it.
    z_buffer: Vec<f32>,
    /// Scratch of `draw_capsule`'s outline pass, kept between frames: per pixel of a capsule's
    /// box, whether it covers the centre and the depth behind it.
    outline_scratch: (Vec<bool>, Vec<f32>),
    /// Per-frame coarse grid of the correlated field (scratch) and one interpolated row of it.
    coarse: Vec<f32>,
    coarse_row: Vec<f32>,
    coarse_cols: usize,
    /// Per column and per row: coarse cell index, interpolation weight, variance renormaliser.
    col_lut: Vec<(usize, f32, f32)>,
    row_lut: Vec<(usize, f32, f32)>,
}

impl Renderer {
    /// Prepares camera `camera_index` of `scenario`: ray-casts the static scene once (from
    /// both viewpoints for a camera whose colour is not registered to depth).
    pub fn new(scenario: &Scenario, camera_index: usize) -> Result<Self, SimError> {
        let camera = scenario
            .cameras
            .get(camera_index)
            .ok_or(SimError::CameraIndex {
                index: camera_index,
                count: scenario.cameras.len(),
            })?
            .clone();
        let Some(colour) = camera.colour else {
            let noise = scenario.noise.clone();
            return Self::view(scenario, camera_index, camera, noise, true, true);
        };
        let colour_camera = SimCamera {
            intrinsics: colour.intrinsics,
            booth_from_camera: camera.booth_from_colour(),
            colour: None,
            ..camera.clone()
        };
        // Each view draws what it is for; the other output's noise is switched off so no work
        // is spent on it.
        let colour_noise = NoiseModel {
            depth_sigma_scale: 0.0,
            flying_pixels: false,
            ..scenario.noise.clone()
        };
        let depth_noise = NoiseModel {
            colour_sigma_levels: 0.0,
            ..scenario.noise.clone()
        };
        let colour_view = Self::view(
            scenario,
            camera_index,
            colour_camera,
            colour_noise,
            true,
            false,
        )?;
        let mut depth_view = Self::view(scenario, camera_index, camera, depth_noise, false, true)?;
        depth_view.colour_view = Some(Box::new(colour_view));
        Ok(depth_view)
    }

    /// One viewpoint: `camera` (registered), drawing colour and/or depth.
    fn view(
        scenario: &Scenario,
        camera_index: usize,
        camera: SimCamera,
        noise: NoiseModel,
        draws_colour: bool,
        draws_depth: bool,
    ) -> Result<Self, SimError> {
        validate_camera(&camera)?;
        if let Some(c) = &camera.colour {
            validate_camera(&SimCamera {
                intrinsics: c.intrinsics,
                colour: None,
                ..camera.clone()
            })?;
        }
        noise.validate()?;
        for m in &scenario.markers {
            if !(m.radius_m > 0.0 && m.radius_m.is_finite()) {
                return Err(SimError::Marker {
                    marker: m.name.clone(),
                    reason: format!("radius must be positive and finite, got {} m", m.radius_m),
                });
            }
        }
        for c in &scenario.body {
            if !(c.radius_m > 0.0 && c.radius_m.is_finite()) {
                return Err(SimError::Marker {
                    marker: c.name.clone(),
                    reason: format!(
                        "body capsule radius must be positive and finite, got {} m",
                        c.radius_m
                    ),
                });
            }
        }
        let k = camera.intrinsics;
        let (width, height) = (k.width as usize, k.height as usize);
        let n = width * height;
        let lens = Lens::new(camera.optics.true_intrinsics(&k), camera.optics.distortion);
        let optics = camera.optics;
        let lighting = scenario.scene.lighting.clone();
        let camera_from_booth = camera.booth_from_camera.inverse();
        let eye_booth = Point3::from(camera.booth_from_camera.translation.vector);

        let mut bg_z_m = vec![f32::INFINITY; n];
        let mut bg_depth_mm = vec![0.0f32; n];
        let mut bg_sigma_mm = vec![-1.0f32; n];
        let mut bg_depth_clean = vec![0u16; n];
        let mut bg_rgb = vec![0u8; 3 * n];
        for v in 0..height {
            for u in 0..width {
                let i = v * width + u;
                // With z = 1 in the camera frame the ray parameter is the depth z itself.
                let ray_camera = lens.ray_z1(u as f64, v as f64);
                let ray_booth = camera.booth_from_camera.transform_vector(&ray_camera);
                let rgb = match scenario.scene.intersect(&eye_booth, &ray_booth) {
                    Some(hit) => {
                        let z_m = hit.t;
                        let cos_incidence = -hit.normal_booth.dot(&ray_booth) / ray_booth.norm();
                        let incidence_rad = cos_incidence.clamp(-1.0, 1.0).acos();
                        bg_z_m[i] = z_m as f32;
                        if noise.is_valid(z_m, incidence_rad) {
                            let reading_mm = (optics.depth_reading_m(z_m) * 1e3) as f32;
                            bg_depth_mm[i] = reading_mm;
                            bg_sigma_mm[i] = (noise.depth_sigma_m(z_m, incidence_rad) * 1e3) as f32;
                            bg_depth_clean[i] = quantise_mm(reading_mm);
                        }
                        let shade = lighting.shade(&hit.normal_booth);
                        hit.albedo
                            .map(|a| (a * shade * 255.0).round().clamp(0.0, 255.0) as u8)
                    }
                    None => scenario.scene.void_rgb,
                };
                bg_rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
            }
        }

        if draws_depth && noise.flying_pixels {
            flying_background(
                scenario,
                &camera,
                &lens,
                &noise,
                &bg_z_m,
                &mut bg_depth_mm,
                &mut bg_sigma_mm,
                &mut bg_depth_clean,
            );
        }

        let camera_seed = mix64(scenario.seed ^ mix64(camera_index as u64 ^ 0xCA3E_7A00));
        let mut stream = SplitMix64(mix64(camera_seed ^ 0x7AB1E));
        let gauss = unit_normal_table(&mut stream, GAUSS_TABLE_LEN);
        let sensor = camera.colour_sensor.filter(|_| draws_colour);
        let colour_len = if draws_colour && (noise.colour_sigma_levels > 0.0 || sensor.is_some()) {
            3 * n + COLOUR_NOISE_PAD
        } else {
            0
        };
        // A sensor model stores unit samples (its σ depends on the level, looked up per pixel);
        // the fixed noise stores levels.
        let sample_scale = if sensor.is_some() {
            SENSOR_NOISE_UNIT
        } else {
            noise.colour_sigma_levels
        };
        let colour_noise = (0..colour_len)
            .map(|_| {
                let g = f64::from(gauss[stream.next_index(GAUSS_TABLE_LEN)]);
                (g * sample_scale).round().clamp(-127.0, 127.0) as i8
            })
            .collect();
        let sensor_lut = sensor.map_or_else(Vec::new, |sensor| {
            let mut lut = vec![0u8; 256 * 256];
            for level in 0..256usize {
                let sigma = sensor.sigma_levels(level as f64) / SENSOR_NOISE_UNIT;
                for sample in -128i32..128 {
                    let noisy = level as f64 + f64::from(sample) * sigma;
                    lut[level * 256 + usize::from(sample as i8 as u8)] =
                        noisy.round().clamp(0.0, 255.0) as u8;
                }
            }
            lut
        });

        let has_depth_noise = draws_depth && noise.depth_sigma_scale > 0.0;
        let pixel_noise_pool = if has_depth_noise {
            unit_normal_table(&mut stream, n + PIXEL_NOISE_PAD)
        } else {
            Vec::new()
        };
        let cell = noise.correlated_cell_px as usize;
        let lut = |len: usize| -> Vec<(usize, f32, f32)> {
            (0..len)
                .map(|x| {
                    let c0 = x / cell;
                    let w = ((x - c0 * cell) as f32 + 0.5) / cell as f32;
                    let norm = 1.0 / ((1.0 - w) * (1.0 - w) + w * w).sqrt();
                    (c0, w, norm)
                })
                .collect()
        };
        let coarse_cols = width / cell + 2;
        let coarse_rows = height / cell + 2;

        Ok(Self {
            lens,
            optics,
            towards_light_camera: camera_from_booth.transform_vector(&lighting.towards_light_booth),
            camera_index,
            camera_from_booth,
            markers: scenario.markers.clone(),
            motion: scenario.motion.clone(),
            spray: scenario.spray,
            tool: scenario.tool.clone(),
            body: scenario.body.clone(),
            scene: scenario.scene.clone(),
            noise,
            lighting,
            camera_seed,
            width,
            height,
            bg_z_m,
            bg_depth_mm,
            bg_sigma_mm,
            bg_depth_clean,
            bg_rgb,
            gauss,
            colour_noise,
            sensor_lut,
            pixel_noise_pool,
            unit_noise: if has_depth_noise {
                vec![0.0; n]
            } else {
                Vec::new()
            },
            z_buffer: Vec::new(),
            outline_scratch: (Vec::new(), Vec::new()),
            coarse: vec![0.0; coarse_cols * coarse_rows],
            coarse_row: vec![0.0; coarse_cols],
            coarse_cols,
            col_lut: lut(width),
            row_lut: lut(height),
            camera,
            colour_view: None,
            draws_colour,
            draws_depth,
        })
    }

    /// The camera this renderer draws.
    pub fn camera(&self) -> &SimCamera {
        &self.camera
    }

    /// The index of this camera in its scenario.
    pub fn camera_index(&self) -> usize {
        self.camera_index
    }

    /// Renders the frame captured at true time `t_true_ns`: colour RGB8 (the colour camera's
    /// size) and depth in millimetres (0 = no reading).
    pub fn render(&mut self, t_true_ns: i64) -> (ColorImage, DepthImage) {
        let (w, h) = (self.camera.intrinsics.width, self.camera.intrinsics.height);
        let kc = self.camera.colour_intrinsics();
        let mut colour = ColorImage {
            width: kc.width,
            height: kc.height,
            data: Vec::new(),
        };
        let mut depth = DepthImage {
            width: w,
            height: h,
            data: Vec::new(),
            metres_per_unit: METRES_PER_UNIT,
        };
        self.render_into(t_true_ns, &mut colour, &mut depth);
        (colour, depth)
    }

    /// [`Renderer::render`] into existing images, reusing their buffers. For a camera with a
    /// colour camera of its own, `colour` has the colour camera's size and viewpoint and `depth`
    /// the depth camera's.
    pub fn render_into(&mut self, t_true_ns: i64, colour: &mut ColorImage, depth: &mut DepthImage) {
        let depth_delay_ns = self.camera.colour_delay_ns;
        match self.colour_view.take() {
            Some(mut view) => {
                self.render_view(t_true_ns - depth_delay_ns, 0, None, Some(depth));
                view.render_view(t_true_ns, 0, Some(colour), None);
                self.colour_view = Some(view);
            }
            None => self.render_view(t_true_ns, depth_delay_ns, Some(colour), Some(depth)),
        }
    }

    /// Renders this viewpoint's colour and/or depth; the balls' depth `depth_delay_ns` before
    /// `t_true_ns`.
    fn render_view(
        &mut self,
        t_true_ns: i64,
        depth_delay_ns: i64,
        colour: Option<&mut ColorImage>,
        depth: Option<&mut DepthImage>,
    ) {
        let n = self.width * self.height;
        let mut stream = SplitMix64(mix64(self.camera_seed ^ mix64(t_true_ns as u64)));
        let (w, h) = (self.camera.intrinsics.width, self.camera.intrinsics.height);
        let mut no_colour: Vec<u8> = Vec::new();
        let mut no_depth: Vec<u16> = Vec::new();
        let colour_data = match colour.filter(|_| self.draws_colour) {
            Some(c) => {
                c.width = w;
                c.height = h;
                c.data.clear();
                c.data.extend_from_slice(&self.bg_rgb);
                &mut c.data
            }
            None => &mut no_colour,
        };
        let depth_noise = self.draws_depth && self.noise.depth_sigma_scale > 0.0;
        let depth_data = match depth.filter(|_| self.draws_depth) {
            Some(d) => {
                d.width = w;
                d.height = h;
                d.metres_per_unit = METRES_PER_UNIT;
                d.data.resize(n, 0);
                if depth_noise {
                    self.fill_unit_noise(&mut stream);
                    for (((out, &mm), &sigma), &g) in d
                        .data
                        .iter_mut()
                        .zip(&self.bg_depth_mm)
                        .zip(&self.bg_sigma_mm)
                        .zip(&self.unit_noise)
                    {
                        *out = if sigma >= 0.0 {
                            quantise_mm(mm + sigma * g)
                        } else {
                            0
                        };
                    }
                } else {
                    d.data.copy_from_slice(&self.bg_depth_clean);
                }
                &mut d.data
            }
            None => &mut no_depth,
        };

        // The body first, into a z-buffer over the static scene, so it hides what is behind it.
        let mut z_buffer = std::mem::take(&mut self.z_buffer);
        let mut scratch = std::mem::take(&mut self.outline_scratch);
        let body = body_at(&self.body, &self.motion, self.tool.as_ref(), t_true_ns);
        if !body.is_empty() {
            z_buffer.clear();
            z_buffer.extend_from_slice(&self.bg_z_m);
            for (capsule, sim) in body.iter().zip(&self.body) {
                self.draw_capsule(
                    capsule,
                    sim.rgb,
                    &mut z_buffer,
                    &mut scratch,
                    colour_data,
                    depth_data,
                    depth_noise,
                );
            }
        }
        let z_limit: &[f32] = if body.is_empty() {
            &self.bg_z_m
        } else {
            &z_buffer
        };

        // Painter's order, far to near, so nearer balls cover farther ones; an unlit trigger
        // LED is not drawn. With motion blur, colour draws each ball at sub-exposure instants.
        let trigger_on = crate::scenario::spraying(&self.motion, self.spray.as_ref(), t_true_ns);
        // With a rolling shutter, each band of rows at its own instant.
        let blur_offsets: Vec<i64> = if self.draws_colour && self.camera.exposure_ns > 0 {
            let e = self.camera.exposure_ns as f64;
            (0..BLUR_STEPS)
                .map(|j| (e * ((j as f64 + 0.5) / BLUR_STEPS as f64 - 0.5)) as i64)
                .collect()
        } else {
            vec![0]
        };
        let (band_rows, band_offsets) = self.shutter_bands();
        // Per band, per sub-exposure: every marker's position.
        let at_times: Vec<Vec<MarkerPositions>> = band_offsets
            .iter()
            .map(|&band| {
                blur_offsets
                    .iter()
                    .map(|&blur| {
                        let t = t_true_ns + band + blur;
                        marker_positions(&self.markers, &self.motion, self.tool.as_ref(), t)
                    })
                    .collect()
            })
            .collect();
        let now = marker_positions(
            &self.markers,
            &self.motion,
            self.tool.as_ref(),
            t_true_ns - depth_delay_ns,
        );
        let mut balls: Vec<Ball> = now
            .into_iter()
            .enumerate()
            .zip(&self.markers)
            .filter(|(_, m)| trigger_on || !m.trigger_led)
            .map(|((j, (_, centre_booth)), m)| Ball {
                centre_camera: self.camera_from_booth * centre_booth,
                exposure_camera: at_times
                    .iter()
                    .map(|band| {
                        band.iter()
                            .map(|positions| self.camera_from_booth * positions[j].1)
                            .collect()
                    })
                    .collect(),
                band_rows,
                radius_m: m.radius_m,
                rgb: m.rgb,
            })
            .collect();
        balls.sort_by(|a, b| b.centre_camera.z.total_cmp(&a.centre_camera.z));
        for ball in &balls {
            self.draw_ball(ball, z_limit, colour_data, depth_data, depth_noise);
        }
        self.z_buffer = z_buffer;
        self.outline_scratch = scratch;

        if !colour_data.is_empty() && !self.colour_noise.is_empty() {
            let offset = stream.next_index(COLOUR_NOISE_PAD);
            let samples = &self.colour_noise[offset..offset + 3 * n];
            if self.sensor_lut.is_empty() {
                for (c, &e) in colour_data.iter_mut().zip(samples) {
                    *c = c.saturating_add_signed(e);
                }
            } else {
                for (c, &e) in colour_data.iter_mut().zip(samples) {
                    *c = self.sensor_lut[usize::from(*c) << 8 | usize::from(e as u8)];
                }
            }
        }
    }

    /// The colour image's shutter bands: rows per band, and each band's exposure instant after
    /// the frame's (its middle row's offset, `(r + 0.5 − H/2) / H · readout`). One band at the
    /// frame's instant for a global shutter or a view that draws no colour.
    fn shutter_bands(&self) -> (usize, Vec<i64>) {
        let h = self.height.max(1);
        let readout = self.camera.readout_ns;
        if !self.draws_colour || readout <= 0 {
            return (h, vec![0]);
        }
        let rows = h.div_ceil(SHUTTER_BANDS);
        let offsets = (0..h.div_ceil(rows))
            .map(|b| {
                let (first, last) = (b * rows, ((b + 1) * rows).min(h) - 1);
                let middle = (first + last) as f64 / 2.0 + 0.5;
                ((middle / h as f64 - 0.5) * readout as f64).round() as i64
            })
            .collect();
        (rows, offsets)
    }

    /// What is true at `t_true_ns`.
    pub fn ground_truth(&self, t_true_ns: i64) -> GroundTruth {
        let markers = marker_positions(&self.markers, &self.motion, self.tool.as_ref(), t_true_ns);
        let trigger_on = crate::scenario::spraying(&self.motion, self.spray.as_ref(), t_true_ns);
        let body = body_at(&self.body, &self.motion, self.tool.as_ref(), t_true_ns);
        let booth_from_tool = tool_pose(&self.motion, self.tool.as_ref(), t_true_ns);
        let visible = markers
            .iter()
            .zip(&self.markers)
            .enumerate()
            .map(|(i, ((_, centre), m))| {
                (trigger_on || !m.trigger_led)
                    && self.sees_centre(i, centre, &markers, &body, trigger_on)
            })
            .collect();
        GroundTruth {
            t_true_ns,
            markers,
            visible,
            trigger_on,
            booth_from_camera: self.camera.booth_from_camera,
            booth_from_tool,
            tcp_m: self
                .tool
                .as_ref()
                .zip(booth_from_tool)
                .map(|(tool, pose)| tool.tcp_booth_m(&pose)),
        }
    }

    /// Whether the centre of marker `index` (at `centre_booth`) is in view and nothing (the
    /// scene, the body, another lit marker) stands between it and the camera.
    fn sees_centre(
        &self,
        index: usize,
        centre_booth: &Point3<f64>,
        markers: &[(String, Point3<f64>)],
        body: &[Capsule],
        trigger_on: bool,
    ) -> bool {
        let c = self.camera_from_booth * centre_booth;
        let Some((u, v)) = self.lens.project(&c) else {
            return false;
        };
        let (w, h) = (self.width as f64, self.height as f64);
        if c.z <= 0.0 || !(u >= -0.5 && u < w - 0.5 && v >= -0.5 && v < h - 0.5) {
            return false;
        }
        let eye = Point3::from(self.camera.booth_from_camera.translation.vector);
        let to_centre = centre_booth - eye;
        let distance_m = to_centre.norm();
        let dir = to_centre / distance_m;
        // The ball's own front surface is where the line of sight may end.
        let clear_m = distance_m - self.markers[index].radius_m;
        if let Some(hit) = self.scene.intersect(&eye, &dir)
            && hit.t < clear_m
        {
            return false;
        }
        if body.iter().any(|cap| {
            cap.intersect_unit_ray(&eye, &dir)
                .is_some_and(|(t, _)| t < clear_m)
        }) {
            return false;
        }
        !markers
            .iter()
            .zip(&self.markers)
            .enumerate()
            .any(|(j, ((_, other), m))| {
                j != index
                    && (trigger_on || !m.trigger_led)
                    && ray_sphere(&eye, &dir, other, m.radius_m).is_some_and(|t| t < clear_m)
            })
    }

    /// Fills `unit_noise` with this frame's unit-variance depth noise: correlated field plus
    /// independent per-pixel samples.
    fn fill_unit_noise(&mut self, stream: &mut SplitMix64) {
        let cell = self.noise.correlated_cell_px as usize;
        for c in self.coarse.iter_mut() {
            *c = self.gauss[stream.next_index(GAUSS_TABLE_LEN)];
        }
        let f = self.noise.correlated_variance_fraction as f32;
        let (a, b) = (f.sqrt(), (1.0 - f).sqrt());
        let cols = self.coarse_cols;
        for (y, row) in self.unit_noise.chunks_exact_mut(self.width).enumerate() {
            let (r0, wy, ny) = self.row_lut[y];
            let (top, bottom) = (
                &self.coarse[r0 * cols..(r0 + 1) * cols],
                &self.coarse[(r0 + 1) * cols..(r0 + 2) * cols],
            );
            for ((c, &t), &btm) in self.coarse_row.iter_mut().zip(top).zip(bottom) {
                *c = ((1.0 - wy) * t + wy * btm) * ny * a;
            }
            // A random window of the pool per row: fresh independent samples every frame
            // without a generator call per pixel, and no frame-wide shifted copy of the pattern.
            let start = y * self.width + stream.next_index(PIXEL_NOISE_PAD);
            let pool = &self.pixel_noise_pool[start..start + self.width];
            // One coarse cell at a time, so the interpolation is a straight, vectorisable loop.
            for (cell_index, ((seg, pool_seg), lut_seg)) in row
                .chunks_mut(cell)
                .zip(pool.chunks(cell))
                .zip(self.col_lut.chunks(cell))
                .enumerate()
            {
                let left = self.coarse_row[cell_index];
                let slope = self.coarse_row[cell_index + 1] - left;
                for ((g, &p), &(_, wx, nx)) in seg.iter_mut().zip(pool_seg).zip(lut_seg) {
                    *g = (left + slope * wx) * nx + b * p;
                }
            }
        }
    }

    /// Draws one ball where it is nearer than `z_limit` (the static scene with the body drawn
    /// over it): colour supersampled over its screen box (and over the exposure's sub-instants
    /// when blurred), depth from the pixel-centre ray's front-surface hit, or at a rim pixel
    /// with flying pixels on, the footprint's mean of ball and background depth. An empty
    /// `colour` or `depth` buffer is not drawn.
    fn draw_ball(
        &self,
        ball: &Ball,
        z_limit: &[f32],
        colour: &mut [u8],
        depth: &mut [u16],
        depth_noise: bool,
    ) {
        let mut boxes = ball
            .exposure_camera
            .iter()
            .flatten()
            .chain(std::iter::once(&ball.centre_camera))
            .filter_map(|c| self.screen_box(c, ball.radius_m));
        let Some(first) = boxes.next() else {
            return;
        };
        let (u0, u1, v0, v1) = boxes.fold(first, |a, b| {
            (a.0.min(b.0), a.1.max(b.1), a.2.min(b.2), a.3.max(b.3))
        });
        let origin = Point3::origin();
        let step = 1.0 / SUPERSAMPLE as f64;
        let sub_ray = |u: usize, v: usize, sx: usize, sy: usize| {
            let us = u as f64 + (sx as f64 + 0.5) * step - 0.5;
            let vs = v as f64 + (sy as f64 + 0.5) * step - 0.5;
            self.lens.ray_z1(us, vs)
        };
        let n_sub = (SUPERSAMPLE * SUPERSAMPLE) as f64;
        let radius_m = ball.radius_m;
        let gloss = self.camera.gloss;
        let light = self.towards_light_camera;
        for v in v0..=v1 {
            let band = &ball.exposure_camera
                [(v / ball.band_rows.max(1)).min(ball.exposure_camera.len() - 1)];
            for u in u0..=u1 {
                let i = v * self.width + u;
                let bg_z = f64::from(z_limit[i]);
                if !colour.is_empty() {
                    let mut sum = [0.0f64; 3];
                    let mut covered = 0usize;
                    for centre in band {
                        for sy in 0..SUPERSAMPLE {
                            for sx in 0..SUPERSAMPLE {
                                let ray = sub_ray(u, v, sx, sy);
                                if let Some(t) = ray_sphere(&origin, &ray, centre, radius_m)
                                    && t < bg_z
                                {
                                    let surface = ray * t;
                                    let normal = (surface - centre.coords) / radius_m;
                                    let lambert = normal.dot(&light).max(0.0);
                                    let shade =
                                        self.lighting.ambient + self.lighting.diffuse * lambert;
                                    // Blinn–Phong: the lobe about the half vector between the
                                    // light and the eye, added in white (the sensor clips it).
                                    let highlight = if gloss.strength > 0.0 && lambert > 0.0 {
                                        let half = (light - surface.normalize()).normalize();
                                        255.0
                                            * gloss.strength
                                            * normal.dot(&half).max(0.0).powf(gloss.shininess)
                                    } else {
                                        0.0
                                    };
                                    for (s, &c) in sum.iter_mut().zip(&ball.rgb) {
                                        *s += f64::from(c) * shade + highlight;
                                    }
                                    covered += 1;
                                }
                            }
                        }
                    }
                    if covered > 0 {
                        let total = n_sub * band.len() as f64;
                        let uncovered = total - covered as f64;
                        for (ch, s) in sum.iter().enumerate() {
                            let mixed = (s + uncovered * f64::from(colour[3 * i + ch])) / total;
                            colour[3 * i + ch] = mixed.round().clamp(0.0, 255.0) as u8;
                        }
                    }
                }
                if depth.is_empty() {
                    continue;
                }
                let centre = &ball.centre_camera;
                // A flying pixel: the footprint straddles the ball's rim over a background
                // with a reading; the sensor mixes the two returns.
                if self.noise.flying_pixels && depth[i] != 0 && bg_z.is_finite() {
                    let (mut covered, mut z_sum) = (0usize, 0.0f64);
                    for sy in 0..SUPERSAMPLE {
                        for sx in 0..SUPERSAMPLE {
                            if let Some(t) =
                                ray_sphere(&origin, &sub_ray(u, v, sx, sy), centre, radius_m)
                                && t < bg_z
                            {
                                covered += 1;
                                z_sum += t;
                            }
                        }
                    }
                    if covered > 0 && covered < SUPERSAMPLE * SUPERSAMPLE {
                        let z_m = (z_sum + (n_sub - covered as f64) * bg_z) / n_sub;
                        depth[i] = self.depth_reading(z_m, 0.0, i, depth_noise);
                        continue;
                    }
                }
                let ray = self.lens.ray_z1(u as f64, v as f64);
                let Some(z_m) = ray_sphere(&origin, &ray, centre, radius_m) else {
                    continue;
                };
                if z_m >= bg_z {
                    continue;
                }
                let normal = (ray * z_m - centre.coords) / radius_m;
                let cos_incidence = -normal.dot(&ray) / ray.norm();
                let incidence_rad = cos_incidence.clamp(-1.0, 1.0).acos();
                depth[i] = self.depth_reading(z_m, incidence_rad, i, depth_noise);
            }
        }
    }

    /// The depth reading of a surface at `z_m` seen at `incidence_rad` at pixel `i`: 0 when
    /// invalid, else millimetres with this frame's noise.
    fn depth_reading(&self, z_m: f64, incidence_rad: f64, i: usize, depth_noise: bool) -> u16 {
        if !self.noise.is_valid(z_m, incidence_rad) {
            return 0;
        }
        let mm = (self.optics.depth_reading_m(z_m) * 1e3) as f32;
        if depth_noise {
            let sigma_mm = (self.noise.depth_sigma_m(z_m, incidence_rad) * 1e3) as f32;
            quantise_mm(mm + sigma_mm * self.unit_noise[i])
        } else {
            quantise_mm(mm)
        }
    }

    /// Draws one body capsule where it is nearer than `z_buffer`: Lambert-shaded colour and
    /// front-surface depth at each pixel centre (no colour supersampling: the body's outline
    /// needs no sub-pixel accuracy). With flying pixels on, a pixel on the outline (its centre
    /// ray and a 4-neighbour's disagree on hitting the capsule) reads the mean depth of its
    /// footprint's 2×2 sub-rays over capsule and background, as a time-of-flight sensor mixes
    /// the two returns. An empty `colour` or `depth` buffer is not drawn.
    #[allow(clippy::too_many_arguments)]
    fn draw_capsule(
        &self,
        capsule_booth: &Capsule,
        rgb: [u8; 3],
        z_buffer: &mut [f32],
        (covers, behind_m): &mut (Vec<bool>, Vec<f32>),
        colour: &mut [u8],
        depth: &mut [u16],
        depth_noise: bool,
    ) {
        let cap = Capsule {
            a_m: self.camera_from_booth * capsule_booth.a_m,
            b_m: self.camera_from_booth * capsule_booth.b_m,
            radius_m: capsule_booth.radius_m,
        };
        let Some((u0, u1, v0, v1)) = self.capsule_box(&cap) else {
            return;
        };
        let origin = Point3::origin();
        // Depth z of the capsule along the ray through (u, v), pixel units.
        let z_at = |u: f64, v: f64| {
            let ray = self.lens.ray_z1(u, v);
            let ray_norm = ray.norm();
            let dir = ray / ray_norm;
            // With z = 1 on `ray`, the depth z is the distance over the ray's length.
            cap.intersect_unit_ray(&origin, &dir)
                .map(|(t, normal)| (t / ray_norm, normal, dir))
        };
        let flying = self.noise.flying_pixels && !depth.is_empty();
        let box_w = u1 - u0 + 1;
        // Per box pixel, for the outline pass: whether the capsule covers its centre, and the
        // depth behind the capsule there.
        if flying {
            let len = box_w * (v1 - v0 + 1);
            covers.clear();
            covers.resize(len, false);
            behind_m.clear();
            behind_m.resize(len, f32::INFINITY);
        }
        for v in v0..=v1 {
            for u in u0..=u1 {
                let i = v * self.width + u;
                let Some((z_m, normal, dir)) = z_at(u as f64, v as f64) else {
                    continue;
                };
                if z_m >= f64::from(z_buffer[i]) {
                    continue;
                }
                if flying {
                    let b = (v - v0) * box_w + (u - u0);
                    covers[b] = true;
                    behind_m[b] = z_buffer[i];
                }
                z_buffer[i] = z_m as f32;
                if !colour.is_empty() {
                    let shade = self.lighting.ambient
                        + self.lighting.diffuse * normal.dot(&self.towards_light_camera).max(0.0);
                    for (ch, &c) in rgb.iter().enumerate() {
                        colour[3 * i + ch] = (f64::from(c) * shade).round().clamp(0.0, 255.0) as u8;
                    }
                }
                if !depth.is_empty() {
                    let incidence_rad = (-normal.dot(&dir)).clamp(-1.0, 1.0).acos();
                    depth[i] = self.depth_reading(z_m, incidence_rad, i, depth_noise);
                }
            }
        }
        if !flying {
            return;
        }
        let box_h = v1 - v0 + 1;
        for bv in 0..box_h {
            for bu in 0..box_w {
                let b = bv * box_w + bu;
                let on_outline = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .any(|(du, dv)| {
                        let (nu, nv) = (bu as i64 + du, bv as i64 + dv);
                        nu >= 0
                            && nv >= 0
                            && (nu as usize) < box_w
                            && (nv as usize) < box_h
                            && covers[nv as usize * box_w + nu as usize] != covers[b]
                    });
                if !on_outline {
                    continue;
                }
                let (u, v) = (u0 + bu, v0 + bv);
                let i = v * self.width + u;
                // What lies behind the capsule here: the z-buffer before this capsule.
                let behind = if covers[b] { behind_m[b] } else { z_buffer[i] };
                if !behind.is_finite() || depth[i] == 0 && !covers[b] {
                    continue;
                }
                let (mut hits, mut z_sum) = (0usize, 0.0f64);
                for (du, dv) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)] {
                    let z = match z_at(u as f64 + du, v as f64 + dv) {
                        Some((z, _, _)) if z < f64::from(behind) => {
                            hits += 1;
                            z
                        }
                        _ => f64::from(behind),
                    };
                    z_sum += z;
                }
                if hits == 0 || hits == 4 {
                    continue;
                }
                let z_mix_m = z_sum / 4.0;
                if self.noise.is_valid(z_mix_m, 0.0) {
                    depth[i] = self.depth_reading(z_mix_m, 0.0, i, depth_noise);
                }
            }
        }
    }

    /// The inclusive pixel box that contains a capsule's image (camera frame), clipped to the
    /// image; the whole image when it reaches behind the camera, `None` when wholly behind.
    fn capsule_box(&self, cap: &Capsule) -> Option<(usize, usize, usize, usize)> {
        let r = cap.radius_m;
        if cap.a_m.z + r <= 1e-3 && cap.b_m.z + r <= 1e-3 {
            return None;
        }
        if cap.a_m.z - r <= 1e-3 || cap.b_m.z - r <= 1e-3 {
            return Some((0, self.width - 1, 0, self.height - 1));
        }
        let (mut u_min, mut u_max, mut v_min, mut v_max) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        // The capsule lies inside the hull of the cubes around its end spheres.
        for end in [cap.a_m, cap.b_m] {
            for corner in 0..8 {
                let sign = |bit: usize| if corner & bit == 0 { -1.0 } else { 1.0 };
                let p = end + Vector3::new(sign(1), sign(2), sign(4)) * r;
                let (u, v) = self.lens.project_front(&p);
                u_min = u_min.min(u);
                u_max = u_max.max(u);
                v_min = v_min.min(v);
                v_max = v_max.max(v);
            }
        }
        let (w, h) = (self.width as f64, self.height as f64);
        let m = self.lens.box_margin_px();
        let (u_min, u_max) = (
            (u_min - m).floor().max(0.0),
            (u_max + m).ceil().min(w - 1.0),
        );
        let (v_min, v_max) = (
            (v_min - m).floor().max(0.0),
            (v_max + m).ceil().min(h - 1.0),
        );
        if u_min > u_max || v_min > v_max {
            return None;
        }
        Some((
            u_min as usize,
            u_max as usize,
            v_min as usize,
            v_max as usize,
        ))
    }

    /// The inclusive pixel box that contains a sphere's image, clipped to the image; `None` when
    /// the sphere is off-image or reaches behind the camera.
    fn screen_box(
        &self,
        centre_camera: &Point3<f64>,
        radius_m: f64,
    ) -> Option<(usize, usize, usize, usize)> {
        if centre_camera.z - radius_m <= 1e-3 {
            return None;
        }
        // The sphere lies inside its bounding cube, so its image lies inside the hull of the
        // cube's projected corners (through a lens, nearly: the margin below covers it).
        let (mut u_min, mut u_max, mut v_min, mut v_max) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for corner in 0..8 {
            let sign = |bit: usize| if corner & bit == 0 { -1.0 } else { 1.0 };
            let p = centre_camera + Vector3::new(sign(1), sign(2), sign(4)) * radius_m;
            let (u, v) = self.lens.project_front(&p);
            u_min = u_min.min(u);
            u_max = u_max.max(u);
            v_min = v_min.min(v);
            v_max = v_max.max(v);
        }
        let (w, h) = (self.width as f64, self.height as f64);
        // One pixel of margin for the pixel footprint around its centre.
        let m = self.lens.box_margin_px();
        let (u_min, u_max) = (
            (u_min - m).floor().max(0.0),
            (u_max + m).ceil().min(w - 1.0),
        );
        let (v_min, v_max) = (
            (v_min - m).floor().max(0.0),
            (v_max + m).ceil().min(h - 1.0),
        );
        if u_min > u_max || v_min > v_max {
            return None;
        }
        Some((
            u_min as usize,
            u_max as usize,
            v_min as usize,
            v_max as usize,
        ))
    }
}

/// How a view's pixels map to viewing rays and back: a pinhole (exact formulas), or a
/// distorting lens, whose rays are looked up in a table of the undistorted normalised
/// coordinates of every pixel centre (with a one-pixel border), interpolated bilinearly between
/// them (the distortion is smooth: the interpolation error is far below 0.001 px).
enum Lens {
    Pinhole(Intrinsics),
    Distorting {
        k: Intrinsics,
        d: Distortion,
        /// (x, y) at pixel (u, v) for u in −1..=width, v in −1..=height, row by row.
        table: Vec<[f32; 2]>,
        cols: usize,
        rows: usize,
    },
}

impl Lens {
    fn new(k: Intrinsics, d: Distortion) -> Self {
        if d.is_none() {
            return Self::Pinhole(k);
        }
        let (cols, rows) = (k.width as usize + 2, k.height as usize + 2);
        let mut table = Vec::with_capacity(cols * rows);
        for gv in 0..rows {
            for gu in 0..cols {
                let (u, v) = (gu as f64 - 1.0, gv as f64 - 1.0);
                let (x, y) = d.undistort((u - k.cx) / k.fx, (v - k.cy) / k.fy);
                table.push([x as f32, y as f32]);
            }
        }
        Self::Distorting {
            k,
            d,
            table,
            cols,
            rows,
        }
    }

    /// The ray through pixel (u, v), scaled to z = 1.
    fn ray_z1(&self, u: f64, v: f64) -> Vector3<f64> {
        match self {
            Self::Pinhole(k) => Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0),
            Self::Distorting {
                table, cols, rows, ..
            } => {
                let gu = (u + 1.0).clamp(0.0, (*cols - 1) as f64 - 1e-9);
                let gv = (v + 1.0).clamp(0.0, (*rows - 1) as f64 - 1e-9);
                let (iu, iv) = (gu.floor() as usize, gv.floor() as usize);
                let (fu, fv) = (gu - iu as f64, gv - iv as f64);
                let at = |du: usize, dv: usize| {
                    let [x, y] = table[(iv + dv) * cols + iu + du];
                    (f64::from(x), f64::from(y))
                };
                let (a, b, c, e) = (at(0, 0), at(1, 0), at(0, 1), at(1, 1));
                let lerp = |p: f64, q: f64, f: f64| p + (q - p) * f;
                let top = (lerp(a.0, b.0, fu), lerp(a.1, b.1, fu));
                let bottom = (lerp(c.0, e.0, fu), lerp(c.1, e.1, fu));
                Vector3::new(lerp(top.0, bottom.0, fv), lerp(top.1, bottom.1, fv), 1.0)
            }
        }
    }

    /// Where a camera-frame point is imaged, or `None` at or behind the camera plane.
    fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        match self {
            Self::Pinhole(k) => k.project(p),
            Self::Distorting { k, d, .. } => k.project_distorted(d, p),
        }
    }

    /// [`Lens::project`] of a point known to lie in front of the camera.
    fn project_front(&self, p: &Point3<f64>) -> (f64, f64) {
        self.project(p).unwrap_or((f64::NAN, f64::NAN))
    }

    /// The margin around a projected bounding box that keeps an object's image inside it: a
    /// pixel footprint, and through a lens two (the box of projected corners is nearly, not
    /// exactly, the image's hull).
    fn box_margin_px(&self) -> f64 {
        match self {
            Self::Pinhole(_) => 1.0,
            Self::Distorting { .. } => 2.0,
        }
    }
}

/// Every marker's name and centre at one instant, booth frame.
type MarkerPositions = Vec<(String, Point3<f64>)>;

/// A marker ball to draw, camera frame.
struct Ball {
    /// Centre at the frame's instant (depth).
    centre_camera: Point3<f64>,
    /// Per band of `band_rows` colour rows, the centres over that band's exposure (one band
    /// with a global shutter; one centre, the band's instant, without motion blur).
    exposure_camera: Vec<Vec<Point3<f64>>>,
    band_rows: usize,
    radius_m: f64,
    rgb: [u8; 3],
}

/// Flying pixels at the static scene's depth edges: where a pixel's background depth differs
/// from a neighbour's by more than [`DEPTH_EDGE_M`], its footprint is sampled 2×2 and, if the
/// samples straddle the edge, the pixel reads their mean depth.
#[allow(clippy::too_many_arguments)]
fn flying_background(
    scenario: &Scenario,
    camera: &SimCamera,
    lens: &Lens,
    noise: &NoiseModel,
    bg_z_m: &[f32],
    bg_depth_mm: &mut [f32],
    bg_sigma_mm: &mut [f32],
    bg_depth_clean: &mut [u16],
) {
    let k = &camera.intrinsics;
    let (width, height) = (k.width as usize, k.height as usize);
    let eye_booth = Point3::from(camera.booth_from_camera.translation.vector);
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            let z = bg_z_m[i];
            let near_edge = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(du, dv)| {
                    let (nu, nv) = (u as i64 + du, v as i64 + dv);
                    if nu < 0 || nv < 0 || nu >= width as i64 || nv >= height as i64 {
                        return false;
                    }
                    let nz = bg_z_m[nv as usize * width + nu as usize];
                    let diff = (nz - z).abs();
                    diff.is_nan() || diff > DEPTH_EDGE_M
                });
            if !near_edge || bg_sigma_mm[i] < 0.0 {
                continue;
            }
            let mut depths = [0.0f64; 4];
            let mut hits = 0;
            for (j, (du, dv)) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)]
                .into_iter()
                .enumerate()
            {
                let ray_camera = lens.ray_z1(u as f64 + du, v as f64 + dv);
                let ray_booth = camera.booth_from_camera.transform_vector(&ray_camera);
                if let Some(hit) = scenario.scene.intersect(&eye_booth, &ray_booth) {
                    depths[j] = hit.t;
                    hits += 1;
                }
            }
            let (lo, hi) = depths.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &d| {
                (lo.min(d), hi.max(d))
            });
            if hits < 4 || hi - lo <= f64::from(DEPTH_EDGE_M) {
                continue;
            }
            let z_mix_m = depths.iter().sum::<f64>() / 4.0;
            if !noise.is_valid(z_mix_m, 0.0) {
                continue;
            }
            let reading_mm = (camera.optics.depth_reading_m(z_mix_m) * 1e3) as f32;
            bg_depth_mm[i] = reading_mm;
            bg_sigma_mm[i] = (noise.depth_sigma_m(z_mix_m, 0.0) * 1e3) as f32;
            bg_depth_clean[i] = quantise_mm(reading_mm);
        }
    }
}

/// Checks that a camera can form an image.
fn validate_camera(camera: &SimCamera) -> Result<(), SimError> {
    let k = &camera.intrinsics;
    let bad = |reason: String| {
        Err(SimError::Intrinsics {
            camera: camera.name.clone(),
            reason,
        })
    };
    if k.width == 0 || k.height == 0 || u64::from(k.width) * u64::from(k.height) > MAX_PIXELS {
        return bad(format!(
            "image size {}×{} is empty or too large",
            k.width, k.height
        ));
    }
    if !(k.fx > 0.0 && k.fy > 0.0 && k.fx.is_finite() && k.fy.is_finite()) {
        return bad(format!(
            "focal lengths must be positive, got {}, {}",
            k.fx, k.fy
        ));
    }
    if !(k.cx.is_finite() && k.cy.is_finite()) {
        return bad("principal point must be finite".to_owned());
    }
    Ok(())
}

/// Millimetres to a 16-bit depth reading, never 0 (which means "no reading").
fn quantise_mm(mm: f32) -> u16 {
    mm.round().clamp(1.0, 65535.0) as u16
}

/// SplitMix64: a tiny, fast, portable generator, so frames do not depend on a library's choice.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform index in `0..len` (`len` small, so the modulo bias is negligible).
    fn next_index(&mut self, len: usize) -> usize {
        ((self.next_u64() >> 11) % len as u64) as usize
    }

    /// A uniform sample in the open interval (0, 1).
    fn next_open01(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
}

/// `len` unit normal samples (Box–Muller), shifted and scaled to exactly zero mean, unit variance.
fn unit_normal_table(stream: &mut SplitMix64, len: usize) -> Vec<f32> {
    let mut table: Vec<f64> = (0..len)
        .map(|_| {
            let (u1, u2) = (stream.next_open01(), stream.next_open01());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        })
        .collect();
    let mean = table.iter().sum::<f64>() / len as f64;
    let var = table.iter().map(|g| (g - mean) * (g - mean)).sum::<f64>() / len as f64;
    let scale = 1.0 / var.sqrt().max(1e-12);
    for g in &mut table {
        *g = (*g - mean) * scale;
    }
    table.into_iter().map(|g| g as f32).collect()
}

#[cfg(test)]
#[path = "render_tests.rs"]
mod tests;
