//! The scan, frame after frame: the first frame places the volume and defines the world; each
//! later one is masked, filtered, tracked against the model ray-cast from the last pose, and
//! integrated at the pose found; the mesh comes out on demand.

use std::time::Instant;

use boothcap_geometry::math::Isometry3;

use crate::ScanError;
use crate::camera::Pinhole;
use crate::depth::{DepthFrame, PointMap};
use crate::mesh::{CropBox, Mesh};
use crate::track::{TrackOptions, track};
use crate::tsdf::TsdfVolume;

/// How a scan runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanOptions {
    /// Edge of a voxel, metres.
    pub voxel_m: f32,
    /// Truncation distance of the TSDF, metres (`None`: four voxels, at least 1 cm).
    pub truncation_m: Option<f32>,
    /// Edge of the cubic volume, metres, centred where the first frame's centre looks.
    pub volume_m: f32,
    /// Readings outside this range are dropped, metres.
    pub min_depth_m: f32,
    pub max_depth_m: f32,
    /// A pixel whose neighbour differs by more than this is on an edge and dropped, metres.
    pub edge_jump_m: f32,
    /// The bilateral filter (for tracking): window radius and the two Gaussians' σ.
    pub bilateral_radius_px: usize,
    pub bilateral_sigma_px: f32,
    pub bilateral_sigma_m: f32,
    pub track: TrackOptions,
    /// Cells with a voxel seen by fewer frames give no surface.
    pub mesh_min_weight: f32,
}

impl Default for ScanOptions {
    fn default() -> Self {
        Self {
            voxel_m: 0.004,
            truncation_m: None,
            volume_m: 0.8,
            min_depth_m: 0.3,
            max_depth_m: 3.0,
            edge_jump_m: 0.02,
            bilateral_radius_px: 2,
            bilateral_sigma_px: 2.0,
            bilateral_sigma_m: 0.01,
            track: TrackOptions::default(),
            mesh_min_weight: 1.0,
        }
    }
}

impl ScanOptions {
    pub fn truncation(&self) -> f32 {
        self.truncation_m
            .unwrap_or_else(|| (4.0 * self.voxel_m).max(0.01))
    }
}

/// What one frame did.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameReport {
    /// Whether it was fused (a frame whose tracking failed is skipped).
    pub integrated: bool,
    pub world_from_camera: Option<Isometry3<f64>>,
    pub correspondences: usize,
    pub icp_rmse_m: f64,
    /// Why tracking failed, when it did.
    pub lost: Option<String>,
    pub times: StageTimes,
}

/// Where a frame's time went, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Edge mask, bilateral filter, pyramid, vertex and normal maps.
    pub filter_ms: f64,
    pub track_ms: f64,
    pub integrate_ms: f64,
    pub raycast_ms: f64,
}

