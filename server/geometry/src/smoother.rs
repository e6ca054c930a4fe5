//! Offline fusion with a Rauch–Tung–Striebel smoother: the same motion model as the live
//! filter, run forward over a whole recording and then backward, so every fused sample uses the
//! observations after it as well as before. This is what a stopped session is re-fused with.

use std::collections::BTreeMap;

use crate::fusion::{FusedSample, FusionConfig, Observation};
use crate::kalman::ConstantVelocity;
use crate::math::{Matrix6, Point3, Vector3, Vector6};

/// One step of the forward pass.
struct Step {
    t_ns: i64,
    /// Predicted state and covariance at this step (before its observations).
    x_pred: Vector6<f64>,
    p_pred: Matrix6<f64>,
    /// Filtered state and covariance (after them).
    x_filt: Vector6<f64>,
    p_filt: Matrix6<f64>,
    /// Transition from the previous step to this one.
    f: Matrix6<f64>,
    is_tick: bool,
    /// The track started over here after a long gap: nothing is smoothed across it.
    restart: bool,
    views: Vec<String>,
    residual_sum_m2: f64,
    residual_n: usize,
    last_update_ns: i64,
}

fn transition(dt_s: f64) -> Matrix6<f64> {
    let mut f = Matrix6::identity();
    for i in 0..3 {
        f[(i, i + 3)] = dt_s;
    }
    f
}

