//! The path check: can this robot, on this base, holding this gun, follow a demonstrated path
//! at the demonstrated timing? One configuration is kept per stroke; every target gets a
//! verdict with the amount it fails by, and the summary says what would fix it.

use std::collections::BTreeSet;

use boothcap_geometry::math::{Isometry3, Vector3};
use serde::Serialize;

use crate::RobotError;
use crate::config::{ArmConfig, Branch, Margins, arm_config, branch, margins};
use crate::ik::{self, Solver};
use crate::model::{DOF, Joints, RobotModel};

/// Joint speeds are measured over half, and accelerations over this time base, seconds: a robot blends its moves
/// through zones over about this long, so frame-to-frame jitter of a demonstration is not
/// taken for acceleration.
pub const ACCEL_WINDOW_S: f64 = 0.2;

/// The robot cell: the model, where its base is and what it holds.
#[derive(Clone, Debug)]
pub struct Cell {
    pub model: RobotModel,
    /// The robot's base in the path's frame (the session's robot or booth frame).
    pub frame_from_base: Isometry3<f64>,
    /// The gun's TCP in the flange (`tool0`) frame.
    pub flange_from_tcp: Isometry3<f64>,
}

/// One demonstrated target: the TCP's pose in the path's frame at `t_s`.
#[derive(Clone, Copy, Debug)]
pub struct TimedPose {
    pub t_s: f64,
    pub frame_from_tcp: Isometry3<f64>,
}

/// A stroke: targets the robot moves through without a break, in time order.
pub type Stroke = Vec<TimedPose>;

/// Thresholds of the check.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckOptions {
    /// A target whose joint 5 is closer than this to 0 (or ±180°) is singular. Default 5°.
    pub wrist_margin_rad: f64,
    /// A target whose lower arm and forearm are closer than this to in line (stretched out or
    /// folded back, seen along axis 2) is singular. Default 5°.
    pub elbow_margin_rad: f64,
    /// A target whose wrist point is closer than this to the plane through axis 1 parallel to
    /// axis 2 (over the base) is singular. Default 0.05 m.
    pub shoulder_margin_m: f64,
    /// The joints used before the first stroke (the robot's home): the first configuration is
    /// the one nearest it. Default all zero.
    pub home_rad: Joints,
}

impl Default for CheckOptions {
    fn default() -> Self {
        Self {
            wrist_margin_rad: 5f64.to_radians(),
            elbow_margin_rad: 5f64.to_radians(),
            shoulder_margin_m: 0.05,
            home_rad: [0.0; DOF],
        }
    }
}

/// A target's verdict, worst first when several apply.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Ok,
    TooFast,
    Singular,
    JointLimit,
    Unreachable,
}

/// One target's result.
#[derive(Clone, Debug, Serialize)]
pub struct TargetReport {
    pub t_s: f64,
    pub stroke: usize,
    /// The TCP in the robot base frame: x, y, z (m), qw, qx, qy, qz.
    pub pose: [f64; 7],
    /// `tool0` (the flange) in the robot base frame, the same way.
    pub flange_pose: [f64; 7],
    /// The kept configuration's joints; null when the stroke's configuration has none here.
    pub joints_rad: Option<Joints>,
    pub verdict: Verdict,
    pub config: Option<ArmConfig>,
    /// Distance of the FK of `joints_rad` from the flange pose, mm and degrees.
    pub fk_error_mm: Option<f64>,
    pub fk_error_deg: Option<f64>,
    /// How far the target is outside the arm's reach, mm (unreachable only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out_of_reach_mm: Option<f64>,
    /// Degrees past the limit and the joint (1-based) (joint_limit only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub past_limit_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub limit_joint: Option<usize>,
    /// Joint 5's distance from the wrist singularity, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrist_margin_deg: Option<f64>,
    /// The elbow's angle from stretched out or folded back, degrees.
    pub elbow_margin_deg: Option<f64>,
    /// The wrist point's distance from the shoulder singularity, mm.
    pub shoulder_margin_mm: Option<f64>,
    /// The largest joint speed (or √acceleration) over its limit reaching this target; > 1 is
    /// too fast.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed_ratio: Option<f64>,
    /// How much slower the demonstration must be played for this target, % (too_fast only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub slow_down_pct: Option<f64>,
    /// Why, in words, when not ok.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The TCP's position in the path's frame, m (only with [`add_links`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tcp_m: Option<[f64; 3]>,
    /// The arm at `joints_rad` in the path's frame, m: the base, joints 1 to 6, the flange,
    /// the TCP ([`Cell::link_points_m`]; only with [`add_links`], and only where there are
    /// joints).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub links_m: Option<Vec<[f64; 3]>>,
}

