//! Rigid bodies (tools): a tool defined by three or more markers in its own frame and a TCP
//! offset, its 6-DOF pose per time step from the fused marker positions (weighted Umeyama),
//! pivot calibration of the TCP, and [`RigidBodies`], the post-stage that adds one fused sample
//! per tool to each grid tick's samples.
//!
//! The tool frame of a definition made from observed positions ([`ToolDefinition::from_observed`]):
//! origin at the markers' centroid; z the normal of their best-fit plane, on the side from
//! which the first three markers run counter-clockwise; x towards the first marker, in that
//! plane; y = z × x.

use std::collections::{BTreeMap, HashMap};

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use thiserror::Error;

use crate::fusion::FusedSample;
use crate::math::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use crate::rigid::umeyama_weighted;

/// Markers a tool needs, and a pose needs at a time step.
pub const MIN_MARKERS: usize = 3;
/// The markers must stand at least this far off their best-fit line (RMS), metres.
pub const MIN_OFF_LINE_M: f64 = 0.005;
/// Weight of a marker the fuser only predicted at a tick (not seen), against 1 for a seen one.
pub const PREDICTED_WEIGHT: f64 = 0.1;
/// Poses a pivot calibration needs.
pub const PIVOT_MIN_POSES: usize = 10;
/// How much the poses of a pivot calibration must turn in their least-turned direction (see
/// [`pivot_calibration`]), degrees.
pub const PIVOT_MIN_TURN_DEG: f64 = 6.0;

/// Why a tool could not be defined, posed or pivot-calibrated; each names the bad input.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum RigidBodyError {
    #[error("markers: a tool needs at least {need} markers, got {got}")]
    TooFewMarkers { need: usize, got: usize },
    #[error("markers: {0:?} is listed twice")]
    DuplicateMarker(String),
    #[error("markers: `{0}` is not a valid marker name")]
    BadName(String),
    #[error("{0}: not a finite number")]
    NotFinite(String),
    #[error(
        "markers: the markers lie on one line (or at one place): {off_line_mm:.1} mm off their \
         line, need {need_mm:.1} mm"
    )]
    Collinear { off_line_mm: f64, need_mm: f64 },
    #[error("spray axis: the tool has no marker {name:?}; its markers are {known}")]
    UnknownMarker { name: String, known: String },
    #[error("spray axis: from and to are the same marker {0:?}")]
    SameMarker(String),
    #[error("pivot: need at least {need} poses, got {got}")]
    TooFewPoses { need: usize, got: usize },
    #[error(
        "pivot: the tool turned too little ({turn_deg:.1}° in its least-turned direction, need \
         {need_deg:.1}°): turn it about its tip in two directions"
    )]
    TooLittleTurn { turn_deg: f64, need_deg: f64 },
    #[error("pivot: the least-squares solve failed")]
    Solve,
}

/// One marker of a tool, in the tool frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ToolMarker {
    pub marker: String,
    pub tool_m: Point3<f64>,
}

/// A tool: its markers in its own frame and its TCP (the gun's nozzle tip) in that frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ToolDefinition {
    pub name: String,
    pub markers: Vec<ToolMarker>,
    pub tcp_tool_m: Vector3<f64>,
    /// RMS of the pivot calibration that gave `tcp_tool_m`, metres (`None`: entered by hand).
    pub pivot_rms_m: Option<f64>,
    /// The TCP frame's orientation in the tool frame: its z is the spray axis, as robot tool
    /// conventions have it (identity: the spray axis is the tool frame's z, the markers' normal).
    /// Tool samples carry `booth_from_tool.rotation * tool_from_tcp`, the gun's TCP orientation.
    pub tool_from_tcp: UnitQuaternion<f64>,
}

/// How a tool's TCP frame is turned from its tool frame (its z is the spray axis).
#[derive(Clone, Debug, PartialEq)]
pub enum TcpOrientation {
    /// Not turned: the spray axis is the tool frame's z.
    Identity,
    /// `tool_from_tcp` as given.
    Rotation(UnitQuaternion<f64>),
    /// z turned onto this direction of the tool frame by the smallest rotation.
    SprayAxis(Vector3<f64>),
    /// z turned onto the direction from marker `from` to marker `to` (the gun's marker
    /// geometry), by the smallest rotation.
    MarkerAxis { from: String, to: String },
}

