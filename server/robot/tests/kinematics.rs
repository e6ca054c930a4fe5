//! The robot models of ../shared/data/robots: forward kinematics against an independent
//! computation from the URDF text, IK → FK round trips, and path checks with the verdicts and
//! amounts they must report.

use std::f64::consts::PI;
use std::path::Path;

use boothcap_geometry::math::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3};
use boothcap_robot::check::{Cell, CheckOptions, TimedPose, Verdict, check_path};
use boothcap_robot::config::branch;
use boothcap_robot::ik::{self, Solver};
use boothcap_robot::{Catalog, Joints, RobotModel};
use rand::{Rng, SeedableRng};

const MODELS: [&str; 4] = ["irb52_7_145", "irb52_7_120", "irb4600_20_250", "ur10e"];

fn robots_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/robots")
}

fn catalog() -> Catalog {
    let dir = robots_dir();
    let mut files = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("robots dir") {
        let entry = entry.expect("entry");
        if entry.path().is_dir() {
            for f in std::fs::read_dir(entry.path()).expect("dir") {
                let f = f.expect("file");
                let rel = format!(
                    "{}/{}",
                    entry.file_name().to_string_lossy(),
                    f.file_name().to_string_lossy()
                );
                if let Ok(text) = std::fs::read_to_string(f.path()) {
                    files.push((rel, text));
                }
            }
        }
    }
    Catalog::from_files(&files)
}

fn model(name: &str) -> RobotModel {
    catalog().model(name).expect(name)
}

/// Homogeneous matrices written out by hand (URDF: R = Rz(yaw)·Ry(pitch)·Rx(roll)), and each
/// joint's rotation by Rodrigues' formula: an FK that shares nothing with the crate's.
fn rot_x(a: f64) -> Matrix4<f64> {
    let (s, c) = a.sin_cos();
    Matrix4::new(1., 0., 0., 0., 0., c, -s, 0., 0., s, c, 0., 0., 0., 0., 1.)
}
fn rot_y(a: f64) -> Matrix4<f64> {
    let (s, c) = a.sin_cos();
    Matrix4::new(c, 0., s, 0., 0., 1., 0., 0., -s, 0., c, 0., 0., 0., 0., 1.)
}
fn rot_z(a: f64) -> Matrix4<f64> {
    let (s, c) = a.sin_cos();
    Matrix4::new(c, -s, 0., 0., s, c, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.)
}
fn trans(x: f64, y: f64, z: f64) -> Matrix4<f64> {
    Matrix4::new(1., 0., 0., x, 0., 1., 0., y, 0., 0., 1., z, 0., 0., 0., 1.)
}
fn rodrigues(axis: [f64; 3], a: f64) -> Matrix4<f64> {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let (x, y, z) = (axis[0] / n, axis[1] / n, axis[2] / n);
    let (s, c) = a.sin_cos();
    let t = 1.0 - c;
    Matrix4::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        0.,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        0.,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
        0.,
        0.,
        0.,
        0.,
        1.,
    )
}

/// Pulls `name="…"` out of an XML tag's text.
fn attr(tag: &str, name: &str) -> Option<String> {
    let start = tag.find(&format!("{name}=\""))? + name.len() + 2;
    let end = tag[start..].find('"')? + start;
    Some(tag[start..end].to_owned())
}

fn triple(s: &str) -> [f64; 3] {
    let v: Vec<f64> = s
        .split_whitespace()
        .map(|c| c.parse().expect("number"))
        .collect();
    [v[0], v[1], v[2]]
}

/// FK of a URDF file's joints in file order (parent before child in these files), read with
/// string searches, to `tool0`.
fn independent_fk(urdf: &str, q: &Joints) -> Matrix4<f64> {
    let mut t = Matrix4::identity();
    let mut k = 0;
    for block in urdf.split("<joint ").skip(1) {
        let block = &block[..block.find("</joint>").expect("closed joint")];
        let origin = &block[block.find("<origin").expect("origin")..];
        let xyz = triple(&attr(origin, "xyz").expect("xyz"));
        let rpy = triple(&attr(origin, "rpy").expect("rpy"));
        t = t * trans(xyz[0], xyz[1], xyz[2]) * rot_z(rpy[2]) * rot_y(rpy[1]) * rot_x(rpy[0]);
        if block.contains("type=\"revolute\"") {
            let axis = &block[block.find("<axis").expect("axis")..];
            t *= rodrigues(triple(&attr(axis, "xyz").expect("axis xyz")), q[k]);
            k += 1;
        }
        if block.contains("<child link=\"tool0\"") {
            break;
        }
    }
    assert_eq!(k, 6);
    t
}

