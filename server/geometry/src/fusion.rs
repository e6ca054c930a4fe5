//! Multi-camera fusion of marker observations into one filtered path per target.
//!
//! Pure and deterministic: the aggregator feeds it live, `eval` and re-fusing feed it recorded
//! observations. Observations are in the booth frame and aggregator time; fused samples come out
//! on a fixed time grid once every active camera has reported past a grid time (or a maximum
//! wait has passed), so unsynchronised cameras combine without reordering artefacts.

use std::collections::{BTreeMap, HashMap};

use crate::imm::{Imm, ImmConfig};
use crate::math::{Isometry3, Matrix3, Point3, UnitQuaternion, Vector3};

/// Tuning of the fuser.
#[derive(Clone, Debug)]
pub struct FusionConfig {
    /// Output rate of fused samples per target, Hz.
    pub rate_hz: f64,
    /// Longest wait for a camera before a grid time is emitted without it, ns.
    pub max_wait_ns: i64,
    /// A camera that has not reported for this long no longer holds output back, ns.
    pub camera_timeout_ns: i64,
    /// Observations whose squared Mahalanobis distance exceeds this are rejected as outliers.
    pub gate_chi2: f64,
    /// How long a track is carried on by prediction alone before it becomes a gap, ns.
    pub max_predict_ns: i64,
    /// White-noise acceleration density of the smoother's motion model, m²/s³.
    pub accel_psd: f64,
    /// The live filter's two motion models (quiet and manoeuvring).
    pub imm: ImmConfig,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            max_wait_ns: 200_000_000,
            camera_timeout_ns: 500_000_000,
            // χ²(3) at 99.9 % is 16.3.
            gate_chi2: 16.3,
            max_predict_ns: 300_000_000,
            accel_psd: 10.0,
            imm: ImmConfig::default(),
        }
    }
}

/// One camera's measurement of one target, already in the booth frame and aggregator time.
#[derive(Clone, Debug)]
pub struct Observation {
    pub camera: String,
    pub target: String,
    pub t_ns: i64,
    pub position_m: Point3<f64>,
    pub cov_m2: Matrix3<f64>,
}

impl Observation {
    /// An observation from a measurement in the camera frame: position and per-axis standard
    /// deviations there, carried into the booth frame (the covariance rotated with it).
    pub fn from_camera(
        camera: &str,
        target: &str,
        t_ns: i64,
        position_camera_m: Point3<f64>,
        sigma_camera_m: Vector3<f64>,
        booth_from_camera: &Isometry3<f64>,
    ) -> Self {
        let r = booth_from_camera.rotation.to_rotation_matrix();
        let cov_camera = Matrix3::from_diagonal(&sigma_camera_m.map(|s| s * s));
        Self {
            camera: camera.to_owned(),
            target: target.to_owned(),
            t_ns,
            position_m: booth_from_camera * position_camera_m,
            cov_m2: r.matrix() * cov_camera * r.matrix().transpose(),
        }
    }
}

/// A fused sample of one target at one grid time.
#[derive(Clone, Debug, PartialEq)]
pub struct FusedSample {
    pub t_ns: i64,
    pub target: String,
    pub position_m: Point3<f64>,
    pub velocity_mps: Vector3<f64>,
    pub orientation: Option<UnitQuaternion<f64>>,
    /// Cameras whose observations were folded in since the previous grid time.
    pub views: Vec<String>,
    /// RMS distance of those observations from the fused position at their times, metres.
    pub residual_m: f64,
    /// True when no camera saw the target since the previous grid time.
    pub predicted: bool,
}

impl FusedSample {
    pub fn speed_mps(&self) -> f64 {
        self.velocity_mps.norm()
    }
}

#[derive(Debug)]
struct Track {
    filter: Imm,
    last_update_ns: i64,
    views: Vec<String>,
    residual_sum_m2: f64,
    residual_n: usize,
    /// Observations rejected in a row since the last accepted one.
    rejected_streak: usize,
    /// Observations accepted since the track started; it is emitted from
    /// [`CONFIRM_OBSERVATIONS`] on.
    accepted: usize,
}

