//! A depth camera's measured points corrected for the errors of its factory calibration: focal
//! length and principal point (in normalised image coordinates) and depth scale and offset.
//!
//! A point the camera measured as `p = (x, y, z)` from its factory intrinsics is, with the true
//! ones, `z' = α z + β`, `x' = (a_x x/z + b_x) z'`, `y' = (a_y y/z + b_y) z'`: a focal length
//! off by a factor scales the normalised coordinate (`a = f_factory / f_true`), a principal point
//! off by `δ` pixels shifts it (`b = −δ / f_true`), and a depth reading `z (1 + s) + o` is undone
//! by `α = 1/(1 + s)`, `β = −o/(1 + s)`. The wand calibration estimates the six numbers per
//! camera ([`crate::wand::WandOptions::estimate_lens`]); the aggregator and `eval` apply them to
//! every observation before the camera's pose.

use crate::math::{Matrix3, Point3};

/// The six numbers of one camera's correction, in parameter order `[a_x, b_x, a_y, b_y, α, β]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LensCorrection {
    /// Normalised x scale (factory over true focal length).
    pub a_x: f64,
    /// Normalised x shift (minus the principal point's error over the true focal length).
    pub b_x: f64,
    pub a_y: f64,
    pub b_y: f64,
    /// Depth scale: true z over measured z, before the offset.
    pub depth_scale: f64,
    /// Depth offset added after the scale, metres.
    pub depth_offset_m: f64,
}

impl Default for LensCorrection {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// The number of parameters of a [`LensCorrection`].
pub const LENS_PARAMETERS: usize = 6;

impl LensCorrection {
    /// No correction.
    pub const IDENTITY: Self = Self {
        a_x: 1.0,
        b_x: 0.0,
        a_y: 1.0,
        b_y: 0.0,
        depth_scale: 1.0,
        depth_offset_m: 0.0,
    };

    /// Whether this is no correction at all.
    pub fn is_identity(&self) -> bool {
        *self == Self::IDENTITY
    }

    /// The corrected point of a measured point (unchanged at or behind the camera plane).
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        if p.z.is_nan() || p.z <= 0.0 {
            return *p;
        }
        let z = self.depth_scale * p.z + self.depth_offset_m;
        Point3::new(
            (self.a_x * p.x / p.z + self.b_x) * z,
            (self.a_y * p.y / p.z + self.b_y) * z,
            z,
        )
    }

    /// The corrected covariance of a measured point: the correction's Jacobian applied to it
    /// (it scales the point by at most a few per cent, and so its uncertainty).
    pub fn apply_cov(&self, p: &Point3<f64>, cov_m2: &Matrix3<f64>) -> Matrix3<f64> {
        if self.is_identity() || p.z.is_nan() || p.z <= 0.0 {
            return *cov_m2;
        }
        let j = self.point_jacobian(p);
        j * cov_m2 * j.transpose()
    }

    /// ∂apply/∂p at `p`.
    fn point_jacobian(&self, p: &Point3<f64>) -> Matrix3<f64> {
        let (x, y, z) = (p.x, p.y, p.z);
        let zc = self.depth_scale * z + self.depth_offset_m;
        let (nx, ny) = (self.a_x * x / z + self.b_x, self.a_y * y / z + self.b_y);
        let s = self.depth_scale;
        Matrix3::new(
            self.a_x * zc / z,
            0.0,
            -self.a_x * x / (z * z) * zc + nx * s,
            0.0,
            self.a_y * zc / z,
            -self.a_y * y / (z * z) * zc + ny * s,
            0.0,
            0.0,
            s,
        )
    }

    /// ∂apply/∂θ at `p`, θ in parameter order `[a_x, b_x, a_y, b_y, α, β]`.
    pub fn parameter_jacobian(&self, p: &Point3<f64>) -> nalgebra::SMatrix<f64, 3, 6> {
        let mut j = nalgebra::SMatrix::<f64, 3, 6>::zeros();
        if p.z.is_nan() || p.z <= 0.0 {
            return j;
        }
        let zc = self.depth_scale * p.z + self.depth_offset_m;
        let (xn, yn) = (p.x / p.z, p.y / p.z);
        let (nx, ny) = (self.a_x * xn + self.b_x, self.a_y * yn + self.b_y);
        j[(0, 0)] = xn * zc;
        j[(0, 1)] = zc;
        j[(1, 2)] = yn * zc;
        j[(1, 3)] = zc;
        // α and β move z', and with it x' and y'.
        j[(0, 4)] = nx * p.z;
        j[(1, 4)] = ny * p.z;
        j[(2, 4)] = p.z;
        j[(0, 5)] = nx;
        j[(1, 5)] = ny;
        j[(2, 5)] = 1.0;
        j
    }