#[test]
fn irb52_tool0_at_zero_joints_is_where_its_urdf_puts_it() {
    let urdf =
        std::fs::read_to_string(robots_dir().join("abb_irb52/irb52_7_145.urdf")).expect("urdf");
    let expected = independent_fk(&urdf, &[0.0; 6]);
    let m = model("irb52_7_145");
    let t = m.base_from_tool0(&[0.0; 6]);
    let p = t.translation.vector;
    for i in 0..3 {
        assert!(
            (p[i] - expected[(i, 3)]).abs() < 1e-12,
            "{p:?} vs {expected}"
        );
    }
    // z of tool0 along the base's x, as ROS-Industrial defines the flange.
    let z = t.rotation * Vector3::z();
    assert!(
        (z - Vector3::new(expected[(0, 2)], expected[(1, 2)], expected[(2, 2)])).norm() < 1e-12
    );
    assert!((z - Vector3::x()).norm() < 1e-12, "{z:?}");
}

#[test]
fn fk_matches_an_independent_computation_for_random_joints() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    for (name, file) in [
        ("irb52_7_145", "abb_irb52/irb52_7_145.urdf"),
        ("irb52_7_120", "abb_irb52/irb52_7_120.urdf"),
        ("irb4600_20_250", "abb_irb4600/irb4600_20_250.urdf"),
    ] {
        let urdf = std::fs::read_to_string(robots_dir().join(file)).expect("urdf");
        let m = model(name);
        for _ in 0..50 {
            let q: Joints = std::array::from_fn(|i| {
                rng.random_range(m.joints[i].lower_rad..m.joints[i].upper_rad)
            });
            let expected = independent_fk(&urdf, &q);
            let got = m.base_from_tool0(&q).to_homogeneous();
            assert!((got - expected).abs().max() < 1e-12, "{name} {q:?}");
        }
    }
}

#[test]
fn ur10e_fk_follows_its_dh_parameters() {
    // The README's DH table: d1 0.1807, a2 −0.6127, a3 −0.57155, d4 0.17415, d5 0.11985,
    // d6 0.11655; alpha π/2, 0, 0, π/2, −π/2, 0. Standard DH from the controller's base frame
    // to the flange.
    let d = [0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655];
    let a = [0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0];
    let alpha = [PI / 2.0, 0.0, 0.0, PI / 2.0, -PI / 2.0, 0.0];
    let m = model("ur10e");
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    for _ in 0..50 {
        let q: Joints = std::array::from_fn(|_| rng.random_range(-PI..PI));
        let mut t = Matrix4::identity();
        for i in 0..6 {
            t = t * rot_z(q[i]) * trans(0.0, 0.0, d[i]) * trans(a[i], 0.0, 0.0) * rot_x(alpha[i]);
        }
        let got = m.base_from_tool0(&q).to_homogeneous();
        // The YAML's origins carry ~1e-11 m of calibration rounding.
        assert!((got - t).abs().max() < 1e-9, "{q:?}\n{got}\n{t}");
    }
}

#[test]
fn abb_arms_are_opw_and_the_ur_is_numeric() {
    for name in MODELS {
        let m = model(name);
        let opw = matches!(Solver::for_model(&m), Solver::Opw(..));
        assert_eq!(opw, name != "ur10e", "{name}");
    }
}