/// One stroke's kept configuration.
#[derive(Clone, Debug, Serialize)]
pub struct StrokeSummary {
    pub index: usize,
    pub from_s: f64,
    pub to_s: f64,
    pub targets: usize,
    pub failed: usize,
    /// The branch kept along the stroke (null when no target of it is reachable).
    pub branch: Option<Branch>,
    pub branch_label: Option<String>,
}

/// The whole check.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub ok: bool,
    pub targets: usize,
    pub counts: VerdictCounts,
    pub strokes: Vec<StrokeSummary>,
    pub max_out_of_reach_mm: f64,
    pub max_past_limit_deg: f64,
    pub min_wrist_margin_deg: Option<f64>,
    pub min_elbow_margin_deg: Option<f64>,
    pub min_shoulder_margin_mm: Option<f64>,
    pub max_speed_ratio: f64,
    /// Slow the whole path down by this much for every target to be within the joints' speed
    /// and acceleration limits, %.
    pub slow_down_pct: f64,
    /// Moving the robot base by this vector (path frame, m) puts the farthest unreachable
    /// target on the edge of the reach (a hint: other targets may move out).
    pub move_base_m: Option<[f64; 3]>,
    pub max_fk_error_mm: f64,
    pub max_fk_error_deg: f64,
    /// Suggested fixes, in words.
    pub suggestions: Vec<String>,
}

/// Targets per verdict.
#[derive(Clone, Debug, Default, Serialize)]
pub struct VerdictCounts {
    pub ok: usize,
    pub unreachable: usize,
    pub joint_limit: usize,
    pub singular: usize,
    pub too_fast: usize,
}

/// The report: `{"robot", "base", "tcp", "targets", "summary"}`.
#[derive(Clone, Debug, Serialize)]
pub struct CheckReport {
    pub robot: String,
    /// The cell's `frame_from_base` (the robot base in the path's frame): x, y, z (m), qw, qx,
    /// qy, qz.
    pub base: [f64; 7],
    /// The cell's `flange_from_tcp` (the gun's TCP in the flange frame), the same way.
    pub tcp: [f64; 7],
    pub targets: Vec<TargetReport>,
    pub summary: Summary,
}

impl Cell {
    /// The arm at `q` as points in the path's frame, m: the base's origin, each joint's frame
    /// origin (joints 1 to 6), the flange (`tool0`) and the TCP; what a drawing of the robot's
    /// links joins, from the model's own forward kinematics.
    pub fn link_points_m(&self, q: &Joints) -> Vec<[f64; 3]> {
        let frames = self.model.joint_frames(q);
        let frame_from_tcp = self.frame_from_base * frames[frames.len() - 1] * self.flange_from_tcp;
        let point = |t: &Isometry3<f64>| {
            let p = t.translation.vector;
            [p.x, p.y, p.z]
        };
        std::iter::once(self.frame_from_base)
            .chain(frames.iter().map(|f| self.frame_from_base * f))
            .chain(std::iter::once(frame_from_tcp))
            .map(|t| point(&t))
            .collect()
    }
}

