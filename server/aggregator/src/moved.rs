//! Moved-camera detection: a camera whose booth-frame observations stop agreeing with the other
//! cameras' for a few seconds is flagged as moved (bumped, turned), so the user recalibrates.
//!
//! Pure: observations and evaluation times come in as arguments; no clocks, no IO.
//!
//! A camera's residual at a time is the distance from its observation (interpolated to that
//! time) to the nearest other camera's observation of the same target. The nearest, not the
//! fused position or the others' mean: with three cameras one moved camera pulls a mean (and a
//! fuser that does not gate it) a third of its error towards itself, and the two good cameras
//! would look half as wrong as the moved one; the nearest other camera of a good camera is the
//! other good one. With two cameras both disagree and both are flagged (which of them moved
//! cannot be told).

use std::collections::{BTreeMap, VecDeque};

use boothcap_geometry::math::Point3;

/// How the detector decides.
#[derive(Clone, Debug)]
pub struct MovedOptions {
    /// A camera whose median residual is over this is disagreeing, metres.
    pub threshold_m: f64,
    /// How long it must disagree (or, once moved, agree within half the threshold) before the
    /// flag changes, ns.
    pub hold_ns: i64,
    /// The window of the median residual, ns.
    pub window_ns: i64,
    /// Fewest residuals in the window for a decision.
    pub min_samples: usize,
    /// Largest gap between two observations of a camera that is interpolated across, ns.
    pub max_gap_ns: i64,
}

impl Default for MovedOptions {
    fn default() -> Self {
        Self {
            threshold_m: 0.02,
            hold_ns: 3_000_000_000,
            window_ns: 1_000_000_000,
            min_samples: 10,
            max_gap_ns: 70_000_000,
        }
    }
}

#[derive(Debug, Default)]
struct CameraState {
    /// Recent observations per target: (t_ns, booth-frame position).
    tracks: BTreeMap<String, VecDeque<(i64, Point3<f64>)>>,
    residuals: VecDeque<(i64, f64)>,
    /// Since when the median has been on the other side of the flag's threshold.
    changing_since: Option<i64>,
    moved: bool,
}

impl CameraState {
    /// The position at `t_ns` of `target`, interpolated between the observations around it.
    fn at(&self, target: &str, t_ns: i64, max_gap_ns: i64) -> Option<Point3<f64>> {
        let track = self.tracks.get(target)?;
        let i = track.partition_point(|(t, _)| *t <= t_ns);
        if i == 0 {
            return None;
        }
        let (ta, pa) = track[i - 1];
        if ta == t_ns {
            return Some(pa);
        }
        let (tb, pb) = *track.get(i)?;
        if tb - ta > max_gap_ns {
            return None;
        }
        let f = (t_ns - ta) as f64 / (tb - ta) as f64;
        Some(pa + (pb - pa) * f)
    }

    fn median(&self) -> Option<f64> {
        let mut v: Vec<f64> = self.residuals.iter().map(|r| r.1).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    }
}

/// Per-camera agreement with the other cameras and the moved flags.
#[derive(Debug, Default)]
pub struct MovedDetector {
    options: MovedOptions,
    cameras: BTreeMap<String, CameraState>,
}

impl MovedDetector {
    pub fn new(options: MovedOptions) -> Self {
        Self {
            options,
            cameras: BTreeMap::new(),
        }
    }

    /// Notes one booth-frame observation (observations of a camera arrive in time order; one
    /// out of order is dropped).
    pub fn observation(&mut self, camera: &str, target: &str, t_ns: i64, booth_m: Point3<f64>) {
        let keep_ns = self.options.window_ns + self.options.max_gap_ns;
        let state = self.cameras.entry(camera.to_owned()).or_default();
        let track = state.tracks.entry(target.to_owned()).or_default();
        if track.back().is_some_and(|(t, _)| *t >= t_ns) {
            return;
        }
        track.push_back((t_ns, booth_m));
        while track.front().is_some_and(|(t, _)| t_ns - t > keep_ns) {
            track.pop_front();
        }
    }

    /// Compares every camera with the others at `t_ns` for `target` (call it at each fused
    /// time step, once the observations around it are in) and updates the flags.
    pub fn evaluate(&mut self, target: &str, t_ns: i64) {
        let o = self.options.clone();
        let positions: Vec<(String, Point3<f64>)> = self
            .cameras
            .iter()
            .filter_map(|(name, c)| Some((name.clone(), c.at(target, t_ns, o.max_gap_ns)?)))
            .collect();
        if positions.len() < 2 {
            return;
        }
        for (name, p) in &positions {
            let nearest = positions
                .iter()
                .filter(|(other, _)| other != name)
                .map(|(_, q)| (p - q).norm())
                .fold(f64::INFINITY, f64::min);
            let Some(state) = self.cameras.get_mut(name) else {
                continue;
            };
            if state.residuals.back().is_some_and(|(t, _)| *t >= t_ns) {
                continue;
            }
            state.residuals.push_back((t_ns, nearest));
            while state
                .residuals
                .front()
                .is_some_and(|(t, _)| t_ns - t > o.window_ns)
            {
                state.residuals.pop_front();
            }
            if state.residuals.len() < o.min_samples {
                continue;
            }
            let Some(median) = state.median() else {
                continue;
            };
            // Disagreeing sets the flag; agreeing within half the threshold clears it: the gap
            // keeps a camera near the threshold from flickering.
            let changing = if state.moved {
                median < o.threshold_m * 0.5
            } else {
                median > o.threshold_m
            };
            if !changing {
                state.changing_since = None;
                continue;
            }
            let since = *state.changing_since.get_or_insert(t_ns);
            if t_ns - since >= o.hold_ns {
                state.moved = !state.moved;
                state.changing_since = None;
            }
        }
    }

