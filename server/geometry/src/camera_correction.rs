//! A calibrated camera's corrections of its measurements, applied before its pose: its latency
//! against the calibration's reference camera and its [`LensCorrection`]. The one function that
//! turns a camera-frame measurement into a booth-frame observation with them
//! ([`CameraCorrection::observation`]) serves the live aggregator's ingest, its re-fusing of a
//! stopped session, and `eval`.

use crate::fusion::Observation;
use crate::lens_correction::LensCorrection;
use crate::math::{Isometry3, Matrix3, Point3, Vector3};
use crate::wand::WandCamera;

/// One camera's corrections, as a calibration record stores them. Every field defaults to
/// "no correction", so records and files from before temporal calibration read as zero latency
/// and an identity lens.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraCorrection {
    /// This camera's stamps minus the reference camera's for the same instant, ns (the wand's
    /// `time_offset_ns`): subtracted from every stamp of the camera.
    #[serde(default)]
    pub latency_ns: i64,
    /// Standard deviation of `latency_ns`, ns (0 when not estimated).
    #[serde(default)]
    pub latency_sigma_ns: f64,
    /// The correction of the camera's measured points, before its pose.
    #[serde(default)]
    pub lens: LensCorrection,
}

impl CameraCorrection {
    /// No correction at all.
    pub const NONE: Self = Self {
        latency_ns: 0,
        latency_sigma_ns: 0.0,
        lens: LensCorrection::IDENTITY,
    };

    /// What a wand solve estimated for one camera.
    pub fn from_wand(camera: &WandCamera) -> Self {
        Self {
            latency_ns: camera.time_offset_ns,
            latency_sigma_ns: camera.time_offset_sigma_ns,
            lens: camera.lens,
        }
    }

    /// Whether this corrects nothing.
    pub fn is_none(&self) -> bool {
        self.latency_ns == 0 && self.lens.is_identity()
    }

    /// A stamp of this camera (aggregator time) put on the reference camera's time.
    pub fn time_ns(&self, t_ns: i64) -> i64 {
        t_ns.saturating_sub(self.latency_ns)
    }

    /// A measured point (camera frame) with the lens corrected, still in the camera frame.
    pub fn point(&self, p_camera_m: &Point3<f64>) -> Point3<f64> {
        self.lens.apply(p_camera_m)
    }

    /// The booth-frame observation of a camera-frame measurement stamped `t_ns` (aggregator
    /// time, before the latency): the stamp less the latency, the point and its covariance
    /// (per-axis σ in the camera frame) through the lens correction, then the pose.
    pub fn observation(
        &self,
        camera: &str,
        target: &str,
        t_ns: i64,
        position_camera_m: Point3<f64>,
        sigma_camera_m: Vector3<f64>,
        booth_from_camera: &Isometry3<f64>,
    ) -> Observation {
        let cov_camera = Matrix3::from_diagonal(&sigma_camera_m.map(|s| s * s));
        let cov_camera = self.lens.apply_cov(&position_camera_m, &cov_camera);
        let r = booth_from_camera.rotation.to_rotation_matrix();
        Observation {
            camera: camera.to_owned(),
            target: target.to_owned(),
            t_ns: self.time_ns(t_ns),
            position_m: booth_from_camera * self.lens.apply(&position_camera_m),
            cov_m2: r.matrix() * cov_camera * r.matrix().transpose(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{Translation3, UnitQuaternion};

    #[test]
    fn no_correction_is_the_plain_observation() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, -0.4, 1.2),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        );
        let (p, s) = (
            Point3::new(0.2, -0.1, 1.6),
            Vector3::new(0.001, 0.002, 0.004),
        );
        let plain = Observation::from_camera("cam1", "blue", 77, p, s, &pose);
        let same = CameraCorrection::NONE.observation("cam1", "blue", 77, p, s, &pose);
        assert_eq!(same.t_ns, plain.t_ns);
        assert!((same.position_m - plain.position_m).norm() < 1e-15);
        assert!((same.cov_m2 - plain.cov_m2).abs().max() < 1e-18);
    }

    #[test]
    fn latency_and_lens_are_taken_out_before_the_pose() {
        let lens = LensCorrection {
            a_x: 0.99,
            b_x: 0.004,
            a_y: 0.99,
            b_y: -0.003,
            depth_scale: 0.996,
            depth_offset_m: -0.002,
        };
        let c = CameraCorrection {
            latency_ns: 41_000_000,
            latency_sigma_ns: 300_000.0,
            lens,
        };
        let pose = Isometry3::translation(1.0, 2.0, 3.0);
        let p = Point3::new(0.3, 0.2, 2.0);
        let o = c.observation(
            "cam2",
            "blue",
            1_000_000_000,
            p,
            Vector3::repeat(0.001),
            &pose,
        );
        assert_eq!(o.t_ns, 959_000_000);
        assert!((o.position_m - pose * lens.apply(&p)).norm() < 1e-15);
        // Records from before temporal calibration hold no correction fields.
        let old: CameraCorrection = serde_json::from_str("{}").expect("defaults");
        assert!(old.is_none());
        let back: CameraCorrection =
            serde_json::from_str(&serde_json::to_string(&c).expect("json")).expect("parse");
        assert_eq!(back, c);
    }
}
