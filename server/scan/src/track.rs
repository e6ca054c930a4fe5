//! Frame-to-model tracking, KinectFusion's way: projective point-to-plane ICP of the new
//! frame's vertex maps (coarse to fine over the pyramid) against the model's vertex and normal
//! maps ray-cast from the previous pose. Correspondences are found by projecting each vertex
//! into the model's image, not by a nearest-neighbour search, so each iteration is one pass.

use boothcap_geometry::math::{Isometry3, Matrix6, Vector3, Vector6};

use crate::camera::Pinhole;
use crate::depth::PointMap;
use crate::v3::{self, Rt};

/// How tracking iterates.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackOptions {
    /// Iterations per pyramid level, coarsest first.
    pub iterations: Vec<usize>,
    /// Pairs farther apart than this are not correspondences, metres (per level, coarsest
    /// first; the last value serves any further level).
    pub max_distance_m: Vec<f32>,
    /// Pairs whose normals differ by more than this angle are not correspondences, radians.
    pub max_normal_angle_rad: f32,
    /// Residuals beyond this get Huber's down-weighting, metres.
    pub huber_m: f32,
    /// Fewer correspondences than this at the finest level: tracking is lost.
    pub min_correspondences: usize,
}

impl Default for TrackOptions {
    fn default() -> Self {
        Self {
            iterations: vec![10, 6, 4],
            max_distance_m: vec![0.05, 0.03, 0.015],
            max_normal_angle_rad: 35f32.to_radians(),
            huber_m: 0.005,
            min_correspondences: 500,
        }
    }
}

/// What tracking found.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackResult {
    pub world_from_camera: Isometry3<f64>,
    /// Correspondences at the last iteration of the finest level.
    pub correspondences: usize,
    /// Their RMS point-to-plane distance, metres.
    pub rmse_m: f64,
}

/// The normal equations of one pass and its residual statistics.
#[derive(Clone, Copy)]
struct Normal {
    a: Matrix6<f64>,
    b: Vector6<f64>,
    count: usize,
    sum_sq: f64,
}

impl Normal {
    fn zero() -> Self {
        Self {
            a: Matrix6::zeros(),
            b: Vector6::zeros(),
            count: 0,
            sum_sq: 0.0,
        }
    }
}

/// Tracks a frame: `levels` are its camera-frame point maps, coarsest first, with their
/// cameras; `model` is the world-frame map ray-cast through `model_camera` from
/// `world_from_model_camera`; `initial` is the first guess of `world_from_camera`. `Err` (why)
/// when too few correspondences remain or a step's equations are singular.
pub fn track(
    levels: &[(PointMap, Pinhole)],
    model: &PointMap,
    model_camera: &Pinhole,
    world_from_model_camera: &Isometry3<f64>,
    initial: &Isometry3<f64>,
    options: &TrackOptions,
) -> Result<TrackResult, String> {
    let model_from_world = Rt::from_iso(&world_from_model_camera.inverse());
    let cos_max = options.max_normal_angle_rad.cos();
    let mut pose = *initial;
    let mut last = Normal::zero();
    for (level, (map, _)) in levels.iter().enumerate() {
        let iterations = options.iterations.get(level).copied().unwrap_or(4);
        let max_d = *options
            .max_distance_m
            .get(level)
            .or(options.max_distance_m.last())
            .unwrap_or(&0.02);
        for _ in 0..iterations {
            let world_from_camera = Rt::from_iso(&pose);
            let parts = crate::par_chunks(map.height, |rows| {
                let mut acc = Normal::zero();
                for v in rows {
                    for u in 0..map.width {
                        let i = v * map.width + u;
                        if !map.valid(i) {
                            continue;
                        }
                        let p = world_from_camera.point(map.points_m[i]);
                        let n_frame = world_from_camera.vector(map.normals[i]);
                        let Some((mu, mv)) = model_camera
                            .project(model_from_world.point(p))
                            .and_then(|uv| model_camera.pixel(uv))
                        else {
                            continue;
                        };
                        let j = mv * model.width + mu;
                        if !model.valid(j) {
                            continue;
                        }
                        let (q, n) = (model.points_m[j], model.normals[j]);
                        let d = v3::sub(p, q);
                        if v3::norm(d) > max_d || v3::dot(n, n_frame) < cos_max {
                            continue;
                        }
                        let r = f64::from(v3::dot(n, d));
                        let w = if r.abs() <= f64::from(options.huber_m) {
                            1.0
                        } else {
                            f64::from(options.huber_m) / r.abs()
                        };
                        let c = v3::cross(p, n);
                        let j6 = Vector6::new(
                            f64::from(c[0]),
                            f64::from(c[1]),
                            f64::from(c[2]),
                            f64::from(n[0]),
                            f64::from(n[1]),
                            f64::from(n[2]),
                        );
                        acc.a += j6 * j6.transpose() * w;
                        acc.b += j6 * (r * w);
                        acc.count += 1;
                        acc.sum_sq += r * r;
                    }
                }
                acc
            });
            let mut total = Normal::zero();
            for p in parts {
                total.a += p.a;
                total.b += p.b;
                total.count += p.count;
                total.sum_sq += p.sum_sq;
            }
            if total.count < 6 * 10 {
                return Err(format!(
                    "{} correspondences at pyramid level {} (of {})",
                    total.count,
                    levels.len() - level,
                    levels.len()
                ));
            }
            let step = total
                .a
                .cholesky()
                .ok_or_else(|| "the ICP equations are singular".to_owned())?
                .solve(&-total.b);
            let rotation = Vector3::new(step[0], step[1], step[2]);
            let translation = Vector3::new(step[3], step[4], step[5]);
            pose = Isometry3::new(translation, rotation) * pose;
            last = total;
            if rotation.norm() < 1e-6 && translation.norm() < 1e-6 {
                break;
            }
        }
    }
    if last.count < options.min_correspondences {
        return Err(format!(
            "{} correspondences at the finest level (at least {} needed)",
            last.count, options.min_correspondences
        ));
    }
    Ok(TrackResult {
        world_from_camera: pose,
        correspondences: last.count,
        rmse_m: (last.sum_sq / last.count.max(1) as f64).sqrt(),
    })
}
