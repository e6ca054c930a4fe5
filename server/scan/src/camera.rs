//! The pinhole camera the scan works in: intrinsics per pyramid level, deprojection and
//! projection (pixel (u, v) with the top-left pixel's centre at (0, 0), DESIGN.md §3).

use crate::v3::V3;

/// A pinhole depth camera: image size in pixels, focal lengths and principal point in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// The camera of the next pyramid level: half the size, each new pixel the average of a
    /// 2×2 block (so the principal point moves by half a pixel).
    pub fn half(&self) -> Self {
        Self {
            width: self.width / 2,
            height: self.height / 2,
            fx: self.fx / 2.0,
            fy: self.fy / 2.0,
            cx: (self.cx + 0.5) / 2.0 - 0.5,
            cy: (self.cy + 0.5) / 2.0 - 0.5,
        }
    }

    /// The camera-frame point seen at pixel (u, v) at depth `z_m`.
    #[inline]
    pub fn deproject(&self, u: usize, v: usize, z_m: f32) -> V3 {
        [
            (u as f32 - self.cx as f32) * z_m / self.fx as f32,
            (v as f32 - self.cy as f32) * z_m / self.fy as f32,
            z_m,
        ]
    }

    /// The pixel (continuous) where a camera-frame point appears, if it is in front.
    #[inline]
    pub fn project(&self, p_camera: V3) -> Option<(f32, f32)> {
        if p_camera[2] <= 1e-6 {
            return None;
        }
        Some((
            self.fx as f32 * p_camera[0] / p_camera[2] + self.cx as f32,
            self.fy as f32 * p_camera[1] / p_camera[2] + self.cy as f32,
        ))
    }

    /// The nearest pixel to a continuous pixel position, if inside the image.
    #[inline]
    pub fn pixel(&self, (u, v): (f32, f32)) -> Option<(usize, usize)> {
        // Truncation is the floor for the non-negative values kept (and needs no libm call).
        let (ui, vi) = (u + 0.5, v + 0.5);
        if !(ui >= 0.0 && vi >= 0.0) {
            return None;
        }
        let (ui, vi) = (ui as usize, vi as usize);
        (ui < self.width && vi < self.height).then_some((ui, vi))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_undoes_deprojection_at_every_level() {
        let k = Pinhole {
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
        };
        for level in [k, k.half(), k.half().half()] {
            let p = level.deproject(17, 33, 1.25);
            let (u, v) = level.project(p).expect("in front");
            assert!((u - 17.0).abs() < 1e-3 && (v - 33.0).abs() < 1e-3);
            assert_eq!(level.pixel((u, v)), Some((17, 33)));
        }
        // The centre of a 2×2 block is where the half-size camera sees its pixel.
        let h = k.half();
        let p = k.deproject(0, 0, 1.0);
        let q = k.deproject(1, 1, 1.0);
        let mid = [(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0, 1.0];
        let (u, v) = h.project(mid).expect("in front");
        assert!(u.abs() < 1e-4 && v.abs() < 1e-4, "{u} {v}");
    }
}
