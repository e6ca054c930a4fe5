//! Aim calibration of a tool's spray axis, the step after the pivot calibration: the painter
//! keeps the gun aimed at one fixed point (a dot on the panel) and moves and turns it. With the
//! TCP known, each pose `booth_from_tool_i = (R_i, t_i)` puts the axis on the line through the
//! TCP `o_i = R_i · tcp + t_i` along `R_i · d`; the unit axis `d` (tool frame) and the aimed-at
//! point `q` (booth frame) are those that bring every line nearest `q`.
//!
//! Eliminating `q` (the point nearest a set of lines, in closed form) leaves a problem in `d`
//! alone, solved by alternating: for fixed `d`, `q` is the least-squares point of the lines; for
//! fixed `q`, `d` maximises `Σ (dᵀ w_i)²` with `w_i = R_iᵀ (q − o_i)`, the top eigenvector of
//! `Σ w_i w_iᵀ`. Each step lowers `Σ |(I − u_i u_iᵀ)(q − o_i)|²`; Gauss–Newton finishes what
//! alternating converges to slowly, and starts from the six axis directions and a caller's
//! guess keep it out of a poor local minimum. Poses whose lines miss the point by more than 2.5
//! medians of every line's miss are then left out and the solve is run again (twice), so a few bad
//! poses (a mistaken marker, a pose caught mid swing) do not tilt the axis.

use nalgebra::SymmetricEigen;
use thiserror::Error;

use crate::math::{Isometry3, Matrix3, Point3, Vector3};

/// Poses an aim calibration needs.
pub const AIM_MIN_POSES: usize = 10;
/// How far the aimed lines must spread in direction (RMS angle from their mean, degrees): lines
/// all alike leave the aimed-at point unknown along them, and with it the axis.
pub const AIM_MIN_SPREAD_DEG: f64 = 8.0;
/// Alternating steps at most, and the change in the axis that ends them, radians.
const MAX_STEPS: usize = 200;
const STEP_TOLERANCE_RAD: f64 = 1e-12;

/// Why an aim calibration gave no axis; each names what to do.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum AimError {
    #[error("aim: need at least {need} poses, got {got}")]
    TooFewPoses { need: usize, got: usize },
    #[error(
        "aim: the gun's aim spread too little ({spread_deg:.1}° about its mean direction, need \
         {need_deg:.1}°): keep it aimed at the point from further to the sides"
    )]
    TooLittleSpread { spread_deg: f64, need_deg: f64 },
    #[error("aim: {0} is not finite")]
    NotFinite(&'static str),
    #[error(
        "aim: the aimed-at point lies behind the TCP for {behind} of {poses} poses: was the gun \
         aimed at one point the whole time?"
    )]
    Behind { behind: usize, poses: usize },
}

/// The result of an aim calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AimResult {
    /// The spray axis in the tool frame, unit length, from the TCP towards the aimed-at point.
    pub spray_axis_tool: Vector3<f64>,
    /// The aimed-at point in the booth frame.
    pub target_booth_m: Point3<f64>,
    /// RMS distance of the target from the poses' axis lines, metres.
    pub rms_m: f64,
    pub poses: usize,
    /// RMS angle of the aimed directions about their mean, degrees.
    pub spread_deg: f64,
    /// Nearest and farthest stand-off, TCP to target along the axis, metres.
    pub stand_off_m: (f64, f64),
}

/// The least-squares point of lines through `origins` along unit `directions`.
fn nearest_point(origins: &[Point3<f64>], directions: &[Vector3<f64>]) -> Option<Point3<f64>> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (o, u) in origins.iter().zip(directions) {
        let p = Matrix3::identity() - u * u.transpose();
        a += p;
        b += p * o.coords;
    }
    a.try_inverse().map(|inv| Point3::from(inv * b))
}

/// RMS distance of `q` from the lines.
fn rms_from_lines(q: &Point3<f64>, origins: &[Point3<f64>], directions: &[Vector3<f64>]) -> f64 {
    let sum: f64 = origins
        .iter()
        .zip(directions)
        .map(|(o, u)| {
            let v = q - o;
            (v - u * u.dot(&v)).norm_squared()
        })
        .sum();
    (sum / origins.len().max(1) as f64).sqrt()
}