/// Adds to every target of `report` (checked on `cell`) its TCP position and the arm's link
/// points at its joints, both in the path's frame, for drawing the robot along the path.
pub fn add_links(cell: &Cell, report: &mut CheckReport) {
    for t in &mut report.targets {
        let tcp = cell
            .frame_from_base
            .transform_point(&nalgebra::Point3::new(t.pose[0], t.pose[1], t.pose[2]));
        t.tcp_m = Some([tcp.x, tcp.y, tcp.z]);
        t.links_m = t.joints_rad.map(|q| cell.link_points_m(&q));
    }
}

/// A pose as the reports write it: x, y, z (m), qw, qx, qy, qz.
pub fn pose7(t: &Isometry3<f64>) -> [f64; 7] {
    let p = t.translation.vector;
    let q = t.rotation;
    [p.x, p.y, p.z, q.w, q.i, q.j, q.k]
}

fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

/// The candidate solutions of one target, for a branch, given the previous joints.
struct Solutions<'a> {
    model: &'a RobotModel,
    solver: &'a Solver,
    target: Isometry3<f64>,
    all: Option<Vec<Joints>>,
}

impl Solutions<'_> {
    fn all(&mut self) -> &[Joints] {
        if self.all.is_none() {
            self.all = Some(ik::solve_all(self.model, self.solver, &self.target));
        }
        self.all.as_deref().unwrap_or(&[])
    }

    /// The solution on `b` nearest `previous` (turns chosen within the limits where possible);
    /// ranked by how far it leaves a limit, then by distance.
    fn on_branch(&mut self, b: Branch, previous: &Joints) -> Option<Joints> {
        // A numeric arm first tries to continue from the previous joints.
        if matches!(self.solver, Solver::Numeric)
            && let Some(q) = ik::newton(self.model, &self.target, previous, 30)
            && branch(self.model, &q) == b
            && self
                .model
                .within_limits(&ik::unwrap_near(self.model, &q, previous))
        {
            let (p, r) = ik::pose_error(self.model, &q, &self.target);
            if p <= ik::MAX_POSITION_ERROR_M && r <= ik::MAX_ROTATION_ERROR_RAD {
                return Some(ik::unwrap_near(self.model, &q, previous));
            }
        }
        let model = self.model;
        let mut best: Option<(f64, f64, Joints)> = None;
        for q in self.all() {
            if branch(model, q) != b {
                continue;
            }
            let q = ik::unwrap_near(model, q, previous);
            let key = (model.worst_limit(&q).1, joint_distance(&q, previous));
            if best.is_none_or(|(e, d, _)| key.0 < e - 1e-12 || (key.0 <= e + 1e-12 && key.1 < d)) {
                best = Some((key.0, key.1, q));
            }
        }
        best.map(|(_, _, q)| q)
    }
}