/// The TCP orientation whose z is `spray_axis_tool` (any length), turned from the tool frame by
/// the smallest rotation; `None` for a zero or non-finite axis.
pub fn tcp_rotation_from_spray_axis(spray_axis_tool: Vector3<f64>) -> Option<UnitQuaternion<f64>> {
    let n = spray_axis_tool.norm();
    if !n.is_finite() || n < 1e-9 {
        return None;
    }
    let axis = spray_axis_tool / n;
    // Opposite to z: a half turn about x (rotation_between has no unique answer there).
    UnitQuaternion::rotation_between(&Vector3::z(), &axis).or_else(|| {
        Some(UnitQuaternion::from_axis_angle(
            &Vector3::x_axis(),
            std::f64::consts::PI,
        ))
    })
}

/// The RMS distance of points from their best-fit line, and the eigen-decomposition of their
/// scatter about the centroid (eigenvalues per point).
fn scatter(points: &[Point3<f64>]) -> (Vector3<f64>, SymmetricEigen<f64, nalgebra::U3>) {
    let n = points.len().max(1) as f64;
    let centroid = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - centroid;
        cov += d * d.transpose();
    }
    (centroid, SymmetricEigen::new(cov / n))
}

/// RMS distance of points from their best-fit line, metres.
fn off_line_m(points: &[Point3<f64>]) -> f64 {
    let (_, eig) = scatter(points);
    let mut v: Vec<f64> = eig.eigenvalues.iter().copied().collect();
    v.sort_by(f64::total_cmp);
    (v[0].max(0.0) + v[1].max(0.0)).sqrt()
}

impl ToolDefinition {
    /// A tool from markers given in its frame (by hand, or from a file).
    pub fn new(
        name: impl Into<String>,
        markers: Vec<ToolMarker>,
        tcp_tool_m: Vector3<f64>,
    ) -> Result<Self, RigidBodyError> {
        if markers.len() < MIN_MARKERS {
            return Err(RigidBodyError::TooFewMarkers {
                need: MIN_MARKERS,
                got: markers.len(),
            });
        }
        for (i, m) in markers.iter().enumerate() {
            if m.marker.is_empty()
                || m.marker.len() > 64
                || !m
                    .marker
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
            {
                return Err(RigidBodyError::BadName(m.marker.clone()));
            }
            if markers[..i].iter().any(|o| o.marker == m.marker) {
                return Err(RigidBodyError::DuplicateMarker(m.marker.clone()));
            }
            if !m.tool_m.coords.iter().all(|v| v.is_finite()) {
                return Err(RigidBodyError::NotFinite(format!("markers[{i}].tool_m")));
            }
        }
        if !tcp_tool_m.iter().all(|v| v.is_finite()) {
            return Err(RigidBodyError::NotFinite("tcp_tool_m".to_owned()));
        }
        let points: Vec<Point3<f64>> = markers.iter().map(|m| m.tool_m).collect();
        let off = off_line_m(&points);
        if off < MIN_OFF_LINE_M {
            return Err(RigidBodyError::Collinear {
                off_line_mm: off * 1e3,
                need_mm: MIN_OFF_LINE_M * 1e3,
            });
        }
        Ok(Self {
            name: name.into(),
            markers,
            tcp_tool_m,
            pivot_rms_m: None,
            tool_from_tcp: UnitQuaternion::identity(),
        })
    }

    /// The same tool with the TCP frame turned so its z is `spray_axis_tool` (the tool frame).
    pub fn with_spray_axis(
        mut self,
        spray_axis_tool: Vector3<f64>,
    ) -> Result<Self, RigidBodyError> {
        self.tool_from_tcp = tcp_rotation_from_spray_axis(spray_axis_tool)
            .ok_or_else(|| RigidBodyError::NotFinite("spray_axis_tool".to_owned()))?;
        Ok(self)
    }

    /// The same tool with its TCP frame turned as `orientation` says.
    pub fn with_tcp_orientation(
        mut self,
        orientation: &TcpOrientation,
    ) -> Result<Self, RigidBodyError> {
        match orientation {
            TcpOrientation::Identity => {
                self.tool_from_tcp = UnitQuaternion::identity();
                Ok(self)
            }
            TcpOrientation::Rotation(q) => {
                self.tool_from_tcp = *q;
                Ok(self)
            }
            TcpOrientation::SprayAxis(axis) => self.with_spray_axis(*axis),
            TcpOrientation::MarkerAxis { from, to } => {
                let axis = self.marker_axis_tool(from, to)?;
                self.with_spray_axis(axis)
            }
        }
    }