    /// Whether `camera` is flagged as moved.
    pub fn moved(&self, camera: &str) -> bool {
        self.cameras.get(camera).is_some_and(|c| c.moved)
    }

    /// The camera's median residual against the other cameras over the last window, metres.
    pub fn residual_m(&self, camera: &str) -> Option<f64> {
        self.cameras.get(camera).and_then(CameraState::median)
    }

    /// Forgets everything (a new calibration was applied: old residuals say nothing of it).
    pub fn reset(&mut self) {
        self.cameras.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use boothcap_geometry::math::Vector3;

    /// Three cameras seeing a marker on a circle at 30 fps (each at its own phase), with
    /// ±1 mm of deterministic jitter; `offset(camera, t_ns)` is added to a camera's view.
    fn run(
        seconds: f64,
        offset: impl Fn(usize, i64) -> Vector3<f64>,
    ) -> (MovedDetector, Vec<(i64, [bool; 3])>) {
        let mut d = MovedDetector::new(MovedOptions::default());
        let mut flags = Vec::new();
        let frames = (seconds * 30.0) as i64;
        for k in 0..frames {
            for c in 0..3usize {
                let t = k * 33_333_333 + c as i64 * 9_000_000;
                let a = t as f64 * 1e-9;
                let jitter = (((k * 7 + c as i64 * 3) % 5) as f64 - 2.0) * 0.0005;
                let p = Point3::new(0.4 * a.cos(), 0.4 * a.sin(), 1.2 + jitter) + offset(c, t);
                d.observation(&format!("cam{c}"), "blue", t, p);
            }
            // Evaluate one frame behind, once every camera's next frame is in.
            if k >= 2 {
                let t = (k - 1) * 33_333_333;
                d.evaluate("blue", t);
                flags.push((t, [d.moved("cam0"), d.moved("cam1"), d.moved("cam2")]));
            }
        }
        (d, flags)
    }

    #[test]
    fn agreeing_cameras_are_not_flagged() {
        let (d, flags) = run(10.0, |_, _| Vector3::zeros());
        assert!(flags.iter().all(|(_, f)| *f == [false; 3]));
        for c in ["cam0", "cam1", "cam2"] {
            let r = d.residual_m(c).expect("residual");
            assert!(r < 0.003, "{c}: {r}");
        }
    }

    #[test]
    fn a_camera_shifted_by_5_cm_is_flagged_after_the_hold_time_and_alone() {
        let shift_at = 2_000_000_000;
        let (d, flags) = run(10.0, |c, t| {
            if c == 1 && t >= shift_at {
                Vector3::new(0.05, 0.0, 0.0)
            } else {
                Vector3::zeros()
            }
        });
        let first = flags
            .iter()
            .find(|(_, f)| f[1])
            .map(|(t, _)| *t)
            .expect("cam1 flagged");
        // Not before the hold time has passed since the shift, and within a window after it.
        assert!(first >= shift_at + 3_000_000_000, "{first}");
        assert!(first <= shift_at + 4_500_000_000, "{first}");
        assert!(flags.iter().all(|(_, f)| !f[0] && !f[2]));
        assert!(d.moved("cam1"));
        let r = d.residual_m("cam1").expect("residual");
        assert!((r - 0.05).abs() < 0.005, "{r}");
    }

    #[test]
    fn a_short_disagreement_is_not_a_move_and_a_reset_clears_the_flag() {
        // A one-second glitch (a reflection taken for the marker) stays below the hold time.
        let (d, flags) = run(8.0, |c, t| {
            if c == 2 && (2_000_000_000..3_000_000_000).contains(&t) {
                Vector3::new(0.0, 0.1, 0.0)
            } else {
                Vector3::zeros()
            }
        });
        assert!(flags.iter().all(|(_, f)| !f[2]));
        assert!(!d.moved("cam2"));
        let (mut d, _) = run(8.0, |c, _| {
            if c == 0 {
                Vector3::new(0.0, 0.0, 0.04)
            } else {
                Vector3::zeros()
            }
        });
        assert!(d.moved("cam0"));
        d.reset();
        assert!(!d.moved("cam0"));
        assert_eq!(d.residual_m("cam0"), None);
    }

    #[test]
    fn a_camera_put_back_is_cleared_after_agreeing_for_the_hold_time() {
        let (d, flags) = run(14.0, |c, t| {
            if c == 0 && t < 6_000_000_000 {
                Vector3::new(0.0, 0.0, 0.04)
            } else {
                Vector3::zeros()
            }
        });
        assert!(flags.iter().any(|(_, f)| f[0]));
        assert!(!d.moved("cam0"));
    }
}