    /// The parameters as a vector, in parameter order.
    pub fn to_array(&self) -> [f64; LENS_PARAMETERS] {
        [
            self.a_x,
            self.b_x,
            self.a_y,
            self.b_y,
            self.depth_scale,
            self.depth_offset_m,
        ]
    }

    /// The correction with `delta` added to its parameters.
    pub fn plus(&self, delta: &[f64]) -> Self {
        Self {
            a_x: self.a_x + delta[0],
            b_x: self.b_x + delta[1],
            a_y: self.a_y + delta[2],
            b_y: self.b_y + delta[3],
            depth_scale: self.depth_scale + delta[4],
            depth_offset_m: self.depth_offset_m + delta[5],
        }
    }

    /// The correction of the same camera when the whole frame is scaled by `s` (a similarity
    /// that puts the wand's frame on the robot's): depth scale and offset scale with it, the
    /// normalised coordinates do not.
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            depth_scale: self.depth_scale * s,
            depth_offset_m: self.depth_offset_m * s,
            ..*self
        }
    }

    /// The depth sensor's scale error this correction undoes: a reading is `z (1 + e) + o`
    /// with `e = 1/α − 1`.
    pub fn depth_scale_error(&self) -> f64 {
        1.0 / self.depth_scale - 1.0
    }

    /// The depth sensor's offset this correction undoes, metres (`o = −β/α`).
    pub fn depth_offset_error_m(&self) -> f64 {
        -self.depth_offset_m / self.depth_scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undoes_a_depth_camera_with_wrong_intrinsics_and_depth_bias() {
        // True camera: f 530.25, c (322.0, 237.0); factory: 525, (319.5, 239.5); depth reads
        // z·1.004 + 3 mm.
        let (f_t, cx_t, cy_t) = (530.25, 322.0, 237.0);
        let (f_f, cx_f, cy_f) = (525.0, 319.5, 239.5);
        let (s, o) = (0.004, 0.003);
        let corr = LensCorrection {
            a_x: f_f / f_t,
            b_x: -(cx_t - cx_f) / f_t,
            a_y: f_f / f_t,
            b_y: -(cy_t - cy_f) / f_t,
            depth_scale: 1.0 / (1.0 + s),
            depth_offset_m: -o / (1.0 + s),
        };
        let truth = Point3::new(0.41, -0.27, 1.93);
        let (u, v) = (
            f_t * truth.x / truth.z + cx_t,
            f_t * truth.y / truth.z + cy_t,
        );
        let z_read = truth.z * (1.0 + s) + o;
        let measured = Point3::new((u - cx_f) / f_f * z_read, (v - cy_f) / f_f * z_read, z_read);
        assert!((measured - truth).norm() > 0.005, "the error is real");
        let fixed = corr.apply(&measured);
        assert!((fixed - truth).norm() < 1e-12, "{fixed} vs {truth}");
        assert!((corr.depth_scale_error() - s).abs() < 1e-12);
        assert!((corr.depth_offset_error_m() - o).abs() < 1e-12);
        assert_eq!(LensCorrection::IDENTITY.apply(&measured), measured);
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let c = LensCorrection {
            a_x: 1.01,
            b_x: -0.004,
            a_y: 0.993,
            b_y: 0.006,
            depth_scale: 0.997,
            depth_offset_m: 0.002,
        };
        let p = Point3::new(0.3, -0.2, 1.7);
        let j = c.parameter_jacobian(&p);
        let h = 1e-7;
        for k in 0..LENS_PARAMETERS {
            let mut d = [0.0; LENS_PARAMETERS];
            d[k] = h;
            let numeric = (c.plus(&d).apply(&p) - c.apply(&p)) / h;
            for r in 0..3 {
                assert!((numeric[r] - j[(r, k)]).abs() < 1e-5, "θ{k} row {r}");
            }
        }
        let jp = c.point_jacobian(&p);
        for k in 0..3 {
            let mut q = p;
            q[k] += h;
            let numeric = (c.apply(&q) - c.apply(&p)) / h;
            for r in 0..3 {
                assert!((numeric[r] - jp[(r, k)]).abs() < 1e-5, "p{k} row {r}");
            }
        }
    }
}