    /// The direction from marker `from` to marker `to` in the tool frame, not normalised: the
    /// spray axis by the gun's marker geometry, for a gun with two markers on its nozzle's axis.
    pub fn marker_axis_tool(&self, from: &str, to: &str) -> Result<Vector3<f64>, RigidBodyError> {
        if from == to {
            return Err(RigidBodyError::SameMarker(from.to_owned()));
        }
        let at = |name: &str| {
            self.markers
                .iter()
                .find(|m| m.marker == name)
                .map(|m| m.tool_m)
                .ok_or_else(|| RigidBodyError::UnknownMarker {
                    name: name.to_owned(),
                    known: self
                        .markers
                        .iter()
                        .map(|m| m.marker.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                })
        };
        Ok(at(to)? - at(from)?)
    }

    /// The spray axis (the TCP frame's z) in the tool frame, a unit vector.
    pub fn spray_axis_tool(&self) -> Vector3<f64> {
        self.tool_from_tcp * Vector3::z()
    }

    /// A tool from its markers' booth-frame positions now, in the frame the module documents
    /// (origin at their centroid); `tcp_tool_m` in that frame. Also returns `booth_from_tool`
    /// at the moment of definition.
    pub fn from_observed(
        name: impl Into<String>,
        observed: &[(String, Point3<f64>)],
        tcp_tool_m: Vector3<f64>,
    ) -> Result<(Self, Isometry3<f64>), RigidBodyError> {
        if observed.len() < MIN_MARKERS {
            return Err(RigidBodyError::TooFewMarkers {
                need: MIN_MARKERS,
                got: observed.len(),
            });
        }
        let points: Vec<Point3<f64>> = observed.iter().map(|(_, p)| *p).collect();
        for (i, p) in points.iter().enumerate() {
            if !p.coords.iter().all(|v| v.is_finite()) {
                return Err(RigidBodyError::NotFinite(format!("markers[{i}] position")));
            }
        }
        let off = off_line_m(&points);
        if off < MIN_OFF_LINE_M {
            return Err(RigidBodyError::Collinear {
                off_line_mm: off * 1e3,
                need_mm: MIN_OFF_LINE_M * 1e3,
            });
        }
        let (centroid, eig) = scatter(&points);
        let smallest = (0..3)
            .min_by(|a, b| eig.eigenvalues[*a].total_cmp(&eig.eigenvalues[*b]))
            .unwrap_or(2);
        let mut z = eig.eigenvectors.column(smallest).into_owned().normalize();
        let turn = (points[1] - points[0]).cross(&(points[2] - points[0]));
        if turn.dot(&z) < 0.0 {
            z = -z;
        }
        let to_first = points[0].coords - centroid;
        let mut x = to_first - z * to_first.dot(&z);
        if x.norm() < 1e-9 {
            // The first marker sits on the centroid: take the second instead.
            let to_second = points[1].coords - centroid;
            x = to_second - z * to_second.dot(&z);
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ));
        let booth_from_tool = Isometry3::from_parts(Translation3::from(centroid), rotation);
        let tool_from_booth = booth_from_tool.inverse();
        let markers = observed
            .iter()
            .map(|(name, p)| ToolMarker {
                marker: name.clone(),
                tool_m: tool_from_booth * p,
            })
            .collect();
        Ok((Self::new(name, markers, tcp_tool_m)?, booth_from_tool))
    }

    /// The tool's pose from marker positions at one instant: `(marker, booth position, weight)`
    /// for the markers known then (others ignored). `None` with fewer than three of the tool's
    /// markers, or when those lie on one line.
    pub fn pose_from(&self, positions: &[(&str, Point3<f64>, f64)]) -> Option<ToolPose> {
        let mut src = Vec::new();
        let mut dst = Vec::new();
        let mut w = Vec::new();
        for m in &self.markers {
            if let Some((_, p, weight)) = positions.iter().find(|(n, _, _)| *n == m.marker) {
                src.push(m.tool_m);
                dst.push(*p);
                w.push(*weight);
            }
        }
        if src.len() < MIN_MARKERS {
            return None;
        }
        let fit = umeyama_weighted(&src, &dst, &w).ok()?;
        let rotation = UnitQuaternion::from_rotation_matrix(&fit.rotation);
        let booth_from_tool = Isometry3::from_parts(Translation3::from(fit.translation), rotation);
        let (sum, wsum) = src
            .iter()
            .zip(&dst)
            .zip(&w)
            .fold((0.0, 0.0), |(s, ws), ((a, b), w)| {
                (s + w * (booth_from_tool * a - b).norm_squared(), ws + w)
            });
        Some(ToolPose {
            booth_from_tool,
            tcp_m: booth_from_tool * Point3::from(self.tcp_tool_m),
            markers_used: src.len(),
            rms_m: if wsum > 0.0 { (sum / wsum).sqrt() } else { 0.0 },
        })
    }
}

/// A tool's pose at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToolPose {
    pub booth_from_tool: Isometry3<f64>,
    /// The TCP in the booth frame.
    pub tcp_m: Point3<f64>,
    pub markers_used: usize,
    /// Weighted RMS distance of the markers from where the pose puts them, metres.
    pub rms_m: f64,
}

