//! Tools (rigid bodies) in the aggregator: their definitions (stored in SQLite, from `--tool`
//! flags, or made over REST from the markers' current fused positions), the fusion post-stage
//! that adds each tool's pose to every grid tick, and calibration runs (pivot: the TCP; aim: the
//! spray axis): the service behind `/api/tools` (README "Tools"; routed in `crate::http::tools`).

use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;

use boothcap_geometry::aim::aim_calibration;
use boothcap_geometry::fusion::FusedSample;
use boothcap_geometry::math::{Isometry3, Point3, Translation3, Vector3};
use boothcap_geometry::rigid_body::{
    RigidBodies, TcpOrientation, ToolDefinition, ToolMarker, pivot_calibration,
};
use serde::Serialize;
use tokio::sync::watch;

use crate::AppState;
use crate::storage::StorageError;

/// Grid ticks of fused marker positions kept for defining a tool from them (1 s at 30 Hz).
const RECENT_TICKS: usize = 30;
/// Most poses one pivot run keeps (10 minutes at 30 Hz); later ones are not collected.
pub const PIVOT_MAX_POSES: usize = 18_000;

/// Seen marker positions of one grid tick.
type Tick = (i64, HashMap<String, Point3<f64>>);

/// What a calibration run of a tool solves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunKind {
    /// The TCP: the gun turned about its fixed nozzle tip.
    Pivot,
    /// The spray axis: the gun kept aimed at one point (after the pivot run gave the TCP).
    Aim,
}

impl RunKind {
    fn noun(self) -> &'static str {
        match self {
            RunKind::Pivot => "pivot",
            RunKind::Aim => "aim",
        }
    }
}

/// A calibration run (pivot or aim) in progress.
#[derive(Debug)]
struct PivotRun {
    kind: RunKind,
    tool: String,
    started_ns: i64,
    poses: Vec<Isometry3<f64>>,
}

/// The aggregator's tools: the definitions fusion uses, recent fused marker positions, and the
/// pivot run.
#[derive(Debug)]
pub struct ToolsState {
    definitions: watch::Sender<Vec<ToolDefinition>>,
    /// The last grid ticks' seen (not predicted) marker positions, newest last.
    recent: Mutex<VecDeque<Tick>>,
    pivot: Mutex<Option<PivotRun>>,
}

impl ToolsState {
    pub fn new(tools: Vec<ToolDefinition>) -> Self {
        Self {
            definitions: watch::Sender::new(tools),
            recent: Mutex::new(VecDeque::with_capacity(RECENT_TICKS)),
            pivot: Mutex::new(None),
        }
    }

    /// The current definitions, by name.
    pub fn definitions(&self) -> Vec<ToolDefinition> {
        self.definitions.borrow().clone()
    }

    /// Adds or replaces (`Some`) or removes (`None`) the tool `name` in the live definitions.
    fn publish(&self, name: &str, tool: Option<ToolDefinition>) {
        self.definitions.send_modify(|defs| {
            defs.retain(|t| t.name != name);
            defs.extend(tool);
            defs.sort_by(|a, b| a.name.cmp(&b.name));
        });
    }

    /// The fusion task's post-stage for these tools.
    pub fn stage(&self) -> ToolsStage {
        let mut rx = self.definitions.subscribe();
        let bodies = RigidBodies::new(rx.borrow_and_update().clone());
        ToolsStage { bodies, rx }
    }

    /// Remembers the fused marker positions of `samples` and collects pivot poses.
    fn observe(&self, samples: &[FusedSample], tools: &[ToolDefinition]) {
        let is_tool = |name: &str| tools.iter().any(|t| t.name == name);
        {
            let mut recent = self.recent.lock().unwrap_or_else(|e| e.into_inner());
            for s in samples
                .iter()
                .filter(|s| !s.predicted && !is_tool(&s.target))
            {
                match recent.back_mut() {
                    Some((t, map)) if *t == s.t_ns => {
                        map.insert(s.target.clone(), s.position_m);
                    }
                    _ => {
                        if recent.len() == RECENT_TICKS {
                            recent.pop_front();
                        }
                        recent
                            .push_back((s.t_ns, HashMap::from([(s.target.clone(), s.position_m)])));
                    }
                }
            }
        }
        let mut pivot = self.pivot.lock().unwrap_or_else(|e| e.into_inner());
        let Some(run) = pivot.as_mut() else {
            return;
        };
        let Some(tool) = tools.iter().find(|t| t.name == run.tool) else {
            return;
        };
        for s in samples
            .iter()
            .filter(|s| s.target == run.tool && !s.predicted)
        {
            if run.poses.len() >= PIVOT_MAX_POSES || s.t_ns < run.started_ns {
                continue;
            }
            let Some(q) = s.orientation else { continue };
            // The tool sample is the TCP frame: the tool frame is turned back from it, and its
            // origin is behind the TCP.
            let q = q * tool.tool_from_tcp.inverse();
            let origin = s.position_m - q * tool.tcp_tool_m;
            run.poses
                .push(Isometry3::from_parts(Translation3::from(origin.coords), q));
        }
    }

