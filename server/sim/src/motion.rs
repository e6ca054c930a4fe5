//! Marker paths through the booth: a smooth Lissajous orbit (the demo's default), the seed's robot
//! test path of straight segments at a set speed, raster paint strokes with turnarounds, recorded
//! samples of real motion (looped, linearly interpolated), and a ball held still.

use boothcap_geometry::math::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// A periodic path of the marker centre in the booth frame (metres, z up).
///
/// Times are integer nanoseconds (Unix time in practice); every path reduces `t_ns` modulo its
/// period in integer arithmetic first, so positions stay exact near `t_ns` ≈ 1.7e18 where an
/// `f64` of the time itself would only resolve about 256 ns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Motion {
    /// A ball held still.
    Static { position_m: Point3<f64> },
    /// `centre_m[i] + amplitude_m[i] · sin(harmonics[i] · 2π t / period + phase_rad[i])` per axis.
    ///
    /// Integer harmonics keep the path closed with period `period_ns`.
    Lissajous {
        centre_m: Point3<f64>,
        amplitude_m: Vector3<f64>,
        harmonics: [u32; 3],
        phase_rad: [f64; 3],
        period_ns: i64,
    },
    /// A closed polyline (the last waypoint joins the first) driven at a constant speed, with sharp
    /// corners, like the seed's robot test path.
    Polyline {
        waypoints_m: Vec<Point3<f64>>,
        speed_mps: f64,
    },
    /// Recorded positions at times `t_ns` (relative, strictly increasing, the first at 0),
    /// looped with period `period_ns` (greater than the last time) and linearly interpolated;
    /// between the last sample and the period's end the path runs back to the first sample.
    Samples {
        t_ns: Vec<i64>,
        positions_m: Vec<Point3<f64>>,
        period_ns: i64,
    },
    /// Raster paint strokes: `rows` horizontal passes of `stroke_m` along `across_booth`, each
    /// `row_step_m` further along `down_booth`, joined by semicircular turnarounds beyond the
    /// stroke ends; the path goes down the rows and back up (2·(rows − 1) strokes per loop), at
    /// a constant `speed_mps`. `origin_m` is the start of the first stroke. The gun sprays during
    /// strokes and not in turnarounds ([`Motion::spraying_at`]).
    Raster {
        origin_m: Point3<f64>,
        across_booth: Vector3<f64>,
        down_booth: Vector3<f64>,
        stroke_m: f64,
        row_step_m: f64,
        rows: u32,
        speed_mps: f64,
    },
}

impl Motion {
    /// The demo's default: a tilted orbit around `centre_m` with a vertical figure-of-eight
    /// wobble, within ±0.3 m horizontally and ±0.15 m vertically, at 0.42–0.59 m/s.
    pub fn orbit(centre_m: Point3<f64>) -> Self {
        Motion::Lissajous {
            centre_m,
            amplitude_m: Vector3::new(0.3, 0.3, 0.15),
            harmonics: [1, 1, 2],
            phase_rad: [0.0, std::f64::consts::FRAC_PI_2, 0.0],
            period_ns: 4_500_000_000,
        }
    }

    /// The seed's robot test path: six straight edges of a box around `centre_m` (two along each
    /// axis, so there are corners in all three axes), driven at `speed_mps`.
    pub fn robot_test_path(
        centre_m: Point3<f64>,
        half_extent_m: Vector3<f64>,
        speed_mps: f64,
    ) -> Self {
        let h = half_extent_m;
        let corner =
            |sx: f64, sy: f64, sz: f64| centre_m + Vector3::new(sx * h.x, sy * h.y, sz * h.z);
        Motion::Polyline {
            waypoints_m: vec![
                corner(-1.0, -1.0, -1.0),
                corner(1.0, -1.0, -1.0),
                corner(1.0, 1.0, -1.0),
                corner(1.0, 1.0, 1.0),
                corner(-1.0, 1.0, 1.0),
                corner(-1.0, -1.0, 1.0),
            ],
            speed_mps,
        }
    }