#[test]
fn ik_round_trips_within_a_tenth_of_a_millimetre_and_a_hundredth_of_a_degree() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for name in MODELS {
        let m = model(name);
        let solver = Solver::for_model(&m);
        let mut found_original = 0;
        let trials = if name == "ur10e" { 30 } else { 100 };
        let mut solutions = 0;
        for _ in 0..trials {
            // Random joints within limits, away from the wrist singularity.
            let q: Joints = std::array::from_fn(|i| {
                let j = &m.joints[i];
                rng.random_range(j.lower_rad.max(-PI)..j.upper_rad.min(PI))
            });
            if q[4].sin().abs() < 0.1 {
                continue;
            }
            let target = m.base_from_tool0(&q);
            let all = ik::solve_all(&m, &solver, &target);
            assert!(!all.is_empty(), "{name}: no solution for {q:?}");
            solutions += all.len();
            for s in &all {
                let (p, r) = ik::pose_error(&m, s, &target);
                assert!(
                    p < 1e-4 && r < 0.01f64.to_radians(),
                    "{name}: {p} m {r} rad"
                );
            }
            let wrapped = ik::wrap(&q);
            if all.iter().any(|s| {
                s.iter()
                    .zip(&wrapped)
                    .all(|(a, b)| ((a - b + PI).rem_euclid(2.0 * PI) - PI).abs() < 1e-6)
            }) {
                found_original += 1;
            }
        }
        // The configuration the pose came from is among the solutions.
        assert!(
            found_original >= trials * 9 / 10,
            "{name}: {found_original}/{trials}"
        );
        // Several configurations per pose (up to 8).
        assert!(solutions >= trials * 3, "{name}: {solutions} solutions");
    }
}

fn stroke_from_joints(m: &RobotModel, qs: &[(f64, Joints)]) -> Vec<TimedPose> {
    qs.iter()
        .map(|(t_s, q)| TimedPose {
            t_s: *t_s,
            frame_from_tcp: m.base_from_tool0(q),
        })
        .collect()
}

fn cell(m: RobotModel) -> Cell {
    Cell {
        model: m,
        frame_from_base: Isometry3::identity(),
        flange_from_tcp: Isometry3::identity(),
    }
}

/// A sweep of joint 1 and 2 at 1 s per rad: slow, reachable, away from limits.
fn sweep(n: usize) -> Vec<(f64, Joints)> {
    (0..n)
        .map(|k| {
            let s = k as f64 / (n - 1) as f64;
            (
                s * 1.0,
                [-0.4 + 0.8 * s, 0.2 + 0.2 * s, -0.2, 0.3, 0.8 - 0.3 * s, 0.1],
            )
        })
        .collect()
}

#[test]
fn a_reachable_slow_stroke_is_ok_in_one_configuration() {
    for name in MODELS {
        let m = model(name);
        let stroke = stroke_from_joints(&m, &sweep(40));
        let report =
            check_path(&cell(m.clone()), &[stroke], &CheckOptions::default()).expect("check");
        assert!(report.summary.ok, "{name}: {:#?}", report.summary);
        let kept = report.summary.strokes[0].branch.expect("a branch");
        let mut prev: Option<Joints> = None;
        for t in &report.targets {
            let q = t.joints_rad.expect("joints");
            assert_eq!(
                branch(&m, &q),
                kept,
                "{name}: configuration changed in the stroke"
            );
            if let Some(p) = prev {
                let step = q
                    .iter()
                    .zip(&p)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(step < 0.1, "{name}: a joint jumped by {step} rad");
            }
            prev = Some(q);
            assert!(t.fk_error_mm.expect("fk") < 0.1 && t.fk_error_deg.expect("fk") < 0.01);
        }
    }
}

