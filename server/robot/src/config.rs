//! Arm configurations: which of the (up to) eight IK branches a solution is on, and each
//! joint's turn and quadrant, the data the brand writers turn into ABB confdata, KUKA
//! Status/Turn and FANUC configuration strings.

use boothcap_geometry::math::Vector3;
use serde::Serialize;

use crate::model::{DOF, Joints, RobotModel};

/// The IK branch: three flags, the same along a stroke.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct Branch {
    /// The wrist point is on the side of axis 1 it is on at zero joints, in front (false:
    /// reaching backwards over the base); the flag flips at the shoulder singularity.
    pub front: bool,
    /// The wrist point is on the same side of the lower arm (joint 2 → joint 3) as at zero
    /// joints ("elbow up" for the ABB arms); the flag flips at the elbow singularity.
    pub elbow_up: bool,
    /// Joint 5 is negative (sin q5 < 0): the wrist is flipped.
    pub wrist_flip: bool,
}

impl Branch {
    /// ABB's `cfx` digit for this branch: 4·behind + 2·(backward of the lower arm) + (axis 5
    /// negative), as the IRB manuals number the eight configurations 0..7.
    pub fn abb_cfx(&self) -> u8 {
        u8::from(!self.front) * 4 + u8::from(!self.elbow_up) * 2 + u8::from(self.wrist_flip)
    }

    /// A short label, e.g. `front/up/noflip`.
    pub fn label(&self) -> String {
        format!(
            "{}/{}/{}",
            if self.front { "front" } else { "back" },
            if self.elbow_up { "up" } else { "down" },
            if self.wrist_flip { "flip" } else { "noflip" }
        )
    }
}

/// Everything a brand's configuration data is made of, for one solution.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArmConfig {
    #[serde(flatten)]
    pub branch: Branch,
    /// ABB `cfx` (see [`Branch::abb_cfx`]).
    pub abb_cfx: u8,
    /// Per joint, `floor(q / 90°)`: ABB's cf1, cf4, cf6 are entries 0, 3 and 5.
    pub quadrant: [i32; DOF],
    /// Per joint, the turn: `floor((q + 180°) / 360°)`, 0 for −180° ≤ q < 180° (FANUC's turn
    /// numbers are entries 0, 3 and 5).
    pub turn: [i32; DOF],
    /// KUKA's Turn: bit i set when joint i+1 is negative.
    pub kuka_turn: u8,
}

fn sign_on(base_axis: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
    base_axis.dot(v)
}

/// The quantities whose signs tell the shoulder and elbow branches, each zero exactly at its
/// singularity (see [`Margins`]): the shoulder's wrist point's side of the plane through axis 1
/// parallel to axis 2, and (lower arm × forearm) · axis 2.
fn branch_measures(model: &RobotModel, q: &Joints) -> (f64, f64) {
    let a = arm_points(model, q);
    let shoulder = sign_on(&a.axis1.cross(&a.axis2), &(a.shoulder - a.p1));
    let elbow = sign_on(&a.axis2, &(a.p3 - a.p2).cross(&(a.elbow - a.p3)));
    (shoulder, elbow)
}

/// The branch of solution `q`.
pub fn branch(model: &RobotModel, q: &Joints) -> Branch {
    let (shoulder_at_zero, elbow_at_zero) = branch_measures(model, &[0.0; DOF]);
    let (shoulder, elbow) = branch_measures(model, q);
    let same_side = |here: f64, at_zero: f64| {
        if at_zero >= 0.0 {
            here >= 0.0
        } else {
            here < 0.0
        }
    };
    Branch {
        front: same_side(shoulder, shoulder_at_zero),
        elbow_up: same_side(elbow, elbow_at_zero),
        wrist_flip: q[4].sin() < 0.0,
    }
}

/// The full configuration descriptor of `q`.
pub fn arm_config(model: &RobotModel, q: &Joints) -> ArmConfig {
    let b = branch(model, q);
    let mut quadrant = [0; DOF];
    let mut turn = [0; DOF];
    let mut kuka_turn = 0u8;
    for i in 0..DOF {
        let deg = q[i].to_degrees();
        quadrant[i] = (deg / 90.0).floor() as i32;
        turn[i] = ((deg + 180.0) / 360.0).floor() as i32;
        if q[i] < 0.0 {
            kuka_turn |= 1 << i;
        }
    }
    ArmConfig {
        branch: b,
        abb_cfx: b.abb_cfx(),
        quadrant,
        turn,
        kuka_turn,
    }
}