/// Alternates from `start` (tool frame) to the axis and target; `None` when the lines have no
/// nearest point (all parallel).
fn alternate(
    poses: &[Isometry3<f64>],
    origins: &[Point3<f64>],
    start: Vector3<f64>,
) -> Option<(Vector3<f64>, Point3<f64>, f64)> {
    let mut d = start.normalize();
    let mut q = Point3::origin();
    for _ in 0..MAX_STEPS {
        let directions: Vec<Vector3<f64>> = poses.iter().map(|p| p.rotation * d).collect();
        q = nearest_point(origins, &directions)?;
        let mut scatter = Matrix3::zeros();
        let mut sum = Vector3::zeros();
        for (pose, o) in poses.iter().zip(origins) {
            let w = pose.rotation.inverse() * (q - o);
            scatter += w * w.transpose();
            sum += w;
        }
        let eig = SymmetricEigen::new(scatter);
        let top = eig.eigenvalues.imax();
        let mut next: Vector3<f64> = eig.eigenvectors.column(top).into_owned();
        if next.dot(&sum) < 0.0 {
            next = -next;
        }
        let change = next.angle(&d);
        d = next;
        if change < STEP_TOLERANCE_RAD {
            break;
        }
    }
    let directions: Vec<Vector3<f64>> = poses.iter().map(|p| p.rotation * d).collect();
    let q = nearest_point(origins, &directions).unwrap_or(q);
    let (d, q) = polish(poses, origins, d, q);
    let directions: Vec<Vector3<f64>> = poses.iter().map(|p| p.rotation * d).collect();
    Some((d, q, rms_from_lines(&q, origins, &directions)))
}

/// Most a pose's line may miss the aimed-at point, in medians of every line's miss, before it
/// is left out of the solve (a pose fused while a marker was mistaken or hidden, or caught mid
/// swing, is off by several times the others' noise; 2.5 medians is about 3σ of a clean set).
const TRIM_MEDIANS: f64 = 2.5;

/// The solve again on the poses whose lines pass within [`TRIM_MEDIANS`] medians of the point
/// (twice, each from the last answer), so a few bad poses do not tilt the axis; the answer as
/// it was when fewer than [`AIM_MIN_POSES`] would be left or none is left out.
fn trimmed(
    poses: &[Isometry3<f64>],
    origins: &[Point3<f64>],
    mut d: Vector3<f64>,
    mut q: Point3<f64>,
    mut rms_m: f64,
) -> (Vector3<f64>, Point3<f64>, f64) {
    for _ in 0..2 {
        let misses: Vec<f64> = poses
            .iter()
            .zip(origins)
            .map(|(p, o)| {
                let u = p.rotation * d;
                let v = q - o;
                (v - u * u.dot(&v)).norm()
            })
            .collect();
        let mut sorted = misses.clone();
        sorted.sort_by(f64::total_cmp);
        let limit = TRIM_MEDIANS * sorted[sorted.len() / 2];
        let keep: Vec<usize> = (0..poses.len()).filter(|&i| misses[i] <= limit).collect();
        if keep.len() == poses.len() || keep.len() < AIM_MIN_POSES {
            break;
        }
        let kept_poses: Vec<Isometry3<f64>> = keep.iter().map(|&i| poses[i]).collect();
        let kept_origins: Vec<Point3<f64>> = keep.iter().map(|&i| origins[i]).collect();
        match alternate(&kept_poses, &kept_origins, d) {
            Some((nd, nq, nrms)) if nrms.is_finite() => (d, q, rms_m) = (nd, nq, nrms),
            _ => break,
        }
    }
    (d, q, rms_m)
}

/// The residuals `(I − u_i u_iᵀ)(q − o_i)`, `u_i = R_i d`, stacked.
fn residuals(
    poses: &[Isometry3<f64>],
    origins: &[Point3<f64>],
    d: &Vector3<f64>,
    q: &Point3<f64>,
) -> Vec<f64> {
    poses
        .iter()
        .zip(origins)
        .flat_map(|(p, o)| {
            let u = p.rotation * d;
            let v = q - o;
            let r = v - u * u.dot(&v);
            [r.x, r.y, r.z]
        })
        .collect()
}

