//! Pinhole camera intrinsics, the default models of DESIGN.md §4, (de)projection, and Brown–Conrady
//! lens distortion.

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

/// Brown–Conrady lens distortion in OpenCV's convention and order (k1, k2, p1, p2, k3), acting on
/// normalised image coordinates (x, y) = (X/Z, Y/Z): a pixel is `fx·x_d + cx` with
/// `(x_d, y_d) = distort(x, y)`. All zero is a pinhole lens.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    /// Whether this is a pinhole lens (every coefficient zero).
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Where the lens images the undistorted normalised point (x, y).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The undistorted normalised point the lens images at (x_d, y_d): Newton's method on
    /// [`Distortion::distort`] from (x_d, y_d), to 1e-12 (a few iterations for a camera lens).
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        if self.is_none() {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs() < 1e-12 && ey.abs() < 1e-12 {
                break;
            }
            // The Jacobian of distort at (x, y), by central differences (the coefficients are
            // small and smooth, so this is exact to ~1e-10 and keeps one formula).
            let h = 1e-6;
            let (ax, ay) = self.distort(x + h, y);
            let (bx, by) = self.distort(x - h, y);
            let (cx, cy) = self.distort(x, y + h);
            let (dx, dy) = self.distort(x, y - h);
            let (j00, j10) = ((ax - bx) / (2.0 * h), (ay - by) / (2.0 * h));
            let (j01, j11) = ((cx - dx) / (2.0 * h), (cy - dy) / (2.0 * h));
            let det = j00 * j11 - j01 * j10;
            if det.abs() < 1e-12 {
                break;
            }
            x -= (j11 * ex - j01 * ey) / det;
            y -= (-j10 * ex + j00 * ey) / det;
        }
        (x, y)
    }
}

impl Intrinsics {
    /// The pixel a pinhole camera with these intrinsics would see where a camera with `lens`
    /// sees pixel (u, v): the pixel undistorted.
    pub fn undistort_pixel(&self, lens: &Distortion, u: f64, v: f64) -> (f64, f64) {
        let (x, y) = lens.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        (self.fx * x + self.cx, self.fy * y + self.cy)
    }

    /// The pixel where a camera-frame point is seen through `lens`, or `None` behind the
    /// camera plane.
    pub fn project_distorted(
        &self,
        lens: &Distortion,
        p_camera: &Point3<f64>,
    ) -> Option<(f64, f64)> {
        if p_camera.z.is_nan() || p_camera.z <= 0.0 {
            return None;
        }
        let (x, y) = lens.distort(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        Some((self.fx * x + self.cx, self.fy * y + self.cy))
    }

    /// The viewing ray through pixel (u, v) of a camera with `lens`, scaled to z = 1.
    pub fn ray_z1_distorted(
        &self,
        lens: &Distortion,
        u: f64,
        v: f64,
    ) -> boothcap_geometry::math::Vector3<f64> {
        let (x, y) = lens.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        boothcap_geometry::math::Vector3::new(x, y, 1.0)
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

    #[test]
    fn undistort_inverts_distort_across_a_kinect_image() {
        // Kinect v1 RGB coefficients from a ROS calibration: strong barrel distortion.
        let lens = Distortion {
            k1: 0.2624,
            k2: -0.9531,
            p1: -0.0054,
            p2: 0.0026,
            k3: 1.1633,
        };
        let k = Intrinsics::kinect_v1();
        for (u, v) in [(0.0, 0.0), (639.0, 479.0), (320.0, 100.0), (10.0, 470.0)] {
            let (uu, vu) = k.undistort_pixel(&lens, u, v);
            let p = k.deproject(uu, vu, 2.0);
            let (ud, vd) = k.project_distorted(&lens, &p).expect("in front");
            assert!(
                (ud - u).abs() < 1e-6 && (vd - v).abs() < 1e-6,
                "{u},{v}: {ud},{vd}"
            );
            // The corner moves by pixels: the correction is not negligible.
            if u == 0.0 {
                assert!((uu - u).hypot(vu - v) > 5.0, "corner moved {uu},{vu}");
            }
        }
        assert_eq!(Distortion::default().undistort(0.3, -0.2), (0.3, -0.2));
    }
}