    /// The period of the path in nanoseconds, or `None` for a path that does not move.
    pub fn period_ns(&self) -> Option<i64> {
        match self {
            Motion::Static { .. } => None,
            Motion::Lissajous { period_ns, .. } => (*period_ns > 0).then_some(*period_ns),
            Motion::Polyline {
                waypoints_m,
                speed_mps,
            } => {
                let length_m = loop_length_m(waypoints_m);
                if !(length_m > 0.0 && *speed_mps > 0.0 && speed_mps.is_finite()) {
                    return None;
                }
                let period_ns = (length_m / speed_mps * 1e9).round();
                (1.0..9.0e18)
                    .contains(&period_ns)
                    .then_some(period_ns as i64)
            }
            Motion::Samples {
                t_ns,
                positions_m,
                period_ns,
            } => (!positions_m.is_empty()
                && t_ns.len() == positions_m.len()
                && t_ns.last().is_some_and(|last| *period_ns > *last))
            .then_some(*period_ns),
            Motion::Raster { speed_mps, .. } => {
                let length_m = self.raster_geometry()?.loop_length_m();
                if !(*speed_mps > 0.0 && speed_mps.is_finite()) {
                    return None;
                }
                let period_ns = (length_m / speed_mps * 1e9).round();
                (1.0..9.0e18)
                    .contains(&period_ns)
                    .then_some(period_ns as i64)
            }
        }
    }

    /// Whether the painter sprays at `t_ns`: `Some(true)` during a raster stroke, `Some(false)`
    /// in its turnarounds, `None` for paths without a trigger schedule.
    pub fn spraying_at(&self, t_ns: i64) -> Option<bool> {
        let Motion::Raster { .. } = self else {
            return None;
        };
        let Some((_, _, stroke)) = self.raster_state(t_ns) else {
            return Some(false);
        };
        Some(stroke)
    }

    /// The marker centre at `t_ns`, booth frame, metres.
    pub fn position_at(&self, t_ns: i64) -> Point3<f64> {
        match self {
            Motion::Static { position_m } => *position_m,
            Motion::Lissajous {
                centre_m,
                amplitude_m,
                harmonics,
                phase_rad,
                ..
            } => {
                let Some(phase) = self.phase_rad(t_ns) else {
                    return *centre_m;
                };
                let mut p = *centre_m;
                for axis in 0..3 {
                    p[axis] += amplitude_m[axis]
                        * (f64::from(harmonics[axis]) * phase + phase_rad[axis]).sin();
                }
                p
            }
            Motion::Polyline { waypoints_m, .. } => match self.polyline_segment(t_ns) {
                Some((i, along)) => {
                    let a = waypoints_m[i];
                    let b = waypoints_m[(i + 1) % waypoints_m.len()];
                    a + (b - a) * along
                }
                None => waypoints_m.first().copied().unwrap_or_else(Point3::origin),
            },
            Motion::Samples { positions_m, .. } => match self.sample_segment(t_ns) {
                Some((i, j, w, _)) => positions_m[i] + (positions_m[j] - positions_m[i]) * w,
                None => positions_m.first().copied().unwrap_or_else(Point3::origin),
            },
            Motion::Raster { origin_m, .. } => match self.raster_state(t_ns) {
                Some((p, _, _)) => p,
                None => *origin_m,
            },
        }
    }

    /// The marker velocity at `t_ns`, booth frame, metres per second (on a polyline's corner, the
    /// velocity of the segment that starts there).
    pub fn velocity_at(&self, t_ns: i64) -> Vector3<f64> {
        match self {
            Motion::Static { .. } => Vector3::zeros(),
            Motion::Lissajous {
                amplitude_m,
                harmonics,
                phase_rad,
                period_ns,
                ..
            } => {
                let Some(phase) = self.phase_rad(t_ns) else {
                    return Vector3::zeros();
                };
                let omega_rad_per_s = TAU / (*period_ns as f64 * 1e-9);
                let mut v = Vector3::zeros();
                for axis in 0..3 {
                    let n = f64::from(harmonics[axis]);
                    v[axis] = amplitude_m[axis]
                        * n
                        * omega_rad_per_s
                        * (n * phase + phase_rad[axis]).cos();
                }
                v
            }
            Motion::Polyline {
                waypoints_m,
                speed_mps,
            } => match self.polyline_segment(t_ns) {
                Some((i, _)) => {
                    let a = waypoints_m[i];
                    let b = waypoints_m[(i + 1) % waypoints_m.len()];
                    (b - a).normalize() * *speed_mps
                }
                None => Vector3::zeros(),
            },
            Motion::Samples { positions_m, .. } => match self.sample_segment(t_ns) {
                Some((i, j, _, dt_ns)) if dt_ns > 0 => {
                    (positions_m[j] - positions_m[i]) / (dt_ns as f64 * 1e-9)
                }
                _ => Vector3::zeros(),
            },
            Motion::Raster { .. } => match self.raster_state(t_ns) {
                Some((_, v, _)) => v,
                None => Vector3::zeros(),
            },
        }
    }

