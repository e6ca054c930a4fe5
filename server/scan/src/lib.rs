//! Scanning a part into a mesh, KinectFusion's way: depth frames filtered ([`depth`]), tracked
//! frame to model by projective point-to-plane ICP over a pyramid ([`track`]), fused into a
//! truncated signed distance volume ([`tsdf`]), meshed by marching cubes and cleaned ([`mesh`]),
//! and written as STL, PLY or OBJ or read back from them ([`mesh_io`]); [`scanner`] runs the
//! chain frame after frame. On a mesh, [`spray`] puts the demonstrated spray: stand-off and
//! angle to the surface (ray casting, [`raycast_mesh`]) and the film a spray-gun model lays.
//!
//! Pure: no IO beyond the writers' `std::io::Write`, no async, no network. Frames: the scan's
//! `world` is the first frame's camera (x right, y down, z forward), as in KinectFusion.

pub mod camera;
pub mod depth;
pub mod mesh;
pub mod mesh_io;
pub mod raycast_mesh;
pub mod scanner;
pub mod spray;
pub mod track;
pub mod tsdf;

pub use camera::Pinhole;
pub use depth::DepthFrame;
pub use mesh::{CropBox, Mesh};
pub use mesh_io::{
    MeshFormat, MeshReadError, read_mesh, write_mesh, write_ply_scalar, write_stl_scaled,
};
pub use raycast_mesh::{MeshHit, MeshRaycaster};
pub use scanner::{FrameReport, ScanOptions, Scanner, StageTimes};
pub use spray::{
    Deposition, Film, FilmOptions, FilmStats, GunSample, SprayGeometry, SprayGun, simulate_film,
    spray_geometry,
};
pub use tsdf::TsdfVolume;

use thiserror::Error;

/// Why a scan step could not run.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum ScanError {
    #[error("depth frame is {got_width}×{got_height}, the camera is {width}×{height}")]
    FrameSize {
        width: usize,
        height: usize,
        got_width: usize,
        got_height: usize,
    },
    #[error("{0} must be a positive, finite number")]
    BadOption(&'static str),
    #[error("the first frame has no valid depth near its centre to place the volume on")]
    NoDepthToPlaceVolume,
    #[error("the volume of {voxels} voxels is too large (at most {max}): raise the voxel size")]
    VolumeTooLarge { voxels: usize, max: usize },
    #[error("tracking lost at frame {frame}: {why}")]
    TrackingLost { frame: usize, why: String },
    #[error("unknown mesh format {0:?}: expected stl, ply or obj")]
    UnknownFormat(String),
}

/// Small 3-vectors of the hot loops, as plain arrays (cheap at every optimisation level).
pub(crate) mod v3 {
    pub type V3 = [f32; 3];

    #[inline]
    pub fn sub(a: V3, b: V3) -> V3 {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    #[inline]
    pub fn add(a: V3, b: V3) -> V3 {
        [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
    }
    #[inline]
    pub fn scale(a: V3, s: f32) -> V3 {
        [a[0] * s, a[1] * s, a[2] * s]
    }
    #[inline]
    pub fn dot(a: V3, b: V3) -> f32 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }
    #[inline]
    pub fn cross(a: V3, b: V3) -> V3 {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }
    #[inline]
    pub fn norm(a: V3) -> f32 {
        dot(a, a).sqrt()
    }
    /// A rigid transform as a row-major 3×4 matrix of f32, for applying to many points.
    #[derive(Clone, Copy, Debug)]
    pub struct Rt(pub [[f32; 4]; 3]);

    impl Rt {
        pub fn from_iso(iso: &boothcap_geometry::math::Isometry3<f64>) -> Self {
            let m = iso.to_homogeneous();
            let mut out = [[0f32; 4]; 3];
            for (r, row) in out.iter_mut().enumerate() {
                for (c, cell) in row.iter_mut().enumerate() {
                    *cell = m[(r, c)] as f32;
                }
            }
            Self(out)
        }
        #[inline]
        pub fn point(&self, p: V3) -> V3 {
            let m = &self.0;
            [
                m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3],
                m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3],
                m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3],
            ]
        }
        #[inline]
        pub fn vector(&self, p: V3) -> V3 {
            let m = &self.0;
            [
                m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2],
                m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2],
                m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2],
            ]
        }
    }
}

/// Runs `f` over `n` items split into contiguous chunks, one per available core, and returns
/// the chunks' results in order.
pub(crate) fn par_chunks<T: Send>(
    n: usize,
    f: impl Fn(std::ops::Range<usize>) -> T + Sync,
) -> Vec<T> {
    let threads = std::thread::available_parallelism()
        .map(|t| t.get())
        .unwrap_or(1)
        .clamp(1, 8)
        .min(n.max(1));
    if threads <= 1 {
        return vec![f(0..n)];
    }
    let chunk = n.div_ceil(threads);
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let f = &f;
                let range = (t * chunk).min(n)..((t + 1) * chunk).min(n);
                s.spawn(move || f(range))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| match h.join() {
                Ok(v) => v,
                Err(panic) => std::panic::resume_unwind(panic),
            })
            .collect()
    })
}