/// A new track is emitted once it has this many observations: before that its velocity is
/// mostly noise (two cameras' different errors read as motion), and predicting to the grid time
/// with it would throw the first samples centimetres off.
pub const CONFIRM_OBSERVATIONS: usize = 3;

/// After this many rejections in a row the target has moved in a way the motion model did not
/// expect (a sharp corner, a jerk): the track restarts at the newest observation instead of
/// coasting away from every camera.
pub const REJECT_STREAK: usize = 3;

/// Counters of what the fuser did with its input.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FusionStats {
    pub observations: u64,
    pub rejected_outliers: u64,
    pub late: u64,
    /// Tracks restarted after [`REJECT_STREAK`] rejections in a row.
    pub restarts: u64,
}

/// The fuser: push observations and camera watermarks, then [`Fuser::advance`].
#[derive(Debug)]
pub struct Fuser {
    config: FusionConfig,
    period_ns: i64,
    /// Next grid time to emit.
    next_tick_ns: Option<i64>,
    pending: BTreeMap<(i64, u64), Observation>,
    pending_counter: u64,
    /// Latest capture time reported by each camera, and the local time it was reported.
    watermarks: HashMap<String, (i64, i64)>,
    tracks: BTreeMap<String, Track>,
    stats: FusionStats,
}

impl Fuser {
    pub fn new(config: FusionConfig) -> Self {
        let period_ns = (1e9 / config.rate_hz.max(1.0)).round() as i64;
        Self {
            config,
            period_ns,
            next_tick_ns: None,
            pending: BTreeMap::new(),
            pending_counter: 0,
            watermarks: HashMap::new(),
            tracks: BTreeMap::new(),
            stats: FusionStats::default(),
        }
    }

    pub fn stats(&self) -> &FusionStats {
        &self.stats
    }

    /// The grid time that will be emitted next, if the fuser has started.
    pub fn next_tick_ns(&self) -> Option<i64> {
        self.next_tick_ns
    }

    /// Notes that `camera` has delivered everything captured up to `t_ns` (every frame, even one
    /// without markers); `now_ns` is the caller's clock, used to time cameras out.
    pub fn watermark(&mut self, camera: &str, t_ns: i64, now_ns: i64) {
        let entry = self
            .watermarks
            .entry(camera.to_owned())
            .or_insert((t_ns, now_ns));
        entry.0 = entry.0.max(t_ns);
        entry.1 = now_ns;
        if self.next_tick_ns.is_none() {
            self.next_tick_ns = Some(t_ns.div_euclid(self.period_ns) * self.period_ns);
        }
    }

    /// Queues an observation; one older than the last emitted grid time is counted late and
    /// dropped from fusion (it is still stored raw by the caller, for re-fusing).
    pub fn push(&mut self, obs: Observation) {
        self.stats.observations += 1;
        if self
            .next_tick_ns
            .is_some_and(|next| obs.t_ns <= next - self.period_ns)
        {
            self.stats.late += 1;
            return;
        }
        self.pending_counter += 1;
        self.pending.insert((obs.t_ns, self.pending_counter), obs);
    }

    /// Emits every grid time that is ready at `now_ns` (caller's clock, same as the watermarks).
    pub fn advance(&mut self, now_ns: i64) -> Vec<FusedSample> {
        let mut out = Vec::new();
        while let Some(tick) = self.next_tick_ns {
            let active_min = self
                .watermarks
                .values()
                .filter(|(_, seen)| now_ns - seen <= self.config.camera_timeout_ns)
                .map(|(t, _)| *t)
                .min();
            let all_past = active_min.is_some_and(|t| t >= tick);
            let waited_out = now_ns - tick > self.config.max_wait_ns;
            if !(all_past || waited_out) {
                break;
            }
            self.emit(tick, &mut out);
            self.next_tick_ns = Some(tick + self.period_ns);
        }
        out
    }