    /// The marker speed at `t_ns`, metres per second.
    pub fn speed_mps_at(&self, t_ns: i64) -> f64 {
        self.velocity_at(t_ns).norm()
    }

    /// `2π · (t mod period) / period`, computed with integer reduction first.
    fn phase_rad(&self, t_ns: i64) -> Option<f64> {
        let period_ns = self.period_ns()?;
        let into_ns = t_ns.rem_euclid(period_ns);
        Some(TAU * (into_ns as f64 / period_ns as f64))
    }

    /// The segment index and the fraction along it at `t_ns` (segments of zero length skipped).
    fn polyline_segment(&self, t_ns: i64) -> Option<(usize, f64)> {
        let Motion::Polyline { waypoints_m, .. } = self else {
            return None;
        };
        let period_ns = self.period_ns()?;
        let length_m = loop_length_m(waypoints_m);
        let mut s_m = t_ns.rem_euclid(period_ns) as f64 / period_ns as f64 * length_m;
        let n = waypoints_m.len();
        let mut last_nonzero = None;
        for i in 0..n {
            let seg_m = (waypoints_m[(i + 1) % n] - waypoints_m[i]).norm();
            if seg_m <= 0.0 {
                continue;
            }
            last_nonzero = Some(i);
            if s_m < seg_m {
                return Some((i, s_m / seg_m));
            }
            s_m -= seg_m;
        }
        // Rounding can leave `s_m` a hair past the end: that is the end of the last segment.
        last_nonzero.map(|i| (i, 1.0))
    }
}

impl Motion {
    /// For `Samples`: the indices of the samples around `t_ns` (the second wraps to the first
    /// after the last), the fraction between them, and the time between them.
    fn sample_segment(&self, t_ns: i64) -> Option<(usize, usize, f64, i64)> {
        let Motion::Samples { t_ns: times, .. } = self else {
            return None;
        };
        let period_ns = self.period_ns()?;
        let into_ns = t_ns.rem_euclid(period_ns);
        // The last sample at or before `into_ns` (the first sample is at 0 or later).
        let i = times.partition_point(|&t| t <= into_ns).saturating_sub(1);
        let (t_i, t_j, j) = if i + 1 < times.len() {
            (times[i], times[i + 1], i + 1)
        } else {
            (times[i], period_ns + times[0], 0)
        };
        let dt_ns = t_j - t_i;
        let w = if dt_ns > 0 {
            ((into_ns - t_i) as f64 / dt_ns as f64).clamp(0.0, 1.0)
        } else {
            0.0
        };
        Some((i, j, w, dt_ns))
    }

    fn raster_geometry(&self) -> Option<RasterGeometry> {
        let Motion::Raster {
            origin_m,
            across_booth,
            down_booth,
            stroke_m,
            row_step_m,
            rows,
            ..
        } = self
        else {
            return None;
        };
        let across = across_booth.try_normalize(1e-12)?;
        let down = down_booth.try_normalize(1e-12)?;
        (*rows >= 2 && *stroke_m > 0.0 && *row_step_m > 0.0 && stroke_m.is_finite()).then_some(
            RasterGeometry {
                origin_m: *origin_m,
                across,
                down,
                stroke_m: *stroke_m,
                row_step_m: *row_step_m,
                rows: *rows,
            },
        )
    }

    /// For `Raster`: position, velocity and whether the gun is in a stroke (spraying) at `t_ns`.
    fn raster_state(&self, t_ns: i64) -> Option<(Point3<f64>, Vector3<f64>, bool)> {
        let Motion::Raster { speed_mps, .. } = self else {
            return None;
        };
        let g = self.raster_geometry()?;
        let period_ns = self.period_ns()?;
        let s_m = t_ns.rem_euclid(period_ns) as f64 / period_ns as f64 * g.loop_length_m();
        Some(g.at(s_m, *speed_mps))
    }
}

/// The validated shape of a raster path.
struct RasterGeometry {
    origin_m: Point3<f64>,
    across: Vector3<f64>,
    down: Vector3<f64>,
    stroke_m: f64,
    row_step_m: f64,
    rows: u32,
}

impl RasterGeometry {
    fn strokes(&self) -> u32 {
        2 * (self.rows - 1)
    }

    fn turn_radius_m(&self) -> f64 {
        self.row_step_m / 2.0
    }