/// The result of a pivot calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PivotResult {
    /// The fixed tip in the tool frame: the TCP offset.
    pub tcp_tool_m: Vector3<f64>,
    /// The fixed tip in the booth frame.
    pub pivot_booth_m: Point3<f64>,
    /// RMS of `|R_i · tcp + t_i − pivot|` over the poses, metres.
    pub rms_m: f64,
    pub poses: usize,
    /// How much the poses turned in their least-turned direction, degrees.
    pub turn_deg: f64,
}

/// Pivot calibration: the user turns the tool about its fixed tip; with the poses
/// `booth_from_tool_i = (R_i, t_i)`, the tip's tool-frame offset `p` and booth position `c`
/// solve `R_i · p + t_i = c` in the least-squares sense (an SVD of the 3n × 6 system).
///
/// Refused with fewer than [`PIVOT_MIN_POSES`] poses, or when the rotations span too little:
/// the tip's component along an axis the tool never turned away from is not observable. The
/// measure is the smallest eigenvalue λ of `mean((R_i − R̄)ᵀ(R_i − R̄))`, reported as
/// `asin(√(2λ))` (the RMS angle of turns about two axes that give the same λ).
pub fn pivot_calibration(poses: &[Isometry3<f64>]) -> Result<PivotResult, RigidBodyError> {
    let n = poses.len();
    if n < PIVOT_MIN_POSES {
        return Err(RigidBodyError::TooFewPoses {
            need: PIVOT_MIN_POSES,
            got: n,
        });
    }
    let rotations: Vec<Matrix3<f64>> = poses
        .iter()
        .map(|p| p.rotation.to_rotation_matrix().into_inner())
        .collect();
    let mean = rotations.iter().sum::<Matrix3<f64>>() / n as f64;
    let spread = rotations
        .iter()
        .map(|r| (r - mean).transpose() * (r - mean))
        .sum::<Matrix3<f64>>()
        / n as f64;
    let lambda = SymmetricEigen::new(spread)
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .max(0.0);
    let turn_deg = (2.0 * lambda).sqrt().min(1.0).asin().to_degrees();
    if turn_deg < PIVOT_MIN_TURN_DEG {
        return Err(RigidBodyError::TooLittleTurn {
            turn_deg,
            need_deg: PIVOT_MIN_TURN_DEG,
        });
    }
    let mut a = DMatrix::<f64>::zeros(3 * n, 6);
    let mut b = DVector::<f64>::zeros(3 * n);
    for (i, (pose, r)) in poses.iter().zip(&rotations).enumerate() {
        for row in 0..3 {
            for col in 0..3 {
                a[(3 * i + row, col)] = r[(row, col)];
            }
            a[(3 * i + row, 3 + row)] = -1.0;
            b[3 * i + row] = -pose.translation.vector[row];
        }
    }
    let x = a
        .svd(true, true)
        .solve(&b, 1e-12)
        .map_err(|_| RigidBodyError::Solve)?;
    let tcp_tool_m = Vector3::new(x[0], x[1], x[2]);
    let pivot_booth_m = Point3::new(x[3], x[4], x[5]);
    if !tcp_tool_m
        .iter()
        .chain(pivot_booth_m.coords.iter())
        .all(|v| v.is_finite())
    {
        return Err(RigidBodyError::Solve);
    }
    let rms_m = (poses
        .iter()
        .map(|p| (p * Point3::from(tcp_tool_m) - pivot_booth_m).norm_squared())
        .sum::<f64>()
        / n as f64)
        .sqrt();
    Ok(PivotResult {
        tcp_tool_m,
        pivot_booth_m,
        rms_m,
        poses: n,
        turn_deg,
    })
}

/// Counters of what [`RigidBodies`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RigidBodyStats {
    /// Tool samples emitted.
    pub poses: u64,
    /// Ticks at which a tool had fewer than three of its markers (no sample emitted).
    pub too_few_markers: u64,
}

/// The post-stage of fusion for tools: for each grid tick's fused marker samples, one more
/// sample per defined tool with `target` = the tool's name, `position_m` = the TCP,
/// `orientation` = `booth_from_tool`'s rotation (its sign kept continuous from tick to tick),
/// `views` = the union of its markers' views, `residual_m` = the markers' fit RMS, `predicted`
/// when any marker it used was only predicted. A tick with fewer than three of the tool's markers
/// gives no sample (a gap, counted in [`RigidBodyStats::too_few_markers`]).
#[derive(Clone, Debug, Default)]
pub struct RigidBodies {
    tools: Vec<ToolDefinition>,
    /// Per tool: the last emitted time, TCP and orientation (for velocity and sign continuity).
    last: HashMap<String, (i64, Point3<f64>, UnitQuaternion<f64>)>,
    pub stats: RigidBodyStats,
}