/// Checks `strokes` against `cell`.
pub fn check_path(
    cell: &Cell,
    strokes: &[Stroke],
    options: &CheckOptions,
) -> Result<CheckReport, RobotError> {
    let model = &cell.model;
    let solver = Solver::for_model(model);
    let base_from_frame = cell.frame_from_base.inverse();
    let tcp_from_flange = cell.flange_from_tcp.inverse();
    for s in strokes {
        for w in s.windows(2) {
            if w[1].t_s.partial_cmp(&w[0].t_s) != Some(std::cmp::Ordering::Greater) {
                return Err(RobotError::BadInput(format!(
                    "target times must increase within a stroke ({} s then {} s)",
                    w[0].t_s, w[1].t_s
                )));
            }
        }
    }
    let mut targets = Vec::new();
    let mut stroke_summaries = Vec::new();
    let mut previous_end = options.home_rad;
    let mut move_base: Option<(f64, Vector3<f64>)> = None;
    for (index, stroke) in strokes.iter().enumerate() {
        let base_from_tcp: Vec<Isometry3<f64>> = stroke
            .iter()
            .map(|t| base_from_frame * t.frame_from_tcp)
            .collect();
        let flanges: Vec<Isometry3<f64>> =
            base_from_tcp.iter().map(|t| t * tcp_from_flange).collect();
        let mut sols: Vec<Solutions> = flanges
            .iter()
            .map(|f| Solutions {
                model,
                solver: &solver,
                target: *f,
                all: None,
            })
            .collect();
        // The branches on offer: those of the first target's solutions, and of any target's
        // when the first has none.
        let mut branches: BTreeSet<Branch> = BTreeSet::new();
        for s in sols.iter_mut() {
            let found: Vec<Branch> = s.all().iter().map(|q| branch(model, q)).collect();
            branches.extend(found);
            if !branches.is_empty() {
                break;
            }
        }
        // Follow each branch along the stroke; keep the one with the fewest targets it cannot
        // reach within limits, then the least joint travel from the previous stroke's end.
        let mut best: Option<(usize, f64, Branch, Vec<Option<Joints>>)> = None;
        for &b in &branches {
            let mut prev = previous_end;
            let mut path = Vec::with_capacity(stroke.len());
            let mut failed = 0;
            let mut travel = 0.0;
            for s in sols.iter_mut() {
                let q = s.on_branch(b, &prev);
                match q {
                    Some(q) => {
                        if !model.within_limits(&q) {
                            failed += 1;
                        }
                        travel += joint_distance(&q, &prev);
                        prev = q;
                    }
                    None => failed += 1,
                }
                path.push(q);
            }
            let better = best
                .as_ref()
                .is_none_or(|(f, t, _, _)| failed < *f || (failed == *f && travel < *t));
            if better {
                best = Some((failed, travel, b, path));
            }
        }
        let (kept, joints) = match best {
            Some((_, _, b, path)) => (Some(b), path),
            None => (None, vec![None; stroke.len()]),
        };
        if let Some(last) = joints.iter().rev().flatten().next() {
            previous_end = *last;
        }
        // Speeds and accelerations along the stroke, from the demonstrated times.
        let n = stroke.len();
        let mut ratio = vec![0.0f64; n];
        // Speeds and accelerations over a time base a robot's path blending spans, not between
        // two frames: joint velocities as central differences over ±ACCEL_WINDOW_S / 2,
        // differenced again over ±ACCEL_WINDOW_S.
        let times: Vec<f64> = stroke.iter().map(|t| t.t_s).collect();
        let span = |i: usize, half: f64| {
            let lo = times.partition_point(|t| *t < times[i] - half).min(i);
            let hi = times
                .partition_point(|t| *t <= times[i] + half)
                .saturating_sub(1)
                .max(i);
            (lo, hi)
        };
        let smooth_velocity: Vec<Option<[f64; DOF]>> = (0..n)
            .map(|i| {
                let (lo, hi) = span(i, 0.5 * ACCEL_WINDOW_S);
                let (a, b) = (joints[lo]?, joints[hi]?);
                let dt = times[hi] - times[lo];
                (hi > lo).then(|| std::array::from_fn(|j| (b[j] - a[j]) / dt))
            })
            .collect();
        for i in 0..n {
            if let Some(v) = smooth_velocity[i] {
                for (vj, joint) in v.iter().zip(&model.joints) {
                    ratio[i] = ratio[i].max(vj.abs() / joint.velocity_rps);
                }
            }
            let (lo, hi) = span(i, ACCEL_WINDOW_S);
            if let (true, Some(v0), Some(v1)) = (hi > lo, smooth_velocity[lo], smooth_velocity[hi])
            {
                let dt = times[hi] - times[lo];
                for j in 0..DOF {
                    let a = ((v1[j] - v0[j]) / dt).abs();
                    ratio[i] = ratio[i].max((a / model.joints[j].acceleration_rps2).sqrt());
                }
            }
        }

        let mut failed = 0;
        for i in 0..n {
            let flange = flanges[i];
            let mut report = TargetReport {
                t_s: stroke[i].t_s,
                stroke: index,
                pose: pose7(&base_from_tcp[i]),
                flange_pose: pose7(&flange),
                joints_rad: joints[i],
                verdict: Verdict::Ok,
                config: joints[i].map(|q| arm_config(model, &q)),
                fk_error_mm: None,
                fk_error_deg: None,
                out_of_reach_mm: None,
                past_limit_deg: None,
                limit_joint: None,
                wrist_margin_deg: None,
                elbow_margin_deg: None,
                shoulder_margin_mm: None,
                speed_ratio: Some(ratio[i]),
                slow_down_pct: None,
                note: None,
                tcp_m: None,
                links_m: None,
            };
            match joints[i] {
                None => {
                    report.verdict = Verdict::Unreachable;
                    let (gap, shift) = match &solver {
                        Solver::Opw(g, _) => g.reach_gap(&flange),
                        Solver::Numeric => {
                            if sols[i].all().is_empty() {
                                ik::numeric_reach_gap(model, &flange)
                            } else {
                                (0.0, Vector3::zeros())
                            }
                        }
                    };
                    report.out_of_reach_mm = Some(gap * 1e3);
                    report.note = Some(if gap > 0.0 {
                        format!("{:.1} mm out of the arm's reach", gap * 1e3)
                    } else if sols[i].all().is_empty() {
                        "no solution with this orientation".to_owned()
                    } else {
                        let others: BTreeSet<String> = sols[i]
                            .all()
                            .iter()
                            .map(|q| branch(model, q).label())
                            .collect();
                        format!(
                            "reachable only in another configuration ({}) than the stroke's",
                            others.into_iter().collect::<Vec<_>>().join(", ")
                        )
                    });
                    if gap > 0.0 && move_base.is_none_or(|(g, _)| gap > g) {
                        move_base = Some((gap, cell.frame_from_base.rotation * shift));
                    }
                }
                Some(q) => {
                    let (p, r) = ik::pose_error(model, &q, &flange);
                    report.fk_error_mm = Some(p * 1e3);
                    report.fk_error_deg = Some(r.to_degrees());
                    let margin = margins(model, &q);
                    report.wrist_margin_deg = Some(margin.wrist_rad.to_degrees());
                    report.elbow_margin_deg = Some(margin.elbow_rad.to_degrees());
                    report.shoulder_margin_mm = Some(margin.shoulder_m * 1e3);
                    let singular = singularities(&margin, options);
                    let (joint, excess) = model.worst_limit(&q);
                    if excess > 0.0 {
                        report.verdict = Verdict::JointLimit;
                        report.past_limit_deg = Some(excess.to_degrees());
                        report.limit_joint = Some(joint + 1);
                        report.note = Some(format!(
                            "joint {} ({}) {:.2}° past its limit",
                            joint + 1,
                            model.joints[joint].name,
                            excess.to_degrees()
                        ));
                    } else if !singular.is_empty() {
                        report.verdict = Verdict::Singular;
                        report.note = Some(singular.join("; "));
                    } else if ratio[i] > 1.0 {
                        report.verdict = Verdict::TooFast;
                        let pct = (1.0 - 1.0 / ratio[i]) * 100.0;
                        report.slow_down_pct = Some(pct);
                        report.note = Some(format!(
                            "the joints would need {:.0} % of their speed or acceleration \
                             limit: slow down by {pct:.1} %",
                            ratio[i] * 100.0
                        ));
                    }
                }
            }
            if report.verdict != Verdict::Ok {
                failed += 1;
            }
            targets.push(report);
        }
        stroke_summaries.push(StrokeSummary {
            index,
            from_s: stroke.first().map_or(0.0, |t| t.t_s),
            to_s: stroke.last().map_or(0.0, |t| t.t_s),
            targets: n,
            failed,
            branch: kept,
            branch_label: kept.map(|b| b.label()),
        });
    }
    let mut report = summarise(&model.name, targets, stroke_summaries, move_base);
    report.base = pose7(&cell.frame_from_base);
    report.tcp = pose7(&cell.flange_from_tcp);
    Ok(report)
}