    fn pair_length_m(&self) -> f64 {
        self.stroke_m + std::f64::consts::PI * self.turn_radius_m()
    }

    fn loop_length_m(&self) -> f64 {
        f64::from(self.strokes()) * self.pair_length_m()
    }

    /// The row stroke `k` of the loop runs on: down the rows, then back up.
    fn row_of(&self, k: u32) -> u32 {
        if k < self.rows { k } else { self.strokes() - k }
    }

    /// The start of row `row` on the left (`left`) or right end.
    fn row_end(&self, row: u32, left: bool) -> Point3<f64> {
        let along = if left { 0.0 } else { self.stroke_m };
        self.origin_m + self.across * along + self.down * (f64::from(row) * self.row_step_m)
    }

    /// Position, velocity and stroke flag at arc length `s_m` into the loop.
    fn at(&self, s_m: f64, speed_mps: f64) -> (Point3<f64>, Vector3<f64>, bool) {
        let pair = self.pair_length_m();
        let k = ((s_m / pair).floor().max(0.0) as u32).min(self.strokes() - 1);
        let into_m = (s_m - f64::from(k) * pair).clamp(0.0, pair);
        // Even strokes run along `across`, odd ones back.
        let forward = k.is_multiple_of(2);
        let dir = if forward { self.across } else { -self.across };
        let start = self.row_end(self.row_of(k), forward);
        if into_m < self.stroke_m {
            return (start + dir * into_m, dir * speed_mps, true);
        }
        // Turnaround: a semicircle from this stroke's end to the next stroke's start, bulging
        // out beyond the stroke end.
        let p = start + dir * self.stroke_m;
        let q = self.row_end(self.row_of((k + 1) % self.strokes()), !forward);
        let centre = p + (q - p) / 2.0;
        let r = self.turn_radius_m();
        let phi = ((into_m - self.stroke_m) / r).min(std::f64::consts::PI);
        let radial = (p - centre) / r;
        let pos = centre + radial * (r * phi.cos()) + dir * (r * phi.sin());
        let vel = (-radial * phi.sin() + dir * phi.cos()) * speed_mps;
        (pos, vel, false)
    }
}