    /// The newest tick at which every one of `markers` was seen, with their positions; or
    /// the markers missing from the newest tick.
    fn seen_together(&self, markers: &[String]) -> Result<Vec<(String, Point3<f64>)>, Vec<String>> {
        let recent = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        for (_, map) in recent.iter().rev() {
            let found: Option<Vec<(String, Point3<f64>)>> = markers
                .iter()
                .map(|m| map.get(m).map(|p| (m.clone(), *p)))
                .collect();
            if let Some(found) = found {
                return Ok(found);
            }
        }
        let newest = recent.back().map(|(_, m)| m);
        Err(markers
            .iter()
            .filter(|m| newest.is_none_or(|map| !map.contains_key(*m)))
            .cloned()
            .collect())
    }
}

/// The tools post-stage as the fusion task holds it: follows definition changes.
#[derive(Debug)]
pub struct ToolsStage {
    bodies: RigidBodies,
    rx: watch::Receiver<Vec<ToolDefinition>>,
}

impl ToolsStage {
    /// Adds the tools' samples to a batch of fused samples and feeds the REST side (recent
    /// positions for `define`, poses for a pivot run).
    pub fn run(&mut self, tools: &ToolsState, samples: &mut Vec<FusedSample>) {
        if self.rx.has_changed().unwrap_or(false) {
            self.bodies.set_tools(self.rx.borrow_and_update().clone());
        }
        self.bodies.apply(samples);
        if !samples.is_empty() {
            tools.observe(samples, self.bodies.tools());
        }
    }
}

/// Adds the current tools' samples to re-fused (smoothed) marker samples of a session.
pub fn add_to_refused(tools: &ToolsState, samples: &mut Vec<FusedSample>) {
    let defs = tools.definitions();
    if !defs.is_empty() {
        RigidBodies::new(defs).apply(samples);
    }
}

/// Parses a `--tool` flag: `NAME:MARKER=x,y,z;MARKER=x,y,z;MARKER=x,y,z[;tcp=x,y,z][;spray_axis=x,y,z]`
/// (tool-frame metres), e.g. `gun:blue=0,0,0;magenta=-0.11,0.065,-0.01;yellow=-0.11,-0.065,0.01;tcp=0.08,0,-0.05`;
/// `spray_axis=FROM>TO` takes the axis from marker FROM to marker TO (the gun's marker geometry).
pub fn parse_tool_flag(text: &str) -> Result<ToolDefinition, String> {
    let (name, rest) = text
        .split_once(':')
        .ok_or_else(|| format!("tool {text:?}: expected NAME:MARKER=x,y,z;..."))?;
    let name = name.trim();
    boothcap_protocol::check_name("tool name", name)?;
    let mut markers = Vec::new();
    let mut tcp = Vector3::zeros();
    let mut spray_axis = None;
    for part in rest.split(';').map(str::trim).filter(|p| !p.is_empty()) {
        let (key, value) = part
            .split_once('=')
            .ok_or_else(|| format!("tool {name}: {part:?} is not MARKER=x,y,z"))?;
        if key.trim() == "spray_axis"
            && let Some((from, to)) = value.split_once('>')
        {
            spray_axis = Some(TcpOrientation::MarkerAxis {
                from: from.trim().to_owned(),
                to: to.trim().to_owned(),
            });
            continue;
        }
        let v: Vec<f64> = value
            .split(',')
            .map(|c| c.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("tool {name}: {key}: {value:?} is not x,y,z in metres"))?;
        let [x, y, z] = v[..] else {
            return Err(format!(
                "tool {name}: {key}: {value:?} is not x,y,z in metres"
            ));
        };
        if key.trim() == "tcp" {
            tcp = Vector3::new(x, y, z);
        } else if key.trim() == "spray_axis" {
            spray_axis = Some(TcpOrientation::SprayAxis(Vector3::new(x, y, z)));
        } else {
            markers.push(ToolMarker {
                marker: key.trim().to_owned(),
                tool_m: Point3::new(x, y, z),
            });
        }
    }
    let tool = ToolDefinition::new(name, markers, tcp).map_err(|e| format!("tool {name}: {e}"))?;
    match spray_axis {
        Some(axis) => tool
            .with_tcp_orientation(&axis)
            .map_err(|e| format!("tool {name}: spray_axis: {e}")),
        None => Ok(tool),
    }
}