/// Gauss–Newton from where alternating stopped (it converges linearly, slowly where the lines
/// cross at small angles): five parameters, two turning `d` in its tangent plane and `q`'s three,
/// Jacobian by central differences; a step that does not lower the cost ends it.
fn polish(
    poses: &[Isometry3<f64>],
    origins: &[Point3<f64>],
    mut d: Vector3<f64>,
    mut q: Point3<f64>,
) -> (Vector3<f64>, Point3<f64>) {
    let cost = |d: &Vector3<f64>, q: &Point3<f64>| -> f64 {
        residuals(poses, origins, d, q).iter().map(|r| r * r).sum()
    };
    let apply = |d: &Vector3<f64>, q: &Point3<f64>, x: &[f64; 5]| {
        let e1 = d
            .cross(&if d.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            })
            .normalize();
        let e2 = d.cross(&e1);
        (
            (d + e1 * x[0] + e2 * x[1]).normalize(),
            q + Vector3::new(x[2], x[3], x[4]),
        )
    };
    let mut current = cost(&d, &q);
    for _ in 0..20 {
        let r0 = residuals(poses, origins, &d, &q);
        let mut jacobian = nalgebra::DMatrix::<f64>::zeros(r0.len(), 5);
        for k in 0..5 {
            let h = 1e-7;
            let mut plus = [0.0; 5];
            plus[k] = h;
            let mut minus = [0.0; 5];
            minus[k] = -h;
            let (dp, qp) = apply(&d, &q, &plus);
            let (dm, qm) = apply(&d, &q, &minus);
            let rp = residuals(poses, origins, &dp, &qp);
            let rm = residuals(poses, origins, &dm, &qm);
            for (row, (a, b)) in rp.iter().zip(&rm).enumerate() {
                jacobian[(row, k)] = (a - b) / (2.0 * h);
            }
        }
        let r = nalgebra::DVector::from_vec(r0);
        let jt = jacobian.transpose();
        let Some(step) = (&jt * &jacobian).try_inverse().map(|inv| -(inv * (jt * r))) else {
            break;
        };
        let x = [step[0], step[1], step[2], step[3], step[4]];
        let (nd, nq) = apply(&d, &q, &x);
        let next = cost(&nd, &nq);
        if next.is_nan() || next >= current {
            break;
        }
        (d, q, current) = (nd, nq, next);
        if step.norm() < 1e-14 {
            break;
        }
    }
    (d, q)
}

