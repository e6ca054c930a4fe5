//! An interacting-multiple-model (IMM) filter of two constant-velocity models: a quiet one for a
//! marker held still or moving smoothly, and a manoeuvring one for corners and jerks.
//!
//! One constant-velocity model must choose between averaging noise (small process noise: a
//! still ball is measured to a fraction of a millimetre, but a corner is cut by centimetres) and
//! following manoeuvres (large process noise: corners are followed, but each unsynchronised
//! camera's noise is read as velocity). The IMM runs both and weighs them by how well each
//! predicted the latest observations (Blom and Bar-Shalom 1988), so it behaves like the quiet
//! model until the marker turns, and like the manoeuvring one while it does.

use crate::kalman::{ConstantVelocity, Update};
use crate::math::{Matrix3, Matrix6, Point3, Vector3, Vector6};

/// Tuning of the two models.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImmConfig {
    /// White-noise acceleration density of the quiet model, m²/s³.
    pub quiet_accel_psd: f64,
    /// White-noise acceleration density of the manoeuvring model, m²/s³.
    pub manoeuvre_accel_psd: f64,
    /// Rate at which the motion switches between the models, per second.
    pub switch_rate_hz: f64,
}

impl Default for ImmConfig {
    fn default() -> Self {
        Self {
            quiet_accel_psd: 0.05,
            manoeuvre_accel_psd: 40.0,
            switch_rate_hz: 2.0,
        }
    }
}

/// The two-model filter; the same interface as [`ConstantVelocity`].
#[derive(Clone, Debug)]
pub struct Imm {
    models: [ConstantVelocity; 2],
    /// Probability of each model.
    mu: [f64; 2],
    switch_rate_hz: f64,
}

impl Imm {
    /// Starts at a first observation, at rest with a wide velocity prior, both models equally
    /// likely.
    pub fn new(
        position: Point3<f64>,
        position_cov: Matrix3<f64>,
        t_ns: i64,
        config: &ImmConfig,
    ) -> Self {
        let model = |q| ConstantVelocity::new(position, position_cov, t_ns, q);
        Self {
            models: [
                model(config.quiet_accel_psd),
                model(config.manoeuvre_accel_psd),
            ],
            mu: [0.5, 0.5],
            switch_rate_hz: config.switch_rate_hz,
        }
    }

    /// Sets both models' velocity (keeping their wide prior covariance), e.g. on a restart.
    pub fn with_velocity(self, velocity: Vector3<f64>) -> Self {
        let [a, b] = self.models;
        Self {
            models: [a.with_velocity(velocity), b.with_velocity(velocity)],
            ..self
        }
    }

    /// Probability that the marker is manoeuvring.
    pub fn manoeuvre_probability(&self) -> f64 {
        self.mu[1]
    }

    pub fn t_ns(&self) -> i64 {
        self.models[0].t_ns()
    }

    /// The combined state (position, velocity) and covariance.
    pub fn combined(&self) -> (Vector6<f64>, Matrix6<f64>) {
        combine(&self.models, &self.mu)
    }

    pub fn position(&self) -> Point3<f64> {
        Point3::from(self.combined().0.fixed_rows::<3>(0).into_owned())
    }

    pub fn velocity(&self) -> Vector3<f64> {
        self.combined().0.fixed_rows::<3>(3).into_owned()
    }

    /// Position and its covariance predicted at `t_ns`, without changing the filter.
    pub fn predict_at(&self, t_ns: i64) -> (Point3<f64>, Matrix3<f64>) {
        let mut copy = self.clone();
        copy.predict(t_ns);
        let (x, p) = copy.combined();
        (
            Point3::from(x.fixed_rows::<3>(0).into_owned()),
            p.fixed_view::<3, 3>(0, 0).into_owned(),
        )
    }

    /// Mixes the models for the step to `t_ns` and predicts each to it.
    pub fn predict(&mut self, t_ns: i64) {
        let dt_s = ((t_ns - self.t_ns()) as f64 * 1e-9).abs();
        if dt_s > 0.0 {
            // Probability of switching during the step, from a constant switching rate.
            let p_switch = 0.5 * (1.0 - (-2.0 * self.switch_rate_hz * dt_s).exp());
            let pi = [[1.0 - p_switch, p_switch], [p_switch, 1.0 - p_switch]];
            let c = [
                pi[0][0] * self.mu[0] + pi[1][0] * self.mu[1],
                pi[0][1] * self.mu[0] + pi[1][1] * self.mu[1],
            ];
            let mixed: Vec<(Vector6<f64>, Matrix6<f64>)> = (0..2)
                .map(|j| {
                    let weights = [pi[0][j] * self.mu[0] / c[j], pi[1][j] * self.mu[1] / c[j]];
                    combine(&self.models, &weights)
                })
                .collect();
            for (model, (x, p)) in self.models.iter_mut().zip(mixed) {
                model.set_state(x, p);
            }
            self.mu = c;
        }
        for model in &mut self.models {
            model.predict(t_ns);
        }
    }

    /// Innovation of an observation against the combined prediction, for gating; the squared
    /// Mahalanobis distance is the smaller of the two models', so an observation that either
    /// model explains passes.
    pub fn gate(&self, z: &Point3<f64>, r: &Matrix3<f64>) -> Update {
        let gates = self.models.each_ref().map(|m| m.gate(z, r));
        let (x, _) = self.combined();
        Update {
            innovation_m: z.coords - x.fixed_rows::<3>(0),
            mahalanobis2: gates[0].mahalanobis2.min(gates[1].mahalanobis2),
        }
    }