/// A tool as the REST contract shows it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct ToolView {
    pub name: String,
    pub markers: Vec<ToolMarkerView>,
    /// The TCP (the gun's nozzle) in the tool frame, metres.
    pub tcp_tool_m: [f64; 3],
    /// RMS residual of the pivot calibration that found the TCP, metres.
    pub pivot_rms_m: Option<f64>,
    /// `tool_from_tcp`'s rotation, w, x, y, z.
    pub tcp_quat_wxyz: [f64; 4],
    /// The spray direction (the TCP frame's z) in the tool frame.
    pub spray_axis_tool: [f64; 3],
}

/// One marker of a tool.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct ToolMarkerView {
    pub marker: String,
    /// Where the marker sits in the tool frame, metres.
    pub tool_m: [f64; 3],
}

/// A tool as the REST contract shows it.
pub fn tool_view(tool: &ToolDefinition) -> ToolView {
    let xyz = |v: &Vector3<f64>| [v.x, v.y, v.z];
    let q = &tool.tool_from_tcp;
    ToolView {
        name: tool.name.clone(),
        markers: tool
            .markers
            .iter()
            .map(|m| ToolMarkerView {
                marker: m.marker.clone(),
                tool_m: [m.tool_m.x, m.tool_m.y, m.tool_m.z],
            })
            .collect(),
        tcp_tool_m: xyz(&tool.tcp_tool_m),
        pivot_rms_m: tool.pivot_rms_m,
        tcp_quat_wxyz: [q.w, q.i, q.j, q.k],
        spray_axis_tool: xyz(&tool.spray_axis_tool()),
    }
}

/// A pivot or aim run as its start answers it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct ToolRun {
    pub tool: String,
    /// `pivot` or `aim`.
    pub kind: &'static str,
    /// Always `collecting`.
    pub state: &'static str,
    pub started_at: String,
}

/// What `POST /api/tools/{name}/aim/stop` answers: the stored tool and the aim solve.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct AimSolved {
    pub tool: ToolView,
    /// The point the gun was aimed at, booth frame, metres.
    pub target_booth_m: [f64; 3],
    pub spray_axis_tool: [f64; 3],
    pub rms_m: f64,
    pub poses: usize,
    /// Spread of the gun's attitudes over the run, degrees.
    pub spread_deg: f64,
    /// Nearest and farthest TCP distance from the target, metres.
    pub stand_off_m: [f64; 2],
}

/// What `POST /api/tools/{name}/pivot/stop` answers: the stored tool and the pivot solve.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct PivotSolved {
    pub tool: ToolView,
    /// The fixed point the tool turned about, booth frame, metres.
    pub pivot_booth_m: [f64; 3],
    pub rms_m: f64,
    pub poses: usize,
    /// How far the tool turned over the run, degrees.
    pub turn_deg: f64,
}

/// Why a tool operation failed; `crate::error` maps each to its status.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    /// The request's tool does not check (400).
    #[error("{0}")]
    Invalid(String),
    /// No tool of that name (404).
    #[error("no tool {0:?}")]
    NotFound(String),
    /// A pivot run is (not) running (409).
    #[error("{0}")]
    Conflict(String),
    /// The markers or poses do not make a tool (422).
    #[error("{0}")]
    Unsolvable(String),
    /// A solver task failed (500).
    #[error("{0}")]
    Internal(String),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