#[test]
fn a_stroke_beyond_reach_says_by_how_much() {
    let m = model("irb52_7_145");
    // OPW geometry from the URDF: shoulder 0.15 m out and 0.4865 m up, upper arm 0.7 m, forearm
    // to the wrist centre 0.6 m, wrist centre to flange 0.065 m: the wrist centre reaches 1.3 m
    // from the shoulder.
    let shoulder = Vector3::new(0.15, 0.0, 0.4865);
    let reach = 0.7 + 0.6;
    let mut stroke = Vec::new();
    for k in 0..10 {
        let beyond_m = 0.01 * k as f64; // 0 … 90 mm past the reach, pointing straight out
        let wrist = shoulder + Vector3::x() * (reach + beyond_m) + Vector3::new(0.0, 0.0, 0.0);
        let flange = wrist + Vector3::x() * 0.065;
        stroke.push(TimedPose {
            t_s: k as f64,
            frame_from_tcp: Isometry3::from_parts(
                Translation3::from(flange),
                UnitQuaternion::from_euler_angles(0.0, PI / 2.0, 0.0),
            ),
        });
    }
    let report = check_path(&cell(m), &[stroke], &CheckOptions::default()).expect("check");
    for (k, t) in report.targets.iter().enumerate().skip(1) {
        assert_eq!(t.verdict, Verdict::Unreachable, "target {k}: {t:?}");
        let mm = t.out_of_reach_mm.expect("distance");
        assert!((mm - 10.0 * k as f64).abs() < 0.01, "target {k}: {mm} mm");
    }
    let shift = report.summary.move_base_m.expect("a base move");
    assert!((shift[0] - 0.09).abs() < 1e-6 && shift[1].abs() < 1e-6 && shift[2].abs() < 1e-6);
    assert!((report.summary.max_out_of_reach_mm - 90.0).abs() < 0.01);
}

#[test]
fn a_wrist_turned_past_its_limit_is_a_joint_limit_by_the_right_angle() {
    let m = model("irb52_7_145");
    let limit = m.joints[4].upper_rad;
    // Joint 5 tilts from 90° to 12° past its limit.
    let qs: Vec<(f64, Joints)> = (0..=12)
        .map(|k| {
            let q5 = limit - 25f64.to_radians() + f64::from(k) * 3f64.to_radians();
            (f64::from(k), [0.1, 0.3, -0.3, 0.0, q5, 0.0])
        })
        .collect();
    let stroke = stroke_from_joints(&m, &qs);
    let report = check_path(&cell(m), &[stroke], &CheckOptions::default()).expect("check");
    for (k, t) in report.targets.iter().enumerate() {
        let past_deg = -25.0 + 3.0 * k as f64;
        if past_deg > 0.01 {
            assert_eq!(t.verdict, Verdict::JointLimit, "target {k}: {t:?}");
            assert_eq!(t.limit_joint, Some(5));
            let got = t.past_limit_deg.expect("degrees");
            assert!(
                (got - past_deg).abs() < 0.01,
                "target {k}: {got}° vs {past_deg}°"
            );
        } else if past_deg < -0.01 {
            assert_eq!(t.verdict, Verdict::Ok, "target {k}: {t:?}");
        }
    }
    assert!((report.summary.max_past_limit_deg - 11.0).abs() < 0.01);
}

#[test]
fn a_stroke_demonstrated_too_fast_says_how_much_slower() {
    for name in MODELS {
        let m = model(name);
        let v_limit = m.joints[0].velocity_rps;
        // Joint 1 at 2.5 times its speed limit, constant speed (no acceleration).
        let speed = 2.5 * v_limit;
        let qs: Vec<(f64, Joints)> = (0..20)
            .map(|k| {
                let t = 0.01 * f64::from(k);
                (t, [-0.3 + speed * t, 0.2, -0.2, 0.3, 0.8, 0.1])
            })
            .collect();
        let stroke = stroke_from_joints(&m, &qs);
        let report = check_path(&cell(m), &[stroke], &CheckOptions::default()).expect("check");
        for t in &report.targets {
            assert_eq!(t.verdict, Verdict::TooFast, "{name}: {t:?}");
            let pct = t.slow_down_pct.expect("slow-down");
            assert!((pct - 60.0).abs() < 0.01, "{name}: {pct} %");
        }
        assert!((report.summary.slow_down_pct - 60.0).abs() < 0.01);
        assert!(
            report
                .summary
                .suggestions
                .iter()
                .any(|s| s.contains("slow down by 60.0 %"))
        );
    }
}