/// Ticks further apart than this do not give a tool a velocity from their difference.
const VELOCITY_GAP_NS: i64 = 200_000_000;

impl RigidBodies {
    pub fn new(tools: Vec<ToolDefinition>) -> Self {
        Self {
            tools,
            ..Self::default()
        }
    }

    /// Replaces the tool definitions (a tool defined, changed or deleted).
    pub fn set_tools(&mut self, tools: Vec<ToolDefinition>) {
        self.last
            .retain(|name, _| tools.iter().any(|t| &t.name == name));
        self.tools = tools;
    }

    pub fn tools(&self) -> &[ToolDefinition] {
        &self.tools
    }

    /// Adds the tools' samples to `samples` (one or more ticks): after each tick's last sample
    /// when `samples` is in time order (as the live fuser emits them), at the end otherwise.
    pub fn apply(&mut self, samples: &mut Vec<FusedSample>) {
        if self.tools.is_empty() || samples.is_empty() {
            return;
        }
        let mut ticks: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
        for (i, s) in samples.iter().enumerate() {
            ticks.entry(s.t_ns).or_default().push(i);
        }
        let mut added: Vec<(i64, FusedSample)> = Vec::new();
        for (t_ns, idx) in &ticks {
            let tick: Vec<&FusedSample> = idx.iter().map(|&i| &samples[i]).collect();
            for s in self.tick(*t_ns, &tick) {
                added.push((*t_ns, s));
            }
        }
        if added.is_empty() {
            return;
        }
        let in_order = samples.windows(2).all(|w| w[0].t_ns <= w[1].t_ns);
        if !in_order {
            samples.extend(added.into_iter().map(|(_, s)| s));
            return;
        }
        let mut out = Vec::with_capacity(samples.len() + added.len());
        let mut extra = added.into_iter().peekable();
        for s in samples.drain(..) {
            while let Some((t, _)) = extra.peek() {
                if *t < s.t_ns {
                    out.extend(extra.next().map(|(_, s)| s));
                } else {
                    break;
                }
            }
            out.push(s);
        }
        out.extend(extra.map(|(_, s)| s));
        *samples = out;
    }