/// Length of the closed loop through `waypoints_m`.
fn loop_length_m(waypoints_m: &[Point3<f64>]) -> f64 {
    let n = waypoints_m.len();
    if n < 2 {
        return 0.0;
    }
    (0..n)
        .map(|i| (waypoints_m[(i + 1) % n] - waypoints_m[i]).norm())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    const T_UNIX_NS: i64 = 1_700_000_000_000_000_000;

    #[test]
    fn orbit_is_smooth_and_in_speed_range_at_unix_times() {
        let centre = Point3::new(0.0, 0.0, 1.2);
        let motion = Motion::orbit(centre);
        let dt_ns = 1_000_000; // 1 ms
        let mut prev = motion.position_at(T_UNIX_NS);
        for k in 1..10_000 {
            let t = T_UNIX_NS + k * dt_ns;
            let p = motion.position_at(t);
            assert!((p - centre).abs().max() <= 0.4 + 1e-12);
            let speed = motion.speed_mps_at(t);
            assert!((0.3..=0.6).contains(&speed), "speed {speed}");
            // Finite differences agree with the analytic velocity to well under a micrometre per
            // step, which an f64 Unix time in seconds could not give.
            let fd = (p - prev) / (dt_ns as f64 * 1e-9);
            let mid_v = motion.velocity_at(t - dt_ns / 2);
            assert!((fd - mid_v).norm() < 1e-3, "fd {fd:?} v {mid_v:?}");
            prev = p;
        }
    }

    #[test]
    fn orbit_is_periodic_and_exact_for_extreme_times() {
        let motion = Motion::orbit(Point3::new(0.0, 0.0, 1.2));
        let period = motion.period_ns().expect("periodic");
        for t in [i64::MIN, -1, 0, 1, T_UNIX_NS, i64::MAX - period] {
            let a = motion.position_at(t);
            let b = motion.position_at(t + period);
            assert!((a - b).norm() < 1e-12);
        }
    }

    #[test]
    fn robot_path_keeps_speed_and_turns_corners() {
        let centre = Point3::new(0.0, 0.0, 1.2);
        let motion = Motion::robot_test_path(centre, Vector3::new(0.3, 0.3, 0.2), 0.5);
        let period = motion.period_ns().expect("periodic");
        // 2·(0.6 + 0.6 + 0.4) m at 0.5 m/s.
        assert_eq!(period, 6_400_000_000);
        let first = motion.position_at(T_UNIX_NS - T_UNIX_NS.rem_euclid(period));
        assert!((first - Point3::new(-0.3, -0.3, 1.0)).norm() < 1e-12);
        let mut axes_seen = [false; 3];
        for k in 0..640 {
            let t = T_UNIX_NS + k * 10_000_000;
            assert!((motion.speed_mps_at(t) - 0.5).abs() < 1e-12);
            let v = motion.velocity_at(t);
            for (axis, seen) in axes_seen.iter_mut().enumerate() {
                *seen |= v[axis].abs() > 0.49;
            }
            assert!((motion.position_at(t) - centre).abs().max() <= 0.3 + 1e-12);
        }
        assert_eq!(axes_seen, [true; 3]);
    }

    fn raster() -> Motion {
        Motion::Raster {
            origin_m: Point3::new(-0.5, 0.0, 1.4),
            across_booth: Vector3::x(),
            down_booth: -Vector3::z(),
            stroke_m: 1.0,
            row_step_m: 0.1,
            rows: 3,
            speed_mps: 0.5,
        }
    }

    #[test]
    fn raster_strokes_rows_and_turnarounds() {
        let m = raster();
        // Four strokes of 1 m and four semicircles of radius 5 cm at 0.5 m/s.
        let length_m = 4.0 * (1.0 + std::f64::consts::PI * 0.05);
        assert_eq!(m.period_ns(), Some((length_m / 0.5 * 1e9).round() as i64));
        let t0 = T_UNIX_NS - T_UNIX_NS.rem_euclid(m.period_ns().expect("periodic"));
        let at = |s: f64| t0 + (s * 1e9) as i64;
        assert!((m.position_at(t0) - Point3::new(-0.5, 0.0, 1.4)).norm() < 1e-9);
        assert_eq!(m.spraying_at(at(1.0)), Some(true));
        assert!((m.velocity_at(at(1.0)) - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-9);
        // Mid-turnaround: beyond the stroke end, half a row down, not spraying.
        let mid_turn = at((1.0 + std::f64::consts::PI * 0.025) / 0.5);
        let p = m.position_at(mid_turn);
        assert!((p - Point3::new(0.55, 0.0, 1.35)).norm() < 1e-6, "{p:?}");
        assert_eq!(m.spraying_at(mid_turn), Some(false));
        // The path is continuous and keeps its speed everywhere.
        let period = m.period_ns().expect("periodic");
        let dt = period / 4000;
        let mut prev = m.position_at(t0);
        let mut lowest = f64::INFINITY;
        for k in 1..=4000 {
            let t = t0 + k * dt;
            let p = m.position_at(t);
            assert!((p - prev).norm() < 0.5 * dt as f64 * 1e-9 * 1.01 + 1e-9);
            assert!((m.speed_mps_at(t) - 0.5).abs() < 1e-9);
            lowest = lowest.min(p.z);
            prev = p;
        }
        assert!((lowest - 1.2).abs() < 1e-3, "{lowest}");
        assert_eq!(Motion::orbit(Point3::origin()).spraying_at(0), None);
    }

    #[test]
    fn degenerate_paths_do_not_panic() {
        let empty = Motion::Samples {
            t_ns: vec![],
            positions_m: vec![],
            period_ns: 10,
        };
        assert_eq!(empty.position_at(5), Point3::origin());
        let Motion::Raster {
            origin_m,
            across_booth,
            down_booth,
            stroke_m,
            row_step_m,
            speed_mps,
            ..
        } = raster()
        else {
            unreachable!("raster() is a raster")
        };
        let flat = Motion::Raster {
            origin_m,
            across_booth,
            down_booth,
            stroke_m,
            row_step_m,
            rows: 1,
            speed_mps,
        };
        assert_eq!(flat.position_at(5), Point3::new(-0.5, 0.0, 1.4));
        assert_eq!(flat.spraying_at(5), Some(false));
        let still = Motion::Polyline {
            waypoints_m: vec![],
            speed_mps: 1.0,
        };
        assert_eq!(still.position_at(5), Point3::origin());
        let one = Motion::Polyline {
            waypoints_m: vec![Point3::new(1.0, 2.0, 3.0)],
            speed_mps: 1.0,
        };
        assert_eq!(one.position_at(5), Point3::new(1.0, 2.0, 3.0));
        assert_eq!(one.velocity_at(5), Vector3::zeros());
    }
}