    /// Folds an observation in (after [`Self::predict`] to its time) and re-weighs the models by
    /// their likelihoods.
    pub fn update(&mut self, z: &Point3<f64>, r: &Matrix3<f64>) {
        let mut likelihood = [0.0; 2];
        for (j, model) in self.models.iter_mut().enumerate() {
            let s = model.position_cov() + r;
            let gate = model.update(z, r);
            let det = s.determinant();
            likelihood[j] = if det > 0.0 && gate.mahalanobis2.is_finite() {
                (-0.5 * gate.mahalanobis2).exp() / det.sqrt()
            } else {
                0.0
            };
        }
        let total = self.mu[0] * likelihood[0] + self.mu[1] * likelihood[1];
        if total > 0.0 && total.is_finite() {
            self.mu = [
                self.mu[0] * likelihood[0] / total,
                self.mu[1] * likelihood[1] / total,
            ];
        }
        // Neither model may vanish, or it could never take over again.
        let floor = 1e-4;
        self.mu[0] = self.mu[0].clamp(floor, 1.0 - floor);
        self.mu[1] = 1.0 - self.mu[0];
    }
}

/// The weighted mixture of the models' states: mean and covariance (spread of means included).
fn combine(models: &[ConstantVelocity; 2], weights: &[f64; 2]) -> (Vector6<f64>, Matrix6<f64>) {
    let x = models[0].state() * weights[0] + models[1].state() * weights[1];
    let mut p = Matrix6::zeros();
    for (m, w) in models.iter().zip(weights) {
        let d = m.state() - x;
        p += (m.cov() + d * d.transpose()) * *w;
    }
    (x, p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    /// Runs a filter over noisy observations of `truth` from three cameras taking turns at
    /// irregular times; returns the RMS error of the position after warm-up.
    fn run(
        truth: impl Fn(f64) -> Point3<f64>,
        mut step: impl FnMut(i64, &Point3<f64>) -> Point3<f64>,
    ) -> f64 {
        let mut rng = StdRng::seed_from_u64(11);
        let noise = Normal::new(0.0, 0.001).expect("valid");
        let (mut err2, mut n) = (0.0, 0);
        for k in 1..900 {
            let t_ns = k * 11_111_111 + rng.random_range(0..2_000_000);
            let t_s = t_ns as f64 * 1e-9;
            let z = truth(t_s) + Vector3::from_fn(|_, _| noise.sample(&mut rng));
            let estimate = step(t_ns, &z);
            if k > 90 {
                err2 += (estimate - truth(t_s)).norm_squared();
                n += 1;
            }
        }
        (err2 / f64::from(n)).sqrt()
    }

    #[test]
    fn averages_a_still_marker_like_the_quiet_model() {
        let r = Matrix3::identity() * 1e-6;
        let still = |_: f64| Point3::new(0.1, 0.2, 1.5);
        let mut imm = Imm::new(still(0.0), r, 0, &ImmConfig::default());
        let imm_rmse = run(still, |t, z| {
            imm.predict(t);
            imm.update(z, &r);
            imm.position()
        });
        let mut fast = ConstantVelocity::new(still(0.0), r, 0, 40.0);
        let fast_rmse = run(still, |t, z| {
            fast.predict(t);
            fast.update(z, &r);
            fast.position()
        });
        assert!(
            imm.manoeuvre_probability() < 0.2,
            "{}",
            imm.manoeuvre_probability()
        );
        // Measured 0.65×: the mixing keeps a little of the manoeuvring model in every step.
        assert!(
            imm_rmse < 0.8 * fast_rmse,
            "imm {imm_rmse} vs fast {fast_rmse}"
        );
    }

    #[test]
    fn follows_a_sharp_turn_like_the_manoeuvring_model() {
        let r = Matrix3::identity() * 1e-6;
        // 1 m/s along x, then an instant turn to 1 m/s along y at t = 5 s.
        let turn = |t: f64| {
            if t < 5.0 {
                Point3::new(t, 0.0, 1.5)
            } else {
                Point3::new(5.0, t - 5.0, 1.5)
            }
        };
        let mut imm = Imm::new(turn(0.0), r, 0, &ImmConfig::default()).with_velocity(Vector3::x());
        let mut worst_imm: f64 = 0.0;
        run(turn, |t, z| {
            imm.predict(t);
            imm.update(z, &r);
            let e = (imm.position() - turn(t as f64 * 1e-9)).norm();
            worst_imm = worst_imm.max(e);
            imm.position()
        });
        let mut quiet = ConstantVelocity::new(turn(0.0), r, 0, 0.05).with_velocity(Vector3::x());
        let mut worst_quiet: f64 = 0.0;
        run(turn, |t, z| {
            quiet.predict(t);
            quiet.update(z, &r);
            let e = (quiet.position() - turn(t as f64 * 1e-9)).norm();
            worst_quiet = worst_quiet.max(e);
            quiet.position()
        });
        // Measured 0.30× (3.0 against 10.3 mm at the turn).
        assert!(
            worst_imm < 0.5 * worst_quiet,
            "imm {worst_imm} vs quiet {worst_quiet}"
        );
        assert!(worst_imm < 0.02, "worst {worst_imm}");
    }
}
