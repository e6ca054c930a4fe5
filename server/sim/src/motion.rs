//! Marker paths through the booth: a smooth Lissajous orbit (the demo's default), the seed's robot
//! test path of straight segments at a set speed, and a ball held still.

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
        }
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

    #[test]
    fn degenerate_paths_do_not_panic() {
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