    /// Emits everything up to `until_ns` regardless of watermarks (end of a recording or file).
    pub fn flush(&mut self, until_ns: i64) -> Vec<FusedSample> {
        let mut out = Vec::new();
        while let Some(tick) = self.next_tick_ns {
            if tick > until_ns {
                break;
            }
            self.emit(tick, &mut out);
            self.next_tick_ns = Some(tick + self.period_ns);
        }
        out
    }

    fn emit(&mut self, tick: i64, out: &mut Vec<FusedSample>) {
        // Fold in every observation up to the grid time, in time order.
        while let Some(entry) = self.pending.first_entry() {
            if entry.key().0 > tick {
                break;
            }
            let obs = entry.remove();
            self.fold(obs);
        }
        let config = &self.config;
        self.tracks
            .retain(|_, t| tick - t.last_update_ns <= config.max_predict_ns);
        for (target, track) in &mut self.tracks {
            if track.last_update_ns > tick || track.accepted < CONFIRM_OBSERVATIONS {
                continue;
            }
            let (position_m, velocity_mps) = estimate_at(
                &track.filter,
                tick,
                self.period_ns,
                config,
                &self.pending,
                target,
            );
            let predicted = track.views.is_empty();
            let residual_m = if track.residual_n > 0 {
                (track.residual_sum_m2 / track.residual_n as f64).sqrt()
            } else {
                0.0
            };
            let mut views = std::mem::take(&mut track.views);
            views.sort();
            views.dedup();
            track.residual_sum_m2 = 0.0;
            track.residual_n = 0;
            out.push(FusedSample {
                t_ns: tick,
                target: target.clone(),
                position_m,
                velocity_mps,
                orientation: None,
                views,
                residual_m,
                predicted,
            });
        }
    }

    fn fold(&mut self, obs: Observation) {
        let config = &self.config;
        match self.tracks.get_mut(&obs.target) {
            Some(track) => {
                track.filter.predict(obs.t_ns);
                let gate = track.filter.gate(&obs.position_m, &obs.cov_m2);
                if gate.mahalanobis2 > config.gate_chi2 {
                    self.stats.rejected_outliers += 1;
                    track.rejected_streak += 1;
                    if track.rejected_streak < REJECT_STREAK {
                        return;
                    }
                    self.stats.restarts += 1;
                    let velocity = track.filter.velocity();
                    track.filter = Imm::new(obs.position_m, obs.cov_m2, obs.t_ns, &config.imm)
                        .with_velocity(velocity);
                } else {
                    track.filter.update(&obs.position_m, &obs.cov_m2);
                }
                track.rejected_streak = 0;
                track.accepted += 1;
                let r = (obs.position_m - track.filter.position()).norm();
                track.residual_sum_m2 += r * r;
                track.residual_n += 1;
                track.last_update_ns = obs.t_ns;
                track.views.push(obs.camera);
            }
            None => {
                let filter = Imm::new(obs.position_m, obs.cov_m2, obs.t_ns, &config.imm);
                self.tracks.insert(
                    obs.target,
                    Track {
                        filter,
                        last_update_ns: obs.t_ns,
                        views: vec![obs.camera],
                        residual_sum_m2: 0.0,
                        residual_n: 1,
                        rejected_streak: 0,
                        accepted: 1,
                    },
                );
            }
        }
    }
}