/// A tool name must be a valid name (as node and marker names).
pub fn check_tool_name(name: &str) -> Result<(), ToolError> {
    boothcap_protocol::check_name("tool name", name).map_err(ToolError::Invalid)
}

/// Stores a tool, makes fusion use it, and returns it as the API shows it.
async fn store(state: &AppState, tool: ToolDefinition) -> Result<ToolView, ToolError> {
    if tool.markers.iter().any(|m| m.marker == tool.name) {
        return Err(ToolError::Invalid(format!(
            "name: the tool {:?} must not be named like one of its markers",
            tool.name
        )));
    }
    state.storage.put_tool(&tool).await?;
    let body = tool_view(&tool);
    state.tools.publish(&tool.name.clone(), Some(tool));
    Ok(body)
}

/// Stores a tool defined by hand (`PUT /api/tools/{name}`); with the same TCP as before (only
/// the spray axis edited) it keeps its pivot RMS.
pub async fn put(state: &AppState, mut tool: ToolDefinition) -> Result<ToolView, ToolError> {
    if let Some(old) = state
        .tools
        .definitions()
        .into_iter()
        .find(|t| t.name == tool.name && t.tcp_tool_m == tool.tcp_tool_m)
    {
        tool.pivot_rms_m = old.pivot_rms_m;
    }
    store(state, tool).await
}

/// Defines and stores a tool from where its `markers` are seen together now.
pub async fn define(
    state: &AppState,
    name: String,
    markers: &[String],
    tcp: Vector3<f64>,
    orientation: &TcpOrientation,
) -> Result<ToolView, ToolError> {
    let observed = state.tools.seen_together(markers).map_err(|missing| {
        ToolError::Unsolvable(format!(
            "markers not seen now: {}; every marker of the tool must be in view of a camera",
            missing.join(", ")
        ))
    })?;
    let (tool, _) = ToolDefinition::from_observed(name, &observed, tcp).map_err(|e| {
        ToolError::Unsolvable(format!(
            "cannot define the tool from where its markers are now: {e}"
        ))
    })?;
    let tool = tool
        .with_tcp_orientation(orientation)
        .map_err(|e| ToolError::Invalid(e.to_string()))?;
    store(state, tool).await
}

/// Deletes a tool (and its pivot run).
pub async fn delete(state: &AppState, name: &str) -> Result<(), ToolError> {
    check_tool_name(name)?;
    if !state.storage.delete_tool(name).await? {
        return Err(ToolError::NotFound(name.to_owned()));
    }
    state.tools.publish(name, None);
    let mut pivot = state.tools.pivot.lock().unwrap_or_else(|e| e.into_inner());
    if pivot.as_ref().is_some_and(|r| r.tool == name) {
        *pivot = None;
    }
    Ok(())
}

fn known_tool(state: &AppState, name: &str) -> Result<ToolDefinition, ToolError> {
    check_tool_name(name)?;
    state
        .tools
        .definitions()
        .into_iter()
        .find(|t| t.name == name)
        .ok_or_else(|| ToolError::NotFound(name.to_owned()))
}

/// Starts collecting a calibration run of `kind` for tool `name`; returns the run.
pub fn run_start(state: &AppState, name: &str, kind: RunKind) -> Result<ToolRun, ToolError> {
    known_tool(state, name)?;
    let mut pivot = state.tools.pivot.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(run) = pivot.as_ref() {
        return Err(ToolError::Conflict(format!(
            "{} calibration of tool {:?} is running; stop it first",
            match run.kind {
                RunKind::Pivot => "a pivot",
                RunKind::Aim => "an aim",
            },
            run.tool
        )));
    }
    let started_ns = crate::now_ns();
    *pivot = Some(PivotRun {
        kind,
        tool: name.to_owned(),
        started_ns,
        poses: Vec::new(),
    });
    Ok(ToolRun {
        tool: name.to_owned(),
        kind: kind.noun(),
        state: "collecting",
        started_at: crate::storage::rfc3339(started_ns),
    })
}