/// What a note names each singularity by (the summary counts them by it).
const WRIST: &str = "wrist singularity";
const ELBOW: &str = "elbow singularity";
const SHOULDER: &str = "shoulder singularity";

/// The singularities `margin` is within the options' thresholds of, as notes.
fn singularities(margin: &Margins, options: &CheckOptions) -> Vec<String> {
    let mut out = Vec::new();
    if margin.wrist_rad < options.wrist_margin_rad {
        out.push(format!(
            "joint 5 {:.2}° from the {WRIST} (margin {:.1}°)",
            margin.wrist_rad.to_degrees(),
            options.wrist_margin_rad.to_degrees()
        ));
    }
    if margin.elbow_rad < options.elbow_margin_rad {
        out.push(format!(
            "the arm {:.2}° from stretched out or folded back, the {ELBOW} (margin {:.1}°)",
            margin.elbow_rad.to_degrees(),
            options.elbow_margin_rad.to_degrees()
        ));
    }
    if margin.shoulder_m < options.shoulder_margin_m {
        out.push(format!(
            "the wrist {:.0} mm from over the base, the {SHOULDER} (margin {:.0} mm)",
            margin.shoulder_m * 1e3,
            options.shoulder_margin_m * 1e3
        ));
    }
    out
}

fn summarise(
    robot: &str,
    targets: Vec<TargetReport>,
    strokes: Vec<StrokeSummary>,
    move_base: Option<(f64, Vector3<f64>)>,
) -> CheckReport {
    let mut counts = VerdictCounts::default();
    let mut max_reach = 0.0f64;
    let mut max_limit = 0.0f64;
    let mut min_margin: Option<f64> = None;
    let mut max_ratio = 0.0f64;
    let mut max_fk_mm = 0.0f64;
    let mut max_fk_deg = 0.0f64;
    let mut singular_worst: Option<f64> = None;
    let mut min_elbow: Option<f64> = None;
    let mut min_shoulder: Option<f64> = None;
    let (mut near_wrist, mut near_elbow, mut near_shoulder) = (0, 0, 0);
    for t in &targets {
        match t.verdict {
            Verdict::Ok => counts.ok += 1,
            Verdict::Unreachable => counts.unreachable += 1,
            Verdict::JointLimit => counts.joint_limit += 1,
            Verdict::Singular => counts.singular += 1,
            Verdict::TooFast => counts.too_fast += 1,
        }
        max_reach = max_reach.max(t.out_of_reach_mm.unwrap_or(0.0));
        max_limit = max_limit.max(t.past_limit_deg.unwrap_or(0.0));
        let singular = t.verdict == Verdict::Singular;
        let note = t.note.as_deref().unwrap_or("");
        if let Some(m) = t.wrist_margin_deg {
            min_margin = Some(min_margin.map_or(m, |x: f64| x.min(m)));
            if singular && note.contains(WRIST) {
                near_wrist += 1;
                singular_worst = Some(singular_worst.map_or(m, |x: f64| x.min(m)));
            }
        }
        if let Some(m) = t.elbow_margin_deg {
            min_elbow = Some(min_elbow.map_or(m, |x: f64| x.min(m)));
            near_elbow += usize::from(singular && note.contains(ELBOW));
        }
        if let Some(m) = t.shoulder_margin_mm {
            min_shoulder = Some(min_shoulder.map_or(m, |x: f64| x.min(m)));
            near_shoulder += usize::from(singular && note.contains(SHOULDER));
        }
        max_ratio = max_ratio.max(t.speed_ratio.unwrap_or(0.0));
        max_fk_mm = max_fk_mm.max(t.fk_error_mm.unwrap_or(0.0));
        max_fk_deg = max_fk_deg.max(t.fk_error_deg.unwrap_or(0.0));
    }
    let slow_down_pct = if max_ratio > 1.0 {
        (1.0 - 1.0 / max_ratio) * 100.0
    } else {
        0.0
    };
    let mut suggestions = Vec::new();
    if let Some((gap, v)) = move_base {
        suggestions.push(format!(
            "{} target(s) out of reach, the farthest by {:.0} mm: move the robot base by \
             ({:.3}, {:.3}, {:.3}) m",
            counts.unreachable,
            gap * 1e3,
            v.x,
            v.y,
            v.z
        ));
    } else if counts.unreachable > 0 {
        suggestions.push(format!(
            "{} target(s) not reachable in the stroke's configuration: split the stroke or \
             turn the gun",
            counts.unreachable
        ));
    }
    if counts.joint_limit > 0 {
        suggestions.push(format!(
            "{} target(s) past a joint limit, by up to {max_limit:.1}°: turn the gun about its \
             axis, or move or turn the base",
            counts.joint_limit
        ));
    }
    if let Some(m) = singular_worst {
        suggestions.push(format!(
            "{near_wrist} target(s) near the wrist singularity (joint 5 down to {m:.2}°): tilt \
             the gun a few degrees or move the base sideways"
        ));
    }
    if near_elbow > 0 {
        suggestions.push(format!(
            "{near_elbow} target(s) near the elbow singularity (the arm stretched out or folded \
             back, down to {:.2}°): move the base towards or away from the part",
            min_elbow.unwrap_or(0.0)
        ));
    }
    if near_shoulder > 0 {
        suggestions.push(format!(
            "{near_shoulder} target(s) near the shoulder singularity (the wrist over the base, \
             down to {:.0} mm): move the base sideways so the path does not pass over it",
            min_shoulder.unwrap_or(0.0)
        ));
    }
    if counts.too_fast > 0 {
        suggestions.push(format!(
            "{} target(s) faster than the joints allow: slow down by {slow_down_pct:.1} %",
            counts.too_fast
        ));
    }
    let ok = counts.ok == targets.len();
    CheckReport {
        robot: robot.to_owned(),
        base: pose7(&Isometry3::identity()),
        tcp: pose7(&Isometry3::identity()),
        summary: Summary {
            ok,
            targets: targets.len(),
            counts,
            strokes,
            max_out_of_reach_mm: max_reach,
            max_past_limit_deg: max_limit,
            min_wrist_margin_deg: min_margin,
            min_elbow_margin_deg: min_elbow,
            min_shoulder_margin_mm: min_shoulder,
            max_speed_ratio: max_ratio,
            slow_down_pct,
            move_base_m: move_base.map(|(_, v)| [v.x, v.y, v.z]),
            max_fk_error_mm: max_fk_mm,
            max_fk_error_deg: max_fk_deg,
            suggestions,
        },
        targets,
    }
}

