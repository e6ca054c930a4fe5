//! A constant-velocity Kalman filter for one 3-D point, in continuous time.
//!
//! Observations from unsynchronised cameras arrive at arbitrary times; the filter predicts to
//! each observation's time and updates with its full covariance (already rotated into the booth
//! frame), so views from different cameras and instants combine correctly.

use crate::math::{Matrix3, Matrix6, Point3, Vector3, Vector6};

/// State: position and velocity in one frame; covariance of both.
#[derive(Clone, Debug)]
pub struct ConstantVelocity {
    state: Vector6<f64>,
    cov: Matrix6<f64>,
    t_ns: i64,
    /// Spectral density of the white-noise acceleration, m²/s³.
    accel_psd: f64,
}

/// The result of folding one observation in.
#[derive(Clone, Copy, Debug)]
pub struct Update {
    /// Observation minus prediction, metres.
    pub innovation_m: Vector3<f64>,
    /// Squared Mahalanobis distance of the innovation (χ² with 3 degrees of freedom).
    pub mahalanobis2: f64,
}

impl ConstantVelocity {
    /// Starts a track at a first observation, at rest with a wide velocity prior.
    pub fn new(
        position: Point3<f64>,
        position_cov: Matrix3<f64>,
        t_ns: i64,
        accel_psd: f64,
    ) -> Self {
        let mut cov = Matrix6::zeros();
        cov.fixed_view_mut::<3, 3>(0, 0).copy_from(&position_cov);
        // A painter's hand moves at up to about 2 m/s.
        cov.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * 1.0));
        let mut state = Vector6::zeros();
        state.fixed_rows_mut::<3>(0).copy_from(&position.coords);
        Self {
            state,
            cov,
            t_ns,
            accel_psd,
        }
    }

    /// Sets the velocity estimate (keeping its wide prior covariance), e.g. on a track restart.
    pub fn with_velocity(mut self, velocity: Vector3<f64>) -> Self {
        self.state.fixed_rows_mut::<3>(3).copy_from(&velocity);
        self
    }

    /// The state vector (position, velocity).
    pub fn state(&self) -> Vector6<f64> {
        self.state
    }

    /// The state covariance.
    pub fn cov(&self) -> Matrix6<f64> {
        self.cov
    }

    /// Replaces state and covariance (at the filter's current time): the mixing step of an
    /// interacting-multiple-model filter.
    pub(crate) fn set_state(&mut self, state: Vector6<f64>, cov: Matrix6<f64>) {
        self.state = state;
        self.cov = cov;
    }

    /// Time of the state, ns.
    pub fn t_ns(&self) -> i64 {
        self.t_ns
    }

    pub fn position(&self) -> Point3<f64> {
        Point3::from(self.state.fixed_rows::<3>(0).into_owned())
    }

    pub fn velocity(&self) -> Vector3<f64> {
        self.state.fixed_rows::<3>(3).into_owned()
    }

    pub fn position_cov(&self) -> Matrix3<f64> {
        self.cov.fixed_view::<3, 3>(0, 0).into_owned()
    }

    fn transition(dt_s: f64, accel_psd: f64) -> (Matrix6<f64>, Matrix6<f64>) {
        let mut f = Matrix6::identity();
        let mut q = Matrix6::zeros();
        let (dt2, dt3) = (dt_s * dt_s, dt_s * dt_s * dt_s);
        for i in 0..3 {
            f[(i, i + 3)] = dt_s;
            q[(i, i)] = accel_psd * dt3 / 3.0;
            q[(i, i + 3)] = accel_psd * dt2 / 2.0;
            q[(i + 3, i)] = accel_psd * dt2 / 2.0;
            q[(i + 3, i + 3)] = accel_psd * dt_s;
        }
        (f, q)
    }

    /// Position and its covariance predicted at `t_ns`, without changing the filter.
    pub fn predict_at(&self, t_ns: i64) -> (Point3<f64>, Matrix3<f64>) {
        let mut copy = self.clone();
        copy.predict(t_ns);
        (copy.position(), copy.position_cov())
    }

    /// Moves the state to `t_ns` (backwards steps are allowed for slightly late observations).
    pub fn predict(&mut self, t_ns: i64) {
        let dt_s = (t_ns - self.t_ns) as f64 * 1e-9;
        if dt_s == 0.0 {
            return;
        }
        let (f, q) = Self::transition(dt_s.abs(), self.accel_psd);
        let f = if dt_s < 0.0 {
            Self::transition(dt_s, 0.0).0
        } else {
            f
        };
        self.state = f * self.state;
        self.cov = f * self.cov * f.transpose() + q;
        self.t_ns = t_ns;
    }

    /// Innovation of an observation against the current prediction, without updating.
    pub fn gate(&self, z: &Point3<f64>, r: &Matrix3<f64>) -> Update {
        let innovation_m = z.coords - self.state.fixed_rows::<3>(0);
        let s = self.position_cov() + r;
        let mahalanobis2 = s
            .try_inverse()
            .map(|s_inv| (innovation_m.transpose() * s_inv * innovation_m)[(0, 0)])
            .unwrap_or(f64::INFINITY);
        Update {
            innovation_m,
            mahalanobis2,
        }
    }

    /// Folds a position observation with covariance `r` in (after [`Self::predict`] to its time).
    pub fn update(&mut self, z: &Point3<f64>, r: &Matrix3<f64>) -> Update {
        let gate = self.gate(z, r);
        let p = self.cov;
        let s = p.fixed_view::<3, 3>(0, 0) + r;
        let Some(s_inv) = s.try_inverse() else {
            return gate;
        };
        // K = P Hᵀ S⁻¹ with H = [I 0].
        let k = p.fixed_view::<6, 3>(0, 0) * s_inv;
        self.state += k * gate.innovation_m;
        let mut i_kh = Matrix6::identity();
        i_kh.fixed_view_mut::<6, 3>(0, 0)
            .copy_from(&(Matrix6::identity().fixed_view::<6, 3>(0, 0) - k));
        // Joseph form keeps the covariance symmetric and positive definite.
        let mut kr = Matrix6::zeros();
        kr.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&(k * r * k.transpose()));
        self.cov = i_kh * p * i_kh.transpose() + kr;
        gate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    #[test]
    fn tracks_constant_velocity_through_noise() {
        let mut rng = StdRng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.002).expect("valid");
        let v = Vector3::new(0.5, -0.25, 0.1);
        let truth = |t_s: f64| Point3::new(0.0, 0.0, 1.0) + v * t_s;
        let r = Matrix3::identity() * 0.002f64.powi(2);
        let mut kf = ConstantVelocity::new(truth(0.0), r, 0, 0.01);
        let mut err2 = 0.0;
        let mut n = 0;
        for k in 1..300 {
            // Irregular observation times, as from unsynchronised cameras.
            let t_ns = k * 11_000_000 + rng.random_range(0..3_000_000);
            let t_s = t_ns as f64 * 1e-9;
            let z = truth(t_s) + Vector3::from_fn(|_, _| noise.sample(&mut rng));
            kf.predict(t_ns);
            kf.update(&z, &r);
            if k > 50 {
                err2 += (kf.position() - truth(t_s)).norm_squared();
                n += 1;
            }
        }
        let rmse = (err2 / n as f64).sqrt();
        // Filtering must beat a single observation's 3-D error of 2 mm·√3 by far.
        assert!(rmse < 0.002, "rmse {rmse}");
        assert!(
            (kf.velocity() - v).norm() < 0.05,
            "velocity {}",
            kf.velocity()
        );
    }

    #[test]
    fn gate_flags_outliers() {
        let r = Matrix3::identity() * 1e-6;
        let kf = ConstantVelocity::new(Point3::origin(), r, 0, 1.0);
        assert!(kf.gate(&Point3::new(0.001, 0.0, 0.0), &r).mahalanobis2 < 9.0);
        assert!(kf.gate(&Point3::new(0.1, 0.0, 0.0), &r).mahalanobis2 > 100.0);
    }
}