/// How far a solution is from the three singularities that bound its branch, each where the
/// flag of [`Branch`] it bounds would flip (so a stroke cannot cross from one branch to another
/// without passing one).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Margins {
    /// Joint 5's angle from 0 or ±180° (axes 4 and 6 in line), rad: bounds `wrist_flip`.
    pub wrist_rad: f64,
    /// The angle between the lower arm (joint 2 → joint 3) and the forearm (joint 3 → the wrist
    /// point), seen along axis 2, from 0 or 180° (the arm stretched out or folded back), rad:
    /// bounds `elbow_up`.
    pub elbow_rad: f64,
    /// The wrist point's distance from the plane through axis 1 parallel to axis 2 (for arms
    /// without a shoulder offset, its distance from axis 1), m: bounds `front`.
    pub shoulder_m: f64,
}

/// What the branch flags and margins measure, in the base frame at `q`: joints 1–3's origins,
/// axes 1 and 2, and the two wrist points: the elbow's (on axis 4, nearest axis 5: the lower arm
/// and forearm are in line when it is in line with axes 2 and 3) and the shoulder's (on axis 5,
/// nearest axis 6: over the base when it is in the plane through axis 1 parallel to axis 2).
/// Both are the wrist centre on an arm with a spherical wrist; they differ on an offset wrist
/// such as a UR's.
struct ArmPoints {
    p1: Vector3<f64>,
    p2: Vector3<f64>,
    p3: Vector3<f64>,
    axis1: Vector3<f64>,
    axis2: Vector3<f64>,
    elbow: Vector3<f64>,
    shoulder: Vector3<f64>,
}

/// The point on line (`p`, `u`) nearest line (`r`, `v`) (`p` itself when they are parallel).
fn nearest_on(
    p: &Vector3<f64>,
    u: &Vector3<f64>,
    r: &Vector3<f64>,
    v: &Vector3<f64>,
) -> Vector3<f64> {
    let w = p - r;
    let (a, b, c) = (u.dot(u), u.dot(v), v.dot(v));
    let (d, e) = (u.dot(&w), v.dot(&w));
    let den = a * c - b * b;
    if den.abs() < 1e-12 * a * c {
        return *p;
    }
    p + u * ((b * e - c * d) / den)
}

fn arm_points(model: &RobotModel, q: &Joints) -> ArmPoints {
    let f = model.joint_frames(q);
    let axis = |i: usize| (f[i].rotation * model.joints[i].axis).into_inner();
    let origin = |i: usize| f[i].translation.vector;
    ArmPoints {
        p1: origin(0),
        p2: origin(1),
        p3: origin(2),
        axis1: axis(0),
        axis2: axis(1),
        elbow: nearest_on(&origin(3), &axis(3), &origin(4), &axis(4)),
        shoulder: nearest_on(&origin(4), &axis(4), &origin(5), &axis(5)),
    }
}

/// The margins of solution `q` (see [`Margins`]).
pub fn margins(model: &RobotModel, q: &Joints) -> Margins {
    let a = arm_points(model, q);
    let across = |v: Vector3<f64>| v - a.axis2 * a.axis2.dot(&v);
    let (lower, fore) = (across(a.p3 - a.p2), across(a.elbow - a.p3));
    let elbow_rad = if lower.norm() > 1e-9 && fore.norm() > 1e-9 {
        let a = lower.angle(&fore);
        a.min(std::f64::consts::PI - a)
    } else {
        0.0
    };
    let normal = a.axis1.cross(&a.axis2);
    let shoulder_m = if normal.norm() > 1e-9 {
        (a.shoulder - a.p1).dot(&normal.normalize()).abs()
    } else {
        // Axes 1 and 2 parallel (no such arm in the catalogue): the distance from axis 1.
        (a.shoulder - a.p1).cross(&a.axis1).norm()
    };
    Margins {
        wrist_rad: q[4].sin().abs().asin(),
        elbow_rad,
        shoulder_m,
    }
}