/// Aim calibration: the spray axis of a tool whose TCP is `tcp_tool_m`, from poses of the tool
/// kept aimed at one point; `guess_tool` (any length; e.g. the axis the tool has now) is one
/// of the starts tried.
///
/// Refused with fewer than [`AIM_MIN_POSES`] poses, when the aimed directions spread less than
/// [`AIM_MIN_SPREAD_DEG`], or when the point lies behind the TCP for some pose.
pub fn aim_calibration(
    poses: &[Isometry3<f64>],
    tcp_tool_m: &Vector3<f64>,
    guess_tool: &Vector3<f64>,
) -> Result<AimResult, AimError> {
    let n = poses.len();
    if n < AIM_MIN_POSES {
        return Err(AimError::TooFewPoses {
            need: AIM_MIN_POSES,
            got: n,
        });
    }
    if !tcp_tool_m.iter().all(|v| v.is_finite()) {
        return Err(AimError::NotFinite("the TCP"));
    }
    let origins: Vec<Point3<f64>> = poses
        .iter()
        .map(|p| p * Point3::from(*tcp_tool_m))
        .collect();
    let mut starts = vec![
        Vector3::x(),
        -Vector3::x(),
        Vector3::y(),
        -Vector3::y(),
        Vector3::z(),
        -Vector3::z(),
    ];
    if guess_tool.iter().all(|v| v.is_finite()) && guess_tool.norm() > 1e-9 {
        starts.insert(0, *guess_tool);
    }
    let (d, q, rms_m) = starts
        .into_iter()
        .filter_map(|s| alternate(poses, &origins, s))
        .filter(|(d, q, rms)| {
            rms.is_finite() && d.iter().chain(q.coords.iter()).all(|v| v.is_finite())
        })
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .ok_or(AimError::TooLittleSpread {
            spread_deg: 0.0,
            need_deg: AIM_MIN_SPREAD_DEG,
        })?;
    let (d, q, rms_m) = trimmed(poses, &origins, d, q, rms_m);
    let directions: Vec<Vector3<f64>> = poses.iter().map(|p| p.rotation * d).collect();
    let mean = directions.iter().sum::<Vector3<f64>>() / n as f64;
    let mean = mean.try_normalize(1e-12).unwrap_or(directions[0]);
    let spread_deg = (directions
        .iter()
        .map(|u| u.angle(&mean).powi(2))
        .sum::<f64>()
        / n as f64)
        .sqrt()
        .to_degrees();
    if spread_deg < AIM_MIN_SPREAD_DEG {
        return Err(AimError::TooLittleSpread {
            spread_deg,
            need_deg: AIM_MIN_SPREAD_DEG,
        });
    }
    let along: Vec<f64> = origins
        .iter()
        .zip(&directions)
        .map(|(o, u)| u.dot(&(q - o)))
        .collect();
    let behind = along.iter().filter(|s| **s <= 0.0).count();
    if behind > 0 {
        return Err(AimError::Behind { behind, poses: n });
    }
    let stand_off_m = along
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
            (lo.min(*s), hi.max(*s))
        });
    Ok(AimResult {
        spray_axis_tool: d,
        target_booth_m: q,
        rms_m,
        poses: n,
        spread_deg,
        stand_off_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{Translation3, UnitQuaternion};
    use crate::ransac::SplitMix64;

    fn gauss(rng: &mut SplitMix64) -> f64 {
        let mut uniform = || ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let (u1, u2) = (uniform(), uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Poses of a gun aimed at `target` along `axis_tool` from its TCP, turned by `amplitude`
    /// (roll, pitch, yaw) and at stand-offs of 0.2–0.35 m, with `noise_m` on each position.
    fn aimed_poses(
        tcp_tool: Vector3<f64>,
        axis_tool: Vector3<f64>,
        target: Point3<f64>,
        amplitude: [f64; 3],
        noise_m: f64,
    ) -> Vec<Isometry3<f64>> {
        let axis = axis_tool.normalize();
        let mut rng = SplitMix64::new(5);
        (0..120)
            .map(|k| {
                let a = k as f64 * 0.23;
                let r = UnitQuaternion::from_euler_angles(
                    amplitude[0] * (1.3 * a).sin(),
                    amplitude[1] * (0.7 * a).cos(),
                    0.8 + amplitude[2] * a.sin(),
                );
                let stand_off = 0.275 + 0.075 * (0.45 * a).sin();
                let tcp_booth = target - r * axis * stand_off;
                let noise =
                    Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * noise_m;
                let t = tcp_booth.coords - r * tcp_tool + noise;
                Isometry3::from_parts(Translation3::from(t), r)
            })
            .collect()
    }

    #[test]
    fn the_spray_axis_and_the_aimed_at_point_are_recovered() {
        let tcp = Vector3::new(0.08, 0.0, -0.05);
        let axis = Vector3::new(0.97, 0.05, -0.24).normalize();
        let target = Point3::new(0.3, -0.2, 1.1);
        let poses = aimed_poses(tcp, axis, target, [0.5, 0.35, 0.45], 0.0);
        // From any guess, even the opposite of the truth.
        for guess in [Vector3::x(), -axis, Vector3::zeros()] {
            let exact = aim_calibration(&poses, &tcp, &guess).expect("solves");
            assert!(exact.spray_axis_tool.angle(&axis) < 1e-9, "{exact:?}");
            assert!((exact.target_booth_m - target).norm() < 1e-9, "{exact:?}");
            assert!(exact.rms_m < 1e-9 && exact.poses == 120, "{exact:?}");
            assert!((0.199..0.201).contains(&exact.stand_off_m.0), "{exact:?}");
            assert!((0.349..0.351).contains(&exact.stand_off_m.1), "{exact:?}");
        }
        // 1 mm of noise on every pose's position (a fused marker's error).
        let noisy = aim_calibration(
            &aimed_poses(tcp, axis, target, [0.5, 0.35, 0.45], 0.001),
            &tcp,
            &Vector3::x(),
        )
        .expect("solves");
        let err_deg = noisy.spray_axis_tool.angle(&axis).to_degrees();
        assert!(err_deg < 0.5, "{err_deg}° {noisy:?}");
        assert!((noisy.target_booth_m - target).norm() < 0.003, "{noisy:?}");
        assert!((0.0005..0.002).contains(&noisy.rms_m), "{noisy:?}");
    }

    #[test]
    fn a_few_bad_poses_do_not_tilt_the_axis() {
        let tcp = Vector3::new(0.08, 0.0, -0.05);
        let axis = Vector3::new(0.97, 0.05, -0.24).normalize();
        let target = Point3::new(0.3, -0.2, 1.1);
        let mut poses = aimed_poses(tcp, axis, target, [0.5, 0.35, 0.45], 0.001);
        // One pose in twelve turned 10° about its TCP (a mistaken marker, a pose caught mid swing).
        for pose in poses.iter_mut().step_by(12) {
            let tcp_booth = *pose * Point3::from(tcp);
            let turn = UnitQuaternion::from_scaled_axis(
                Vector3::new(0.0, 1.0, 0.3).normalize() * 10f64.to_radians(),
            );
            *pose = Isometry3::from_parts(
                Translation3::from(tcp_booth.coords - turn * (pose.rotation * tcp)),
                turn * pose.rotation,
            );
        }
        let solved = aim_calibration(&poses, &tcp, &Vector3::x()).expect("solves");
        let err_deg = solved.spray_axis_tool.angle(&axis).to_degrees();
        // The least-squares fit of every pose, which the trimming starts from.
        let origins: Vec<Point3<f64>> = poses.iter().map(|p| p * Point3::from(tcp)).collect();
        let (every, _, _) = alternate(&poses, &origins, axis).expect("solves");
        let every_deg = every.angle(&axis).to_degrees();
        // Measured: 0.07° trimmed, 0.54° from every pose.
        println!("trimmed {err_deg:.3}°, every pose {every_deg:.3}°");
        assert!(err_deg < 0.2, "{err_deg}° {solved:?}");
        assert!(every_deg > 2.0 * err_deg, "{every_deg}° / {err_deg}°");
        assert!(
            (solved.target_booth_m - target).norm() < 0.002,
            "{solved:?}"
        );
        assert_eq!(solved.poses, 120, "every pose counted: {solved:?}");
    }

    #[test]
    fn too_few_poses_and_too_little_spread_are_refused() {
        let tcp = Vector3::new(0.08, 0.0, -0.05);
        let target = Point3::new(0.3, -0.2, 1.1);
        let poses = aimed_poses(tcp, Vector3::x(), target, [0.5, 0.35, 0.45], 0.0);
        let e = aim_calibration(&poses[..5], &tcp, &Vector3::x())
            .expect_err("refused")
            .to_string();
        assert!(e.contains("at least 10 poses"), "{e}");
        // Turned only about the axis itself: every line is the same line.
        let rolled = aimed_poses(tcp, Vector3::x(), target, [0.0, 0.0, 0.0], 0.0);
        let e = aim_calibration(&rolled, &tcp, &Vector3::x())
            .expect_err("refused")
            .to_string();
        assert!(e.contains("spread too little"), "{e}");
        let e = aim_calibration(&poses, &Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::x())
            .expect_err("refused")
            .to_string();
        assert!(e.contains("TCP is not finite"), "{e}");
    }

    #[test]
    fn a_gun_not_aimed_at_one_point_is_refused() {
        // The gun carried along a line, turning: no point lies ahead of every pose's axis.
        let tcp = Vector3::new(0.08, 0.0, -0.05);
        let poses: Vec<Isometry3<f64>> = (0..60)
            .map(|k| {
                let a = k as f64 * 0.3;
                Isometry3::from_parts(
                    Translation3::new(0.02 * k as f64, 0.1 * a.sin(), 1.0),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, 0.6 * a.sin() + 1.5 * a.cos()),
                )
            })
            .collect();
        let r = aim_calibration(&poses, &tcp, &Vector3::x());
        match r {
            Err(AimError::Behind { .. }) | Err(AimError::TooLittleSpread { .. }) => {}
            Ok(r) => assert!(r.rms_m > 0.02, "a poor fit should show in the RMS: {r:?}"),
            Err(e) => panic!("{e}"),
        }
    }
}
