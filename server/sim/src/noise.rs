//! The depth sensor model: Kinect v2 axial noise against distance and incidence angle
//! (DESIGN.md §4), its spatially correlated share, the valid range, flying pixels, and colour
//! sensor noise.

use crate::SimError;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// How a simulated camera corrupts what it sees.
///
/// Depth noise is `σ_z(z, θ) · (√f · c(u, v) + √(1 − f) · n(u, v))` with `σ_z` the axial model of
/// [`kinect_v2_axial_sigma_m`] scaled by `depth_sigma_scale`, `f` the correlated variance
/// fraction, `c` a per-frame unit-variance field drawn on a coarse grid of
/// `correlated_cell_px`-pixel cells and bilinearly upsampled (then renormalised so its variance
/// is one everywhere), and `n` independent per-pixel unit normals. The correlated share is what
/// a real sensor shows as low-frequency wobble: averaging over a marker's pixels cannot remove it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseModel {
    /// Multiplies the Kinect v2 axial σ; 1 is the model, 0 turns depth noise off.
    pub depth_sigma_scale: f64,
    /// Share of the depth noise variance that is spatially correlated, 0..=1.
    pub correlated_variance_fraction: f64,
    /// Cell size of the correlated field's coarse grid, pixels.
    pub correlated_cell_px: u32,
    /// Standard deviation of the colour noise, 8-bit levels per channel.
    pub colour_sigma_levels: f64,
    /// Depths (z) outside `min_depth_m..=max_depth_m` read as invalid (0).
    pub min_depth_m: f64,
    /// See `min_depth_m`.
    pub max_depth_m: f64,
    /// Surfaces seen at a larger incidence angle (between the ray and the surface normal) read as
    /// invalid, as a time-of-flight sensor loses them at grazing angles.
    pub max_incidence_rad: f64,
    /// Flying pixels: a depth pixel whose footprint straddles a depth edge (a marker ball's rim
    /// in front of the scene, an edge of the scene itself) reads the footprint's mean depth, a
    /// point in mid-air between foreground and background, as a time-of-flight sensor mixes
    /// the two returns.
    pub flying_pixels: bool,
}

impl NoiseModel {
    /// The Kinect v2 model of DESIGN.md §4 with half the depth variance correlated over 16-pixel
    /// cells, range 0.5–4.5 m, invalid beyond 80° incidence, and 1.5 levels of colour noise.
    pub fn kinect_v2() -> Self {
        Self {
            depth_sigma_scale: 1.0,
            correlated_variance_fraction: 0.5,
            correlated_cell_px: 16,
            colour_sigma_levels: 1.5,
            min_depth_m: 0.5,
            max_depth_m: 4.5,
            max_incidence_rad: 80f64.to_radians(),
            flying_pixels: true,
        }
    }

    /// No depth or colour noise and no flying pixels, for tests; the valid range and grazing
    /// cut-off stay those of [`NoiseModel::kinect_v2`], since they are deterministic properties
    /// of the sensor.
    pub fn none() -> Self {
        Self {
            depth_sigma_scale: 0.0,
            colour_sigma_levels: 0.0,
            flying_pixels: false,
            ..Self::kinect_v2()
        }
    }

    /// The depth noise σ this model gives at depth `z_m` and incidence `incidence_rad`, metres.
    pub fn depth_sigma_m(&self, z_m: f64, incidence_rad: f64) -> f64 {
        self.depth_sigma_scale * kinect_v2_axial_sigma_m(z_m, incidence_rad)
    }

    /// Whether a surface at depth `z_m` seen at `incidence_rad` gives a valid depth reading.
    pub fn is_valid(&self, z_m: f64, incidence_rad: f64) -> bool {
        z_m >= self.min_depth_m
            && z_m <= self.max_depth_m
            && incidence_rad <= self.max_incidence_rad
    }

    /// Checks that every field is in its meaningful range.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &'static str, reason: &str| {
            Err(SimError::Noise {
                field,
                reason: reason.to_owned(),
            })
        };
        if !(self.depth_sigma_scale >= 0.0 && self.depth_sigma_scale.is_finite()) {
            return bad("depth_sigma_scale", "must be finite and non-negative");
        }
        if !(0.0..=1.0).contains(&self.correlated_variance_fraction) {
            return bad("correlated_variance_fraction", "must be in 0..=1");
        }
        if self.correlated_cell_px == 0 {
            return bad("correlated_cell_px", "must be at least 1");
        }
        if !(self.colour_sigma_levels >= 0.0 && self.colour_sigma_levels <= 40.0) {
            return bad("colour_sigma_levels", "must be in 0..=40");
        }
        if !(self.min_depth_m > 0.0
            && self.max_depth_m > self.min_depth_m
            && self.max_depth_m < 65.0)
        {
            return bad(
                "min_depth_m",
                "need 0 < min_depth_m < max_depth_m < 65 m (16-bit mm)",
            );
        }
        if !(self.max_incidence_rad > 0.0 && self.max_incidence_rad <= FRAC_PI_2) {
            return bad("max_incidence_rad", "must be in (0, π/2]");
        }
        Ok(())
    }
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self::kinect_v2()
    }
}

/// Kinect v2 axial depth noise (Fankhauser et al. 2015, as quoted in DESIGN.md §4):
/// `σ_z(mm) = 1.5 − 0.5 z + 0.3 z² + 0.1 z^1.5 θ² / (π/2 − θ)²`, z in metres, θ the incidence
/// angle; returned in metres. It gives 1.3 mm at 0.6 m, 1.4 mm at 1.5 m and 4.3 mm at 4 m head-on,
/// matching the seed's 1–1.5 mm at 0.6–1.6 m and about 3.5 mm at the far end.
pub fn kinect_v2_axial_sigma_m(z_m: f64, incidence_rad: f64) -> f64 {
    let theta = incidence_rad.clamp(0.0, FRAC_PI_2 - 1e-3);
    let grazing = theta * theta / ((FRAC_PI_2 - theta) * (FRAC_PI_2 - theta));
    let sigma_mm = 1.5 - 0.5 * z_m + 0.3 * z_m * z_m + 0.1 * z_m.max(0.0).powf(1.5) * grazing;
    sigma_mm.max(0.0) * 1e-3
}

/// SplitMix64's finaliser: a fast, well-mixed hash used to derive per-frame seeds.
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axial_model_matches_the_seed_numbers() {
        let mm = |z: f64, th: f64| kinect_v2_axial_sigma_m(z, th) * 1e3;
        assert!((mm(0.6, 0.0) - 1.308).abs() < 1e-9);
        assert!((mm(1.5, 0.0) - 1.425).abs() < 1e-9);
        assert!((mm(4.0, 0.0) - 4.3).abs() < 1e-9);
        assert!(mm(2.0, 70f64.to_radians()) > mm(2.0, 0.0) * 1.5);
        assert!(mm(2.0, FRAC_PI_2).is_finite());
    }

    #[test]
    fn validate_rejects_nonsense() {
        assert!(NoiseModel::kinect_v2().validate().is_ok());
        assert!(NoiseModel::none().validate().is_ok());
        let mut m = NoiseModel::kinect_v2();
        m.correlated_variance_fraction = 1.5;
        assert!(m.validate().is_err());
        let mut m = NoiseModel::kinect_v2();
        m.max_depth_m = 0.1;
        assert!(m.validate().is_err());
    }
}