    /// The tools' samples for one tick's fused samples (all at `t_ns`).
    pub fn tick(&mut self, t_ns: i64, fused: &[&FusedSample]) -> Vec<FusedSample> {
        let mut out = Vec::new();
        for tool in &self.tools {
            let positions: Vec<(&str, Point3<f64>, f64)> = fused
                .iter()
                .filter(|s| s.t_ns == t_ns && tool.markers.iter().any(|m| m.marker == s.target))
                .map(|s| {
                    let w = if s.predicted { PREDICTED_WEIGHT } else { 1.0 };
                    (s.target.as_str(), s.position_m, w)
                })
                .collect();
            let Some(pose) = tool.pose_from(&positions) else {
                self.stats.too_few_markers += 1;
                continue;
            };
            // The gun's TCP frame: z along the spray axis.
            let mut q = pose.booth_from_tool.rotation * tool.tool_from_tcp;
            let last = self.last.get(&tool.name);
            if let Some((_, _, prev)) = last
                && q.coords.dot(&prev.coords) < 0.0
            {
                q = UnitQuaternion::new_unchecked(-q.into_inner());
            }
            let used: Vec<&&FusedSample> = fused
                .iter()
                .filter(|s| positions.iter().any(|(n, _, _)| *n == s.target))
                .collect();
            let velocity_mps = match last {
                Some((t_prev, p_prev, _)) if t_ns > *t_prev && t_ns - t_prev <= VELOCITY_GAP_NS => {
                    (pose.tcp_m - p_prev) / ((t_ns - t_prev) as f64 * 1e-9)
                }
                _ => used.iter().map(|s| s.velocity_mps).sum::<Vector3<f64>>() / used.len() as f64,
            };
            let mut views: Vec<String> = used.iter().flat_map(|s| s.views.clone()).collect();
            views.sort();
            views.dedup();
            self.last.insert(tool.name.clone(), (t_ns, pose.tcp_m, q));
            self.stats.poses += 1;
            out.push(FusedSample {
                t_ns,
                target: tool.name.clone(),
                position_m: pose.tcp_m,
                velocity_mps,
                orientation: Some(q),
                views,
                residual_m: pose.rms_m,
                predicted: used.iter().any(|s| s.predicted),
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ransac::SplitMix64;

    fn gun() -> ToolDefinition {
        ToolDefinition::new(
            "gun",
            vec![
                ToolMarker {
                    marker: "blue".into(),
                    tool_m: Point3::new(0.0, 0.0, 0.0),
                },
                ToolMarker {
                    marker: "magenta".into(),
                    tool_m: Point3::new(-0.11, 0.065, -0.01),
                },
                ToolMarker {
                    marker: "yellow".into(),
                    tool_m: Point3::new(-0.11, -0.065, 0.01),
                },
            ],
            Vector3::new(0.08, 0.0, -0.05),
        )
        .expect("gun")
    }

    #[test]
    fn the_spray_axis_from_two_markers_turns_the_tcp_z_onto_them() {
        let tool = gun()
            .with_tcp_orientation(&TcpOrientation::MarkerAxis {
                from: "magenta".into(),
                to: "blue".into(),
            })
            .expect("axis");
        let want = Vector3::new(0.11, -0.065, 0.01).normalize();
        assert!((tool.spray_axis_tool() - want).norm() < 1e-12);
        // Wherever the gun is, the TCP's z in the booth points from the one marker to the other.
        let booth_from_tool = pose(3);
        let at = |name: &str| {
            booth_from_tool
                * tool
                    .markers
                    .iter()
                    .find(|m| m.marker == name)
                    .expect("m")
                    .tool_m
        };
        let booth_axis = booth_from_tool.rotation * tool.tool_from_tcp * Vector3::z();
        assert!((booth_axis - (at("blue") - at("magenta")).normalize()).norm() < 1e-12);
        for (from, to, says) in [
            (
                "red",
                "blue",
                "no marker \"red\"; its markers are blue, magenta, yellow",
            ),
            ("blue", "blue", "the same marker"),
        ] {
            let e = gun()
                .with_tcp_orientation(&TcpOrientation::MarkerAxis {
                    from: from.into(),
                    to: to.into(),
                })
                .expect_err("refused");
            assert!(e.to_string().contains(says), "{e}");
        }
    }

    fn sample(t_ns: i64, target: &str, p: Point3<f64>, predicted: bool) -> FusedSample {
        FusedSample {
            t_ns,
            target: target.to_owned(),
            position_m: p,
            velocity_mps: Vector3::zeros(),
            orientation: None,
            views: vec![format!("cam-{target}")],
            residual_m: 0.0,
            predicted,
        }
    }

    fn gauss(rng: &mut SplitMix64) -> f64 {
        let mut uniform = || ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let u1 = uniform();
        let u2 = uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    fn pose(k: usize) -> Isometry3<f64> {
        let a = k as f64 * 0.37;
        Isometry3::from_parts(
            Translation3::new(0.3 + 0.1 * a.sin(), -0.2, 1.1 + 0.05 * a.cos()),
            UnitQuaternion::from_euler_angles(0.4 * a.sin(), 0.3 * (1.3 * a).cos(), 1.9 + 0.2 * a),
        )
    }

    fn tick_of(
        tool: &ToolDefinition,
        t_ns: i64,
        booth_from_tool: &Isometry3<f64>,
    ) -> Vec<FusedSample> {
        tool.markers
            .iter()
            .map(|m| sample(t_ns, &m.marker, booth_from_tool * m.tool_m, false))
            .collect()
    }

    #[test]
    fn exact_markers_give_the_exact_pose_and_tcp() {
        let tool = gun();
        let mut bodies = RigidBodies::new(vec![tool.clone()]);
        for k in 0..20 {
            let truth = pose(k);
            let t = 1_000_000_000 + k as i64 * 33_333_333;
            let mut samples = tick_of(&tool, t, &truth);
            bodies.apply(&mut samples);
            assert_eq!(samples.len(), 4);
            let s = samples
                .iter()
                .find(|s| s.target == "gun")
                .expect("gun sample");
            let q = s.orientation.expect("orientation");
            assert!(q.angle_to(&truth.rotation) < 1e-9, "{k}");
            let tcp = truth * Point3::from(tool.tcp_tool_m);
            assert!((s.position_m - tcp).norm() < 1e-9);
            assert!(s.residual_m < 1e-9 && !s.predicted);
            assert_eq!(s.views, ["cam-blue", "cam-magenta", "cam-yellow"]);
        }
        assert_eq!(bodies.stats.poses, 20);
    }

    #[test]
    fn tool_samples_are_the_tcp_frame_with_z_along_the_spray_axis() {
        // The nozzle sprays along the tool frame's x and a little down.
        let axis = Vector3::new(1.0, 0.0, -0.5);
        let tool = gun().with_spray_axis(axis).expect("an axis");
        assert!((tool.spray_axis_tool() - axis.normalize()).norm() < 1e-12);
        let mut bodies = RigidBodies::new(vec![tool.clone()]);
        for k in 0..10 {
            let truth = pose(k);
            let mut samples = tick_of(&tool, 1_000_000_000 + k as i64 * 33_333_333, &truth);
            bodies.apply(&mut samples);
            let s = samples.iter().find(|s| s.target == "gun").expect("gun");
            let q = s.orientation.expect("orientation");
            // The sample's z is the spray axis in the booth frame; position is still the TCP.
            let z_booth = q * Vector3::z();
            assert!(
                (z_booth - truth.rotation * axis.normalize()).norm() < 1e-9,
                "{k}"
            );
            assert!((s.position_m - truth * Point3::from(tool.tcp_tool_m)).norm() < 1e-9);
        }
        // Along -z: a half turn; zero: refused.
        let back = tcp_rotation_from_spray_axis(-Vector3::z()).expect("half turn");
        assert!((back * Vector3::z() + Vector3::z()).norm() < 1e-12);
        assert!(gun().with_spray_axis(Vector3::zeros()).is_err());
        assert_eq!(gun().tool_from_tcp, UnitQuaternion::identity());
    }

    #[test]
    fn quaternion_sign_stays_continuous_through_a_half_turn() {
        let tool = gun();
        let mut bodies = RigidBodies::new(vec![tool.clone()]);
        let mut prev: Option<UnitQuaternion<f64>> = None;
        for k in 0..200 {
            // A full turn and a half about z: the raw quaternion would flip sign at 180°.
            let angle = k as f64 * 0.05;
            let truth = Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 1.0),
                UnitQuaternion::from_euler_angles(0.1, 0.0, angle),
            );
            let mut s = tick_of(&tool, k as i64 * 33_333_333, &truth);
            bodies.apply(&mut s);
            let q = s[3].orientation.expect("q");
            assert!(q.angle_to(&truth.rotation) < 1e-9);
            if let Some(p) = prev {
                assert!(q.coords.dot(&p.coords) > 0.9, "{k}");
            }
            prev = Some(q);
        }
    }

    #[test]
    fn noisy_markers_give_orientation_within_the_expected_error() {
        // 1 mm of noise per marker on a 13 cm triangle: about 0.4–0.6° RMS.
        let tool = gun();
        let mut rng = SplitMix64::new(7);
        let mut bodies = RigidBodies::new(vec![tool.clone()]);
        let mut sq = 0.0;
        let n = 500;
        for k in 0..n {
            let truth = pose(k);
            let mut samples = tick_of(&tool, k as i64 * 33_333_333, &truth);
            for s in &mut samples {
                s.position_m +=
                    Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.001;
            }
            bodies.apply(&mut samples);
            let q = samples[3].orientation.expect("q");
            sq += q.angle_to(&truth.rotation).powi(2);
        }
        let rms_deg = (sq / n as f64).sqrt().to_degrees();
        assert!((0.2..1.0).contains(&rms_deg), "{rms_deg}");
    }

    #[test]
    fn a_tick_without_three_markers_gives_no_pose_and_predicted_markers_flag_it() {
        let tool = gun();
        let mut bodies = RigidBodies::new(vec![tool.clone()]);
        let truth = pose(3);
        let mut two = tick_of(&tool, 5, &truth);
        two.remove(1);
        bodies.apply(&mut two);
        assert_eq!(two.len(), 2);
        assert_eq!(bodies.stats.too_few_markers, 1);
        let mut one_predicted = tick_of(&tool, 6, &truth);
        one_predicted[2].predicted = true;
        bodies.apply(&mut one_predicted);
        assert!(one_predicted[3].predicted);
        // Two ticks in one batch: each tool sample follows its own tick.
        let mut both = tick_of(&tool, 7, &truth);
        both.extend(tick_of(&tool, 8, &pose(4)));
        bodies.apply(&mut both);
        let order: Vec<(i64, &str)> = both.iter().map(|s| (s.t_ns, s.target.as_str())).collect();
        assert_eq!(order[3], (7, "gun"));
        assert_eq!(order[7], (8, "gun"));
    }

    #[test]
    fn definition_from_observed_positions_follows_the_stated_frame() {
        let truth = pose(5);
        let tool = gun();
        let observed: Vec<(String, Point3<f64>)> = tool
            .markers
            .iter()
            .map(|m| (m.marker.clone(), truth * m.tool_m))
            .collect();
        let (def, booth_from_tool) =
            ToolDefinition::from_observed("gun", &observed, Vector3::zeros()).expect("defines");
        // Origin at the centroid, x towards the first marker in the plane, z the normal.
        let centroid = observed.iter().map(|(_, p)| p.coords).sum::<Vector3<f64>>() / 3.0;
        assert!((booth_from_tool.translation.vector - centroid).norm() < 1e-12);
        let c: Vector3<f64> = def.markers.iter().map(|m| m.tool_m.coords).sum();
        assert!(c.norm() < 1e-12);
        let first = def.markers[0].tool_m;
        assert!(first.y.abs() < 1e-12 && first.z.abs() < 1e-12 && first.x > 0.0);
        for m in &def.markers {
            assert!(m.tool_m.z.abs() < 1e-12);
        }
        let (a, b) = (def.markers[1].tool_m, def.markers[2].tool_m);
        assert!((a - first).cross(&(b - first)).z > 0.0);
        // The same positions give back the pose of definition.
        let positions: Vec<(&str, Point3<f64>, f64)> = observed
            .iter()
            .map(|(n, p)| (n.as_str(), *p, 1.0))
            .collect();
        let p = def.pose_from(&positions).expect("pose");
        assert!(
            p.booth_from_tool
                .rotation
                .angle_to(&booth_from_tool.rotation)
                < 1e-9
        );
    }

    #[test]
    fn bad_definitions_are_refused_by_name() {
        let m = |name: &str, x: f64| ToolMarker {
            marker: name.into(),
            tool_m: Point3::new(x, 0.0, 0.0),
        };
        let err = |r: Result<ToolDefinition, RigidBodyError>| r.expect_err("refused").to_string();
        let e = err(ToolDefinition::new(
            "t",
            vec![m("a", 0.0), m("b", 0.1)],
            Vector3::zeros(),
        ));
        assert!(e.contains("at least 3"), "{e}");
        let e = err(ToolDefinition::new(
            "t",
            vec![m("a", 0.0), m("b", 0.1), m("c", 0.2)],
            Vector3::zeros(),
        ));
        assert!(e.contains("one line"), "{e}");
        let e = err(ToolDefinition::new(
            "t",
            vec![m("a", 0.0), m("a", 0.1), m("c", 0.2)],
            Vector3::zeros(),
        ));
        assert!(e.contains("twice"), "{e}");
        let e = err(ToolDefinition::new(
            "t",
            vec![m("a", 0.0), m("b", 0.1), m("c", f64::NAN)],
            Vector3::zeros(),
        ));
        assert!(e.contains("markers[2].tool_m"), "{e}");
    }

    fn pivot_poses(
        tip_tool: Vector3<f64>,
        tip_booth: Point3<f64>,
        amplitude: [f64; 3],
        noise_m: f64,
    ) -> Vec<Isometry3<f64>> {
        let mut rng = SplitMix64::new(11);
        (0..120)
            .map(|k| {
                let a = k as f64 * 0.21;
                let r = UnitQuaternion::from_euler_angles(
                    amplitude[0] * a.sin(),
                    amplitude[1] * (0.7 * a).cos(),
                    1.0 + amplitude[2] * (1.3 * a).sin(),
                );
                let noise =
                    Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * noise_m;
                let t = tip_booth.coords - r * tip_tool + noise;
                Isometry3::from_parts(Translation3::from(t), r)
            })
            .collect()
    }

    #[test]
    fn pivot_calibration_recovers_the_tip() {
        let tip_tool = Vector3::new(0.08, 0.0, -0.05);
        let tip_booth = Point3::new(0.2, -0.1, 1.0);
        let exact = pivot_calibration(&pivot_poses(tip_tool, tip_booth, [0.4, 0.4, 0.3], 0.0))
            .expect("solves");
        assert!((exact.tcp_tool_m - tip_tool).norm() < 1e-9);
        assert!((exact.pivot_booth_m - tip_booth).norm() < 1e-9);
        assert!(exact.rms_m < 1e-9 && exact.poses == 120);
        let noisy = pivot_calibration(&pivot_poses(tip_tool, tip_booth, [0.4, 0.4, 0.3], 0.001))
            .expect("solves");
        assert!((noisy.tcp_tool_m - tip_tool).norm() < 0.003, "{noisy:?}");
        assert!((0.0005..0.002).contains(&noisy.rms_m), "{noisy:?}");
    }

    #[test]
    fn pivot_calibration_refuses_too_little_turning() {
        let tip_tool = Vector3::new(0.08, 0.0, -0.05);
        let tip_booth = Point3::new(0.2, -0.1, 1.0);
        // Turned about one axis only: the tip along that axis is unobservable.
        let e = pivot_calibration(&pivot_poses(tip_tool, tip_booth, [0.0, 0.0, 0.5], 0.0))
            .expect_err("refused")
            .to_string();
        assert!(e.contains("turned too little"), "{e}");
        let few = pivot_poses(tip_tool, tip_booth, [0.4, 0.4, 0.3], 0.0);
        let e = pivot_calibration(&few[..5])
            .expect_err("refused")
            .to_string();
        assert!(e.contains("at least 10 poses"), "{e}");
    }
}