/// The track's position and velocity at grid time `tick`.
///
/// A grid time is emitted once every camera has reported past it, so observations a little
/// after it are often already queued. Then the estimate is interpolated between the filter at
/// its last observation before the grid time and the filter advanced (on a copy) to the first
/// accepted observation after it, instead of extrapolated: three cameras at 30 fps can leave
/// 25 ms between the last observation and the grid time, and extrapolating across a corner at
/// 1 m/s would overshoot it by centimetres. Without a later observation it is the prediction.
fn estimate_at(
    filter: &Imm,
    tick: i64,
    period_ns: i64,
    config: &FusionConfig,
    pending: &BTreeMap<(i64, u64), Observation>,
    target: &str,
) -> (Point3<f64>, Vector3<f64>) {
    let (predicted_m, _) = filter.predict_at(tick);
    let t_before = filter.t_ns();
    let later = pending
        .range((tick + 1, 0)..)
        .take_while(|((t, _), _)| *t <= tick + period_ns)
        .map(|(_, o)| o)
        .filter(|o| o.target == target);
    let mut ahead = filter.clone();
    for obs in later {
        ahead.predict(obs.t_ns);
        if ahead.gate(&obs.position_m, &obs.cov_m2).mahalanobis2 > config.gate_chi2 {
            continue;
        }
        ahead.update(&obs.position_m, &obs.cov_m2);
        let span = (obs.t_ns - t_before) as f64;
        if span <= 0.0 {
            break;
        }
        let w = (tick - t_before) as f64 / span;
        let position_m = filter.position() + (ahead.position() - filter.position()) * w;
        let velocity_mps = filter.velocity() + (ahead.velocity() - filter.velocity()) * w;
        return (position_m, velocity_mps);
    }
    (predicted_m, filter.velocity())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(camera: &str, t_ns: i64, x: f64) -> Observation {
        Observation {
            camera: camera.into(),
            target: "blue".into(),
            t_ns,
            position_m: Point3::new(x, 0.0, 1.0),
            cov_m2: Matrix3::identity() * 1e-6,
        }
    }

    #[test]
    fn waits_for_every_active_camera() {
        let mut f = Fuser::new(FusionConfig::default());
        let period = 33_333_333;
        f.watermark("a", 0, 0);
        f.watermark("b", 0, 0);
        // Two observations from a, then one from b: the track is confirmed by the third.
        f.push(obs("a", 1_000_000, 0.0));
        f.push(obs("a", 2_000_000, 0.0));
        f.watermark("a", 40_000_000, 40_000_000);
        // Camera b has not passed the next grid time yet: only t = 0 may be emitted.
        let out = f.advance(40_000_000);
        assert!(out.iter().all(|s| s.t_ns <= 0), "{out:?}");
        f.push(obs("b", 30_000_000, 0.0));
        f.watermark("b", 40_000_000, 41_000_000);
        let out = f.advance(41_000_000);
        let s = out
            .iter()
            .find(|s| s.t_ns == period)
            .expect("grid time emitted");
        assert_eq!(s.views, vec!["a".to_string(), "b".to_string()]);
        assert!(!s.predicted);
    }

    #[test]
    fn predicts_through_short_gaps_then_stops() {
        let mut f = Fuser::new(FusionConfig::default());
        let mut out = Vec::new();
        for k in 0..10i64 {
            let t = k * 33_333_333;
            f.push(obs("a", t, 0.1 * k as f64 / 30.0));
            f.watermark("a", t, t);
            out.extend(f.advance(t));
        }
        // The camera keeps reporting frames, but without the marker, for one second.
        for k in 10..40i64 {
            let t = k * 33_333_333;
            f.watermark("a", t, t);
            out.extend(f.advance(t));
        }
        let predicted = out.iter().filter(|s| s.predicted).count();
        assert!((7..=10).contains(&predicted), "predicted {predicted}");
        let last = out.last().expect("samples");
        assert!(last.t_ns < 20 * 33_333_333, "track ended after max_predict");
    }

    #[test]
    fn rejects_outliers() {
        let mut f = Fuser::new(FusionConfig::default());
        for k in 0..30i64 {
            let t = k * 10_000_000;
            f.push(obs("a", t, 0.0));
            f.watermark("a", t, t);
        }
        f.push(obs("b", 305_000_000, 0.5));
        f.watermark("a", 400_000_000, 400_000_000);
        f.watermark("b", 400_000_000, 400_000_000);
        let out = f.advance(400_000_000);
        assert_eq!(f.stats().rejected_outliers, 1);
        assert!(out.iter().all(|s| s.position_m.x.abs() < 0.01));
    }
}
