//! The rigid-body part of `boothcap eval`: a scenario whose tool turns (the `booth` gun) is
//! tracked as a tool defined by its balls' tool-frame positions and its TCP, through the same
//! [`RigidBodies`] post-stage the aggregator runs, and its orientation and TCP are compared with
//! the simulator's ground truth (`"rigid_body"` in `--json`).

use boothcap_geometry::fusion::FusedSample;
use boothcap_geometry::rigid_body::{RigidBodies, ToolDefinition};
use boothcap_sim::Scenario;
use serde::Serialize;

/// Orientation and TCP error of the scenario's tool, live and smoothed.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RigidBodyReport {
    /// The tool's name (`gun` on `booth`).
    pub tool: String,
    /// RMS angle between the fused and the true orientation, degrees (live fusion).
    pub orientation_rms_deg: f64,
    /// RMS distance between the fused and the true TCP, metres (live fusion).
    pub tcp_rmse_m: f64,
    /// Grid ticks with a tool pose over all grid ticks (live fusion).
    pub tracked_fraction: f64,
    /// The same with the offline smoother's marker samples (what a stopped session holds).
    pub smoothed_orientation_rms_deg: f64,
    pub smoothed_tcp_rmse_m: f64,
}

/// Squared errors of one fused path's tool samples: (orientation rad², TCP m², samples).
#[derive(Clone, Debug, Default)]
pub(crate) struct Errors {
    orientation_sq: f64,
    tcp_sq: f64,
    n: usize,
}

impl Errors {
    fn rms_deg(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.orientation_sq / self.n as f64).sqrt().to_degrees()
        }
    }

    fn tcp_rmse_m(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.tcp_sq / self.n as f64).sqrt()
        }
    }
}

/// What one phase measured of its tool.
#[derive(Clone, Debug, Default)]
pub(crate) struct RigidRun {
    pub(crate) tool: String,
    pub(crate) live: Errors,
    pub(crate) smoothed: Errors,
    pub(crate) ticks: u64,
}

/// Runs the tool post-stage over `samples` (marker samples of every tick in `[start, end)`) and
/// compares its poses with the truth.
fn measure(
    scenario: &Scenario,
    tool: &ToolDefinition,
    samples: &[FusedSample],
    start_ns: i64,
    end_ns: i64,
) -> Errors {
    let mut bodies = RigidBodies::new(vec![tool.clone()]);
    let mut all: Vec<FusedSample> = samples
        .iter()
        .filter(|s| s.t_ns >= start_ns && s.t_ns < end_ns)
        .cloned()
        .collect();
    all.sort_by_key(|s| s.t_ns);
    bodies.apply(&mut all);
    let mut e = Errors::default();
    for s in all.iter().filter(|s| s.target == tool.name) {
        let (Some(q), Some(pose), Some(tcp)) = (
            s.orientation,
            scenario.tool_pose_at(s.t_ns),
            scenario.tcp_at(s.t_ns),
        ) else {
            continue;
        };
        e.orientation_sq += q.angle_to(&pose.rotation).powi(2);
        e.tcp_sq += (s.position_m - tcp).norm_squared();
        e.n += 1;
    }
    e
}

/// The tool errors of one phase's live and smoothed marker samples; `None` without a tool.
pub(crate) fn run(
    scenario: &Scenario,
    live: &[FusedSample],
    smoothed: &[FusedSample],
    start_ns: i64,
    duration_ns: i64,
    ticks: u64,
) -> Option<RigidRun> {
    let tool = scenario.tool_definition()?;
    let end_ns = start_ns + duration_ns;
    Some(RigidRun {
        live: measure(scenario, &tool, live, start_ns, end_ns),
        smoothed: measure(scenario, &tool, smoothed, start_ns, end_ns),
        tool: tool.name,
        ticks,
    })
}

/// Sums the phases' runs into the report.
pub(crate) fn report(runs: &[RigidRun]) -> Option<RigidBodyReport> {
    let first = runs.first()?;
    let sum = |pick: fn(&RigidRun) -> &Errors| {
        runs.iter().fold(Errors::default(), |mut acc, r| {
            let e = pick(r);
            acc.orientation_sq += e.orientation_sq;
            acc.tcp_sq += e.tcp_sq;
            acc.n += e.n;
            acc
        })
    };
    let live = sum(|r| &r.live);
    let smoothed = sum(|r| &r.smoothed);
    let ticks: u64 = runs.iter().map(|r| r.ticks).sum();
    Some(RigidBodyReport {
        tool: first.tool.clone(),
        orientation_rms_deg: live.rms_deg(),
        tcp_rmse_m: live.tcp_rmse_m(),
        tracked_fraction: if ticks == 0 {
            0.0
        } else {
            (live.n as f64 / ticks as f64).min(1.0)
        },
        smoothed_orientation_rms_deg: smoothed.rms_deg(),
        smoothed_tcp_rmse_m: smoothed.tcp_rmse_m(),
    })
}