#[test]
fn a_wrist_near_the_singularity_is_singular() {
    let m = model("irb4600_20_250");
    let qs: Vec<(f64, Joints)> = (0..10)
        .map(|k| {
            (
                f64::from(k),
                [0.1, 0.3, -0.3, 0.2, 0.5 - 0.05 * f64::from(k), 0.2],
            )
        })
        .collect();
    let stroke = stroke_from_joints(&m, &qs);
    let report = check_path(&cell(m), &[stroke], &CheckOptions::default()).expect("check");
    for (k, t) in report.targets.iter().enumerate() {
        let q5_deg = (0.5 - 0.05 * k as f64).to_degrees();
        let expected = if q5_deg < 5.0 {
            Verdict::Singular
        } else {
            Verdict::Ok
        };
        assert_eq!(t.verdict, expected, "target {k} at q5 {q5_deg}°: {t:?}");
    }
}

#[test]
fn unknown_robot_names_list_the_known_ones() {
    let err = catalog().model("irb9999").expect_err("unknown");
    let text = err.to_string();
    for name in MODELS {
        assert!(text.contains(name), "{text}");
    }
}

/// The smallest singular value of the Jacobian at `q` over that of the arm at `reference`:
/// near zero where the arm loses a direction of motion, whatever the margins say.
fn jacobian_drop(m: &RobotModel, q: &Joints, reference: &Joints) -> f64 {
    let smallest = |q: &Joints| {
        m.jacobian(q)
            .singular_values()
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
    };
    smallest(q) / smallest(reference)
}

/// The joints among `candidates` where `margin` is smallest.
fn argmin(candidates: impl Iterator<Item = Joints>, margin: impl Fn(&Joints) -> f64) -> Joints {
    candidates
        .min_by(|a, b| margin(a).total_cmp(&margin(b)))
        .expect("candidates")
}

#[test]
fn the_elbow_margin_vanishes_where_the_jacobian_loses_rank() {
    use boothcap_robot::config::margins;
    let regular = [0.1, 0.3, -0.6, 0.2, 0.8, 0.2];
    for name in MODELS {
        let m = model(name);
        // Joint 3 over a full turn in 0.05° steps: the elbow stretches out and folds back once
        // each.
        let sweep = (0..7200).map(|k| {
            let mut q = regular;
            q[2] = -PI + f64::from(k) * PI / 3600.0;
            q
        });
        let q = argmin(sweep, |q| margins(&m, q).elbow_rad);
        let at = margins(&m, &q);
        assert!(at.elbow_rad.to_degrees() < 0.05, "{name}: {at:?} at {q:?}");
        let drop = jacobian_drop(&m, &q, &regular);
        assert!(
            drop < 0.01,
            "{name}: Jacobian's smallest singular value only {drop} × regular"
        );
        // The elbow flag of the configuration flips there and nowhere near it.
        let nudged = |d_deg: f64| {
            let mut n = q;
            n[2] += d_deg.to_radians();
            branch(&m, &n).elbow_up
        };
        assert_ne!(
            nudged(-0.2),
            nudged(0.2),
            "{name}: elbow flag across the singularity"
        );
        assert_eq!(nudged(0.2), nudged(20.0), "{name}: elbow flag on one side");
        // 10° away from it the margin says 10° (the elbow angle moves with joint 3 one to one)
        // and the Jacobian has its rank back.
        let mut off = q;
        off[2] += 10f64.to_radians();
        let away = margins(&m, &off).elbow_rad.to_degrees();
        assert!((away - 10.0).abs() < 0.1, "{name}: {away}° 10° away");
        assert!(jacobian_drop(&m, &off, &regular) > 0.05, "{name}");
    }
}