/// Fuses every observation (any order) into smoothed samples on the grid of `config.rate_hz`
/// between the first and last observation of each target.
pub fn smooth(observations: &[Observation], config: &FusionConfig) -> Vec<FusedSample> {
    let period_ns = (1e9 / config.rate_hz.max(1.0)).round() as i64;
    let mut by_target: BTreeMap<&str, Vec<&Observation>> = BTreeMap::new();
    for o in observations {
        by_target.entry(o.target.as_str()).or_default().push(o);
    }
    let mut out = Vec::new();
    for (target, mut obs) in by_target {
        obs.sort_by_key(|o| o.t_ns);
        let (Some(first), Some(last)) = (obs.first(), obs.last()) else {
            continue;
        };
        let mut filter =
            ConstantVelocity::new(first.position_m, first.cov_m2, first.t_ns, config.accel_psd);
        let mut steps: Vec<Step> = Vec::new();
        let mut tick = first.t_ns.div_euclid(period_ns) * period_ns + period_ns;
        let mut last_update_ns = first.t_ns;
        let mut pending = obs.iter().skip(1).peekable();
        let mut views: Vec<String> = vec![first.camera.clone()];
        let (mut rsum, mut rn) = (0.0, 0usize);
        let mut rejected_streak = 0usize;
        // Every observation goes into the forward pass, also those after the last grid time:
        // without them the last sample was the filter's extrapolation from before it (on a
        // still ball, up to a centimetre off along a velocity made of two cameras' honest
        // disagreement), where every other sample is smoothed by observations on both sides.
        loop {
            // Observations up to this tick (after the last tick: all the rest), in time order.
            while let Some(o) = pending.next_if(|o| o.t_ns <= tick) {
                let t0 = filter.t_ns();
                filter.predict(o.t_ns);
                let (x_pred, p_pred) = (filter.state(), filter.cov());
                let gate = filter.gate(&o.position_m, &o.cov_m2);
                let outlier = gate.mahalanobis2 > config.gate_chi2;
                if outlier {
                    rejected_streak += 1;
                }
                if outlier
                    && rejected_streak < crate::fusion::REJECT_STREAK
                    && o.t_ns - last_update_ns < config.max_predict_ns
                {
                    // An outlier: the step stays a pure prediction.
                    steps.push(Step {
                        t_ns: o.t_ns,
                        x_pred,
                        p_pred,
                        x_filt: x_pred,
                        p_filt: p_pred,
                        f: transition((o.t_ns - t0) as f64 * 1e-9),
                        is_tick: false,
                        restart: false,
                        views: Vec::new(),
                        residual_sum_m2: 0.0,
                        residual_n: 0,
                        last_update_ns,
                    });
                    continue;
                }
                let restart = o.t_ns - last_update_ns >= config.max_predict_ns || outlier;
                rejected_streak = 0;
                if restart {
                    // After a long gap, or a motion the model did not expect, the track starts
                    // over at this observation.
                    let velocity = filter.velocity();
                    filter =
                        ConstantVelocity::new(o.position_m, o.cov_m2, o.t_ns, config.accel_psd)
                            .with_velocity(velocity);
                } else {
                    filter.update(&o.position_m, &o.cov_m2);
                }
                let r = (o.position_m - filter.position()).norm();
                rsum += r * r;
                rn += 1;
                last_update_ns = o.t_ns;
                views.push(o.camera.clone());
                steps.push(Step {
                    t_ns: o.t_ns,
                    x_pred,
                    p_pred,
                    x_filt: filter.state(),
                    p_filt: filter.cov(),
                    f: transition((o.t_ns - t0) as f64 * 1e-9),
                    is_tick: false,
                    restart,
                    views: Vec::new(),
                    residual_sum_m2: 0.0,
                    residual_n: 0,
                    last_update_ns,
                });
            }
            if tick > last.t_ns {
                break;
            }
            let t0 = filter.t_ns();
            filter.predict(tick);
            views.sort();
            views.dedup();
            steps.push(Step {
                t_ns: tick,
                x_pred: filter.state(),
                p_pred: filter.cov(),
                x_filt: filter.state(),
                p_filt: filter.cov(),
                f: transition((tick - t0) as f64 * 1e-9),
                is_tick: true,
                restart: false,
                views: std::mem::take(&mut views),
                residual_sum_m2: std::mem::take(&mut rsum),
                residual_n: std::mem::take(&mut rn),
                last_update_ns,
            });
            tick += period_ns;
        }
        // Backward pass.
        let n = steps.len();
        if n == 0 {
            continue;
        }
        let mut x_s = steps[n - 1].x_filt;
        let mut p_s = steps[n - 1].p_filt;
        let mut smoothed = vec![(x_s, p_s); n];
        for k in (0..n - 1).rev() {
            let next = &steps[k + 1];
            let cur = &steps[k];
            if next.restart {
                x_s = cur.x_filt;
                p_s = cur.p_filt;
            } else if let Some(p_pred_inv) = next.p_pred.try_inverse() {
                let c = cur.p_filt * next.f.transpose() * p_pred_inv;
                x_s = cur.x_filt + c * (x_s - next.x_pred);
                p_s = cur.p_filt + c * (p_s - next.p_pred) * c.transpose();
            } else {
                x_s = cur.x_filt;
                p_s = cur.p_filt;
            }
            smoothed[k] = (x_s, p_s);
        }
        for (step, (x, _)) in steps.iter().zip(&smoothed) {
            if !step.is_tick || step.t_ns - step.last_update_ns > config.max_predict_ns {
                continue;
            }
            out.push(FusedSample {
                t_ns: step.t_ns,
                target: target.to_owned(),
                position_m: Point3::new(x[0], x[1], x[2]),
                velocity_mps: Vector3::new(x[3], x[4], x[5]),
                orientation: None,
                predicted: step.views.is_empty(),
                residual_m: if step.residual_n > 0 {
                    (step.residual_sum_m2 / step.residual_n as f64).sqrt()
                } else {
                    0.0
                },
                views: step.views.clone(),
            });
        }
    }
    out.sort_by(|a, b| a.t_ns.cmp(&b.t_ns).then_with(|| a.target.cmp(&b.target)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::Fuser;
    use crate::math::Matrix3;
    use rand::{Rng, SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    /// A circle at 1 m/s seen by two unsynchronised noisy cameras.
    fn scene() -> (Vec<Observation>, impl Fn(i64) -> Point3<f64>) {
        let truth = |t_ns: i64| {
            let w = 1.0 / 0.3;
            let t = t_ns as f64 * 1e-9;
            Point3::new(0.3 * (w * t).cos(), 0.3 * (w * t).sin(), 1.0)
        };
        let mut rng = StdRng::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.0015).expect("valid");
        let mut obs = Vec::new();
        for cam in 0..2i64 {
            for k in 0..150i64 {
                let t_ns = k * 33_333_333 + cam * 16_000_000 + rng.random_range(0..1_000_000);
                let p = truth(t_ns) + Vector3::from_fn(|_, _| noise.sample(&mut rng));
                obs.push(Observation {
                    camera: format!("c{cam}"),
                    target: "m".into(),
                    t_ns,
                    position_m: p,
                    cov_m2: Matrix3::identity() * 0.0015f64.powi(2),
                });
            }
        }
        (obs, truth)
    }

    fn rmse(samples: &[FusedSample], truth: &impl Fn(i64) -> Point3<f64>) -> f64 {
        let inner: Vec<f64> = samples
            .iter()
            .filter(|s| s.t_ns > 500_000_000 && s.t_ns < 4_500_000_000)
            .map(|s| (s.position_m - truth(s.t_ns)).norm_squared())
            .collect();
        (inner.iter().sum::<f64>() / inner.len() as f64).sqrt()
    }

    #[test]
    fn the_last_sample_of_a_still_ball_is_smoothed_not_extrapolated() {
        // Short recordings of a still ball by two cameras that disagree by 3 mm (as honest
        // cameras do by a millimetre or two), with noise; each ends at another phase of the
        // grid. The last grid time must use the observations after it too.
        let p = Point3::new(0.3, -0.2, 1.2);
        let cov = Matrix3::identity() * 0.0015f64.powi(2);
        let noise = Normal::new(0.0, 0.0015).expect("valid");
        let (mut worst_last, mut worst_other): (f64, f64) = (0.0, 0.0);
        for run in 0..40i64 {
            let mut rng = StdRng::seed_from_u64(run as u64);
            let mut obs = Vec::new();
            for cam in 0..2i64 {
                for k in 0..18i64 {
                    let t_ns = 1_000_000_000 + k * 33_333_333 + cam * 16_000_000 + run * 777_000;
                    let offset = Vector3::new(0.0015 * (2 * cam - 1) as f64, 0.0, 0.0);
                    obs.push(Observation {
                        camera: format!("c{cam}"),
                        target: "m".into(),
                        t_ns: t_ns + rng.random_range(0..1_000_000),
                        position_m: p + offset + Vector3::from_fn(|_, _| noise.sample(&mut rng)),
                        cov_m2: cov,
                    });
                }
            }
            let out = smooth(&obs, &FusionConfig::default());
            let last = out.last().expect("samples");
            worst_last = worst_last.max((last.position_m - p).norm());
            for s in &out[..out.len() - 1] {
                worst_other = worst_other.max((s.position_m - p).norm());
            }
        }
        println!(
            "worst last sample {:.2} mm, worst other sample {:.2} mm",
            worst_last * 1e3,
            worst_other * 1e3
        );
        // Before the last grid time was smoothed, the worst last sample was 10.3 mm here.
        assert!(worst_last < 0.005, "worst last sample {worst_last} m");
        assert!(
            worst_last < 1.5 * worst_other,
            "{worst_last} vs {worst_other}"
        );
    }

    #[test]
    fn smoother_beats_the_live_filter() {
        let (obs, truth) = scene();
        let config = FusionConfig::default();
        let smoothed = smooth(&obs, &config);
        let mut live = Fuser::new(config.clone());
        let mut sorted = obs.clone();
        sorted.sort_by_key(|o| o.t_ns);
        let mut live_out = Vec::new();
        for o in sorted {
            let (cam, t) = (o.camera.clone(), o.t_ns);
            live.push(o);
            live.watermark(&cam, t, t);
            live_out.extend(live.advance(t));
        }
        let (a, b) = (rmse(&smoothed, &truth), rmse(&live_out, &truth));
        println!("smoothed {:.2} mm, live {:.2} mm", a * 1e3, b * 1e3);
        // The live fuser interpolates towards queued observations, so the smoother's edge is
        // small here (2.0 against 2.3 mm), but it must keep it.
        assert!(a < b, "smoothed {a} live {b}");
        // A single observation's 3-D error is 1.5 mm·√3 = 2.6 mm.
        assert!(a < 0.0024, "smoothed rmse {a}");
        // Grid times match the live fuser's.
        assert!(smoothed.iter().all(|s| s.t_ns % 33_333_333 == 0));
    }
}