/// Takes tool `name`'s run of `kind` out of the state: its poses.
fn take_run(state: &AppState, name: &str, kind: RunKind) -> Result<Vec<Isometry3<f64>>, ToolError> {
    let mut pivot = state.tools.pivot.lock().unwrap_or_else(|e| e.into_inner());
    if pivot
        .as_ref()
        .is_none_or(|r| r.tool != name || r.kind != kind)
    {
        let noun = kind.noun();
        return Err(ToolError::Conflict(format!(
            "no {noun} calibration of tool {name:?} is running; POST /api/tools/{name}/{noun}/start first"
        )));
    }
    Ok(pivot.take().map(|r| r.poses).unwrap_or_default())
}

/// Ends tool `name`'s aim run and solves its spray axis (with the TCP it has); the tool is
/// stored with its TCP frame turned onto that axis.
pub async fn aim_stop(state: &AppState, name: &str) -> Result<AimSolved, ToolError> {
    let tool = known_tool(state, name)?;
    let poses = take_run(state, name, RunKind::Aim)?;
    let (tcp, guess) = (tool.tcp_tool_m, tool.spray_axis_tool());
    let result = tokio::task::spawn_blocking(move || aim_calibration(&poses, &tcp, &guess))
        .await
        .map_err(|e| ToolError::Internal(e.to_string()))?
        .map_err(|e| ToolError::Unsolvable(e.to_string()))?;
    let tool = tool
        .with_spray_axis(result.spray_axis_tool)
        .map_err(|e| ToolError::Unsolvable(e.to_string()))?;
    let tool_body = store(state, tool).await?;
    let (p, a) = (result.target_booth_m, result.spray_axis_tool);
    Ok(AimSolved {
        tool: tool_body,
        target_booth_m: [p.x, p.y, p.z],
        spray_axis_tool: [a.x, a.y, a.z],
        rms_m: result.rms_m,
        poses: result.poses,
        spread_deg: result.spread_deg,
        stand_off_m: [result.stand_off_m.0, result.stand_off_m.1],
    })
}

/// Ends tool `name`'s pivot run and solves its TCP; the tool is stored with it.
pub async fn pivot_stop(state: &AppState, name: &str) -> Result<PivotSolved, ToolError> {
    let mut tool = known_tool(state, name)?;
    let poses = take_run(state, name, RunKind::Pivot)?;
    let result = tokio::task::spawn_blocking(move || pivot_calibration(&poses))
        .await
        .map_err(|e| ToolError::Internal(e.to_string()))?
        .map_err(|e| ToolError::Unsolvable(e.to_string()))?;
    tool.tcp_tool_m = result.tcp_tool_m;
    tool.pivot_rms_m = Some(result.rms_m);
    let tool_body = store(state, tool).await?;
    let p = result.pivot_booth_m;
    Ok(PivotSolved {
        tool: tool_body,
        pivot_booth_m: [p.x, p.y, p.z],
        rms_m: result.rms_m,
        poses: result.poses,
        turn_deg: result.turn_deg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tool_flags_parse_or_say_what_is_wrong() {
        let t = parse_tool_flag(
            "gun:blue=0,0,0;magenta=-0.11,0.065,-0.01;yellow=-0.11,-0.065,0.01;tcp=0.08,0,-0.05",
        )
        .expect("parses");
        assert_eq!(t.name, "gun");
        assert_eq!(t.markers.len(), 3);
        assert_eq!(t.tcp_tool_m, Vector3::new(0.08, 0.0, -0.05));
        // The spray axis by two of the gun's markers.
        let t = parse_tool_flag(
            "gun:blue=0,0,0;magenta=-0.11,0,0;yellow=-0.11,-0.065,0.01;spray_axis=magenta>blue",
        )
        .expect("parses");
        assert!((t.spray_axis_tool() - Vector3::x()).norm() < 1e-12);
        for (text, expect) in [
            (
                "gun:blue=0,0,0;magenta=-0.11,0,0;yellow=-0.1,-0.06,0;spray_axis=red>blue",
                "no marker \"red\"",
            ),
            ("gun", "NAME:MARKER"),
            ("gun:blue=0,0", "x,y,z"),
            ("gun:blue=0,0,0;red=1,0,0", "at least 3"),
            ("g un:a=0,0,0", "tool name"),
            ("gun:a=0,0,0;b=0.1,0,0;c=0.2,0,0", "one line"),
        ] {
            let e = parse_tool_flag(text).expect_err(text);
            assert!(e.contains(expect), "{text}: {e}");
        }
    }
}