fn ms(since: &Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// A scan in progress.
pub struct Scanner {
    camera: Pinhole,
    options: ScanOptions,
    volume: Option<TsdfVolume>,
    /// The estimated pose of every fused frame.
    poses: Vec<Isometry3<f64>>,
    /// The model ray-cast from the last pose (world frame), at the tracking's finest level.
    model: Option<PointMap>,
    frames_seen: usize,
}

/// Pyramid levels used for tracking: 1 (half size) to `1 + TRACK_LEVELS - 1`.
const TRACK_LEVELS: usize = 3;

impl Scanner {
    pub fn new(camera: Pinhole, options: ScanOptions) -> Result<Self, ScanError> {
        for (name, v) in [
            ("the voxel size", options.voxel_m),
            ("the volume size", options.volume_m),
            ("the truncation distance", options.truncation()),
            ("the largest depth", options.max_depth_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ScanError::BadOption(name));
            }
        }
        Ok(Self {
            camera,
            options,
            volume: None,
            poses: Vec::new(),
            model: None,
            frames_seen: 0,
        })
    }

    pub fn volume(&self) -> Option<&TsdfVolume> {
        self.volume.as_ref()
    }

    /// The estimated `world_from_camera` of each fused frame, in order.
    pub fn poses(&self) -> &[Isometry3<f64>] {
        &self.poses
    }

    fn level_camera(&self, level: usize) -> Pinhole {
        (0..level).fold(self.camera, |k, _| k.half())
    }

    /// Feeds one frame.
    pub fn add_frame(&mut self, depth: &DepthFrame) -> Result<FrameReport, ScanError> {
        let k = self.camera;
        if depth.width != k.width || depth.height != k.height {
            return Err(ScanError::FrameSize {
                width: k.width,
                height: k.height,
                got_width: depth.width,
                got_height: depth.height,
            });
        }
        self.frames_seen += 1;
        let o = &self.options;
        let mut times = StageTimes::default();
        let t = Instant::now();
        let masked = depth.masked(o.min_depth_m, o.max_depth_m, o.edge_jump_m);
        let (pose, correspondences, rmse) = match (&self.volume, &self.model) {
            (None, _) => {
                self.volume = Some(self.place_volume(&masked)?);
                (Isometry3::identity(), 0, 0.0)
            }
            (Some(_), Some(model)) => {
                let filtered = masked.bilateral(
                    o.bilateral_radius_px,
                    o.bilateral_sigma_px,
                    o.bilateral_sigma_m,
                );
                let mut pyramid = vec![filtered];
                for _ in 0..TRACK_LEVELS {
                    let next = pyramid[pyramid.len() - 1].half(o.edge_jump_m);
                    pyramid.push(next);
                }
                let mut levels: Vec<(PointMap, Pinhole)> = (1..=TRACK_LEVELS)
                    .map(|l| {
                        let cam = self.level_camera(l);
                        (PointMap::from_depth(&pyramid[l], &cam, o.edge_jump_m), cam)
                    })
                    .collect();
                levels.reverse();
                times.filter_ms = ms(&t);
                let t = Instant::now();
                let last = self.poses[self.poses.len() - 1];
                // The last pose is the first guess: a constant-velocity guess slid along the
                // weakly constrained direction of the part's faces on the simulator's arc.
                let model_camera = self.level_camera(1);
                let found = track(&levels, model, &model_camera, &last, &last, &o.track);
                times.track_ms = ms(&t);
                let found = match found {
                    Ok(f) => f,
                    Err(why) => {
                        return Ok(FrameReport {
                            integrated: false,
                            world_from_camera: None,
                            correspondences: 0,
                            icp_rmse_m: f64::NAN,
                            lost: Some(why),
                            times,
                        });
                    }
                };
                (found.world_from_camera, found.correspondences, found.rmse_m)
            }
            (Some(_), None) => (self.poses[self.poses.len() - 1], 0, 0.0),
        };
        let model_camera = self.level_camera(1);
        let (min_d, max_d) = (self.options.min_depth_m, self.options.max_depth_m);
        let volume = self
            .volume
            .as_mut()
            .ok_or(ScanError::NoDepthToPlaceVolume)?;
        let t = Instant::now();
        volume.integrate(&masked, &k, &pose);
        times.integrate_ms = ms(&t);
        let t = Instant::now();
        self.model = Some(volume.raycast(&model_camera, &pose, min_d, max_d));
        times.raycast_ms = ms(&t);
        self.poses.push(pose);
        Ok(FrameReport {
            integrated: true,
            world_from_camera: Some(pose),
            correspondences,
            icp_rmse_m: rmse,
            lost: None,
            times,
        })
    }

    /// A cube of `volume_m` centred on the first frame's optical axis at the median depth of
    /// its central ninth.
    fn place_volume(&self, masked: &DepthFrame) -> Result<TsdfVolume, ScanError> {
        let (w, h) = (masked.width, masked.height);
        let mut central: Vec<f32> = (h / 3..2 * h / 3)
            .flat_map(|v| (w / 3..2 * w / 3).map(move |u| (u, v)))
            .map(|(u, v)| masked.at(u, v))
            .filter(|&d| d > 0.0)
            .collect();
        if central.is_empty() {
            return Err(ScanError::NoDepthToPlaceVolume);
        }
        let mid = central.len() / 2;
        let (_, &mut median, _) = central.select_nth_unstable_by(mid, f32::total_cmp);
        let o = &self.options;
        let n = (o.volume_m / o.voxel_m).ceil() as usize + 1;
        let half = o.voxel_m * (n - 1) as f32 / 2.0;
        TsdfVolume::new(
            [-half, -half, median - half],
            o.voxel_m,
            [n, n, n],
            o.truncation(),
        )
    }

    /// The mesh of everything scanned so far, world frame, optionally cropped, reduced to its
    /// largest component and decimated (cell edge, metres).
    pub fn mesh(
        &self,
        crop: Option<&CropBox>,
        largest_only: bool,
        decimate_m: Option<f32>,
    ) -> Mesh {
        let Some(volume) = &self.volume else {
            return Mesh::default();
        };
        let mut mesh = Mesh::from_tsdf(volume, self.options.mesh_min_weight);
        if let Some(c) = crop {
            mesh = mesh.cropped(c);
        }
        if largest_only {
            mesh = mesh.largest_component();
        }
        if let Some(cell) = decimate_m {
            mesh = mesh.decimated(cell);
        }
        mesh
    }
}