/// The mean orientation of the samples within `half_window_s` of `t_s` (quaternions sign-aligned
/// to the nearest one, averaged and normalised): demonstrated tool orientations are noisy at
/// the frame rate (a marker triangle a dozen centimetres across turns by a degree with a
/// millimetre of noise), and a robot told to follow that noise would shake its wrist. `None`
/// when no sample is in the window. `samples` must be in time order.
pub fn mean_orientation(
    samples: &[(f64, boothcap_geometry::math::UnitQuaternion<f64>)],
    t_s: f64,
    half_window_s: f64,
) -> Option<boothcap_geometry::math::UnitQuaternion<f64>> {
    let from = samples.partition_point(|(t, _)| *t < t_s - half_window_s);
    let to = samples.partition_point(|(t, _)| *t <= t_s + half_window_s);
    let window = samples.get(from..to)?;
    let nearest = window
        .iter()
        .min_by(|a, b| (a.0 - t_s).abs().total_cmp(&(b.0 - t_s).abs()))?
        .1;
    let mut sum = nalgebra::Vector4::zeros();
    for (_, q) in window {
        let v = q.coords;
        sum += if v.dot(&nearest.coords) < 0.0 { -v } else { v };
    }
    (sum.norm() > 1e-12).then(|| {
        boothcap_geometry::math::UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(sum))
    })
}
