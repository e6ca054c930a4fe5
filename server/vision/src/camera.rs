//! Pinhole camera intrinsics, the default models of DESIGN.md §4, and (de)projection.

use boothcap_geometry::math::Point3;

/// Pinhole intrinsics of one camera in the OpenCV convention: pixel (u, v) with the origin at the
/// top-left pixel's centre, camera frame x right, y down, z forward.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Kinect v1 (libfreenect defaults): 640×480, fx = fy = 525, principal point at the centre.
    pub fn kinect_v1() -> Self {
        Self {
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
        }
    }

    /// Kinect v2 depth/IR camera, 512×424 (DESIGN.md §4).
    pub fn kinect_v2_depth() -> Self {
        Self {
            width: 512,
            height: 424,
            fx: 365.456,
            fy: 365.456,
            cx: 254.878,
            cy: 205.395,
        }
    }

    /// Kinect v2 colour camera, 1920×1080 (DESIGN.md §4).
    pub fn kinect_v2_color() -> Self {
        Self {
            width: 1920,
            height: 1080,
            fx: 1059.9718,
            fy: 1059.9718,
            cx: 975.7193,
            cy: 545.9533,
        }
    }

    /// The point in the camera frame seen at pixel (u, v) at depth `z_m` (z, not range).
    pub fn deproject(&self, u: f64, v: f64, z_m: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) * z_m / self.fx,
            (v - self.cy) * z_m / self.fy,
            z_m,
        )
    }

    /// The pixel where a camera-frame point projects, or `None` for points at or behind the
    /// camera plane (they have no image).
    pub fn project(&self, p_camera: &Point3<f64>) -> Option<(f64, f64)> {
        if p_camera.z.is_nan() || p_camera.z <= 0.0 {
            return None;
        }
        Some((
            self.fx * p_camera.x / p_camera.z + self.cx,
            self.fy * p_camera.y / p_camera.z + self.cy,
        ))
    }

    /// The same camera at another resolution (a binned or upscaled stream of the same sensor).
    ///
    /// Pixel centres map as `u' = (u + 0.5)·s − 0.5`, which keeps the field of view.
    pub fn scaled(&self, width: u32, height: u32) -> Self {
        let sx = f64::from(width) / f64::from(self.width.max(1));
        let sy = f64::from(height) / f64::from(self.height.max(1));
        Self {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// Unit direction of the viewing ray through pixel (u, v), in the camera frame.
    pub fn ray(&self, u: f64, v: f64) -> boothcap_geometry::math::Vector3<f64> {
        boothcap_geometry::math::Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
            .normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_deproject() {
        let k = Intrinsics::kinect_v2_color();
        let p = k.deproject(100.25, 900.75, 1.5);
        let (u, v) = k.project(&p).expect("in front");
        assert!((u - 100.25).abs() < 1e-9 && (v - 900.75).abs() < 1e-9);
        assert!(k.project(&Point3::new(0.0, 0.0, 0.0)).is_none());
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn scaled_keeps_the_field_of_view() {
        let k = Intrinsics::kinect_v1();
        let half = k.scaled(320, 240);
        let p = Point3::new(0.3, -0.2, 2.0);
        let (u, v) = k.project(&p).expect("in front");
        let (uh, vh) = half.project(&p).expect("in front");
        assert!(((u + 0.5) / 2.0 - 0.5 - uh).abs() < 1e-9);
        assert!(((v + 0.5) / 2.0 - 0.5 - vh).abs() < 1e-9);
    }
}