#[test]
fn the_shoulder_margin_vanishes_where_the_jacobian_loses_rank() {
    use boothcap_robot::config::margins;
    let regular = [0.1, 0.3, -0.6, 0.2, 0.8, 0.2];
    for name in MODELS {
        let m = model(name);
        // Joints 2 and 3 over a grid: somewhere the wrist point passes over the base.
        let grid = (0..360).flat_map(|i| {
            (0..360).map(move |k| {
                let mut q = regular;
                q[1] = -PI + f64::from(i) * PI / 180.0;
                q[2] = -PI + f64::from(k) * PI / 180.0;
                q
            })
        });
        let coarse = argmin(grid, |q| margins(&m, q).shoulder_m);
        // Then ±1° around it in 0.01° steps.
        let fine = (0..200).flat_map(|i| {
            (0..200).map(move |k| {
                let mut q = coarse;
                q[1] += (f64::from(i) - 100.0).to_radians() / 100.0;
                q[2] += (f64::from(k) - 100.0).to_radians() / 100.0;
                q
            })
        });
        let q = argmin(fine, |q| margins(&m, q).shoulder_m);
        let at = margins(&m, &q);
        assert!(at.shoulder_m < 0.001, "{name}: {at:?} at {q:?}");
        assert!(
            at.elbow_rad.to_degrees() > 1.0,
            "{name}: also at the elbow: {at:?}"
        );
        let drop = jacobian_drop(&m, &q, &regular);
        assert!(
            drop < 0.01,
            "{name}: Jacobian's smallest singular value only {drop} × regular at {at:?}"
        );
        // The front flag of the configuration flips there (joint 2 swings the wrist point
        // across).
        let nudged = |d_deg: f64| {
            let mut n = q;
            n[1] += d_deg.to_radians();
            branch(&m, &n).front
        };
        assert_ne!(
            nudged(-0.2),
            nudged(0.2),
            "{name}: front flag across the singularity"
        );
        // The check calls it by its name, with a note and a suggestion.
        let qs: Vec<(f64, Joints)> = vec![(0.0, q)];
        let stroke = stroke_from_joints(&m, &qs);
        let report = check_path(&cell(m), &[stroke], &CheckOptions::default()).expect("check");
        let t = &report.targets[0];
        if t.verdict == Verdict::Singular {
            let note = t.note.as_deref().unwrap_or("");
            assert!(note.contains("shoulder singularity"), "{name}: {note}");
            assert!(
                report
                    .summary
                    .suggestions
                    .iter()
                    .any(|s| s.contains("shoulder singularity")),
                "{name}: {:?}",
                report.summary.suggestions
            );
            assert!(report.summary.min_shoulder_margin_mm.expect("margin") < 10.0);
        } else {
            // Past a joint limit or unreachable in the kept branch take precedence.
            assert!(
                matches!(t.verdict, Verdict::JointLimit | Verdict::Unreachable),
                "{name}: {t:?}"
            );
        }
    }
}

#[test]
fn a_stretched_arm_is_singular_and_named_so() {
    use boothcap_robot::config::margins;
    let m = model("irb4600_20_250");
    let regular = [0.1, 0.3, -0.6, 0.2, 0.8, 0.2];
    let sweep = (0..7200).map(|k| {
        let mut q = regular;
        q[2] = -PI + f64::from(k) * PI / 3600.0;
        q
    });
    let stretched = argmin(sweep.filter(|q| m.within_limits(q)), |q| {
        margins(&m, q).elbow_rad
    });
    // Approach the stretched arm in 1° steps from 10.5° away.
    let qs: Vec<(f64, Joints)> = (0..=10)
        .map(|k| {
            let mut q = stretched;
            // Up to half a degree short of it: at the singularity itself the branch is moot.
            q[2] -= (f64::from(10 - k) + 0.5).to_radians();
            (f64::from(k), q)
        })
        .collect();
    let stroke = stroke_from_joints(&m, &qs);
    let report = check_path(&cell(m), &[stroke], &CheckOptions::default()).expect("check");
    for t in &report.targets {
        let margin = t.elbow_margin_deg.expect("margin");
        if margin < 4.9 {
            assert_eq!(t.verdict, Verdict::Singular, "{t:?}");
            let note = t.note.as_deref().unwrap_or("");
            assert!(note.contains("elbow singularity"), "{note}");
        } else if margin > 5.1 {
            assert_eq!(t.verdict, Verdict::Ok, "{t:?}");
        }
    }
    assert!(report.summary.counts.singular >= 4, "{:?}", report.summary);
    assert!(
        report
            .summary
            .suggestions
            .iter()
            .any(|s| s.contains("elbow singularity")),
        "{:?}",
        report.summary.suggestions
    );
}
