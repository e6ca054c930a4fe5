//! The part's mesh attached to a session (issue 18): uploads checked by reading them
//! (`boothcap_scan::read_mesh`) and stored as sent, and the mesh exports of a session: binary STL
//! and G-code sliced by PrusaSlicer (`boothcap-slicer`, on a blocking thread); and the film the
//! session's spray lays on it, with the gun's stand-off and angle (`boothcap_scan::spray`). No
//! HTTP here.

use std::path::PathBuf;

use boothcap_geometry::math::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use boothcap_scan::spray::ramp_rgb;
use boothcap_scan::{
    Deposition, FilmOptions, FilmStats, GunSample, Mesh, MeshFormat, MeshRaycaster, SprayGun,
    read_mesh, simulate_film, spray_geometry, write_mesh, write_ply_scalar,
};
use boothcap_slicer::{SLICER_ENV, SliceError, SliceOptions, Slicer};
use serde::Serialize;

use crate::export::ExportError;
use crate::storage::{Storage, StoredMesh};

/// The largest mesh file a session takes, bytes (a 4 mm scan of a car door is a few MB).
pub const MAX_MESH_BYTES: usize = 64 * 1024 * 1024;

/// What a session's mesh holds, as the REST API shows it.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct MeshInfo {
    pub session_id: i64,
    pub format: String,
    pub vertices: i64,
    pub triangles: i64,
    pub bytes: usize,
    pub uploaded_ns: i64,
}

impl From<&StoredMesh> for MeshInfo {
    fn from(m: &StoredMesh) -> Self {
        Self {
            session_id: m.session_id,
            format: m.format.clone(),
            vertices: m.vertices,
            triangles: m.triangles,
            bytes: m.data.len(),
            uploaded_ns: m.uploaded_ns,
        }
    }
}

/// The mesh formats a session's export can be (`export?format=`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshExport {
    Stl,
    Gcode,
}

impl MeshExport {
    /// The export format `name` if it is one of the mesh's.
    pub fn named(name: &str) -> Option<Self> {
        match name {
            "stl" => Some(Self::Stl),
            "gcode" => Some(Self::Gcode),
            _ => None,
        }
    }

    pub fn content_type(self) -> &'static str {
        match self {
            Self::Stl => "model/stl",
            Self::Gcode => "text/x-gcode; charset=utf-8",
        }
    }

    pub fn extension(self) -> &'static str {
        match self {
            Self::Stl => "stl",
            Self::Gcode => "gcode",
        }
    }
}

fn parse_format(name: &str) -> Result<MeshFormat, ExportError> {
    match name.trim().to_ascii_lowercase().as_str() {
        "stl" => Ok(MeshFormat::Stl),
        "ply" => Ok(MeshFormat::Ply),
        "obj" => Ok(MeshFormat::Obj),
        other => Err(ExportError::BadOption(format!(
            "option `format`: {other:?} is not a mesh format: expected stl, ply or obj"
        ))),
    }
}

fn format_name(format: MeshFormat) -> &'static str {
    match format {
        MeshFormat::Stl => "stl",
        MeshFormat::Ply => "ply",
        MeshFormat::Obj => "obj",
    }
}

/// Attaches the mesh file `data` (in `format`: stl, ply or obj; metres, the session's frame)
/// to session `id`, replacing any it had; `None` when there is no such session.
pub async fn attach(
    storage: &Storage,
    id: i64,
    format: &str,
    data: Vec<u8>,
) -> Result<Option<MeshInfo>, ExportError> {
    let format = parse_format(format)?;
    if storage.session(id).await?.is_none() {
        return Ok(None);
    }
    let (data, mesh) = tokio::task::spawn_blocking(move || {
        let mesh = read_mesh(&data, format);
        (data, mesh)
    })
    .await
    .map_err(|e| ExportError::Internal(format!("reading the mesh: {e}")))?;
    let mesh = mesh.map_err(|e| ExportError::BadOption(format!("the mesh: {e}")))?;
    let stored = StoredMesh {
        session_id: id,
        format: format_name(format).to_owned(),
        data,
        vertices: mesh.vertices_m.len() as i64,
        triangles: mesh.triangles.len() as i64,
        uploaded_ns: crate::now_ns(),
    };
    storage.put_mesh(&stored).await?;
    Ok(Some(MeshInfo::from(&stored)))
}

/// What session `id`'s mesh holds: `Ok(None)` without such a session, `NoData` without a mesh.
pub async fn info(storage: &Storage, id: i64) -> Result<Option<MeshInfo>, ExportError> {
    if storage.session(id).await?.is_none() {
        return Ok(None);
    }
    let mesh = storage.mesh(id).await?.ok_or_else(|| no_mesh(id))?;
    Ok(Some(MeshInfo::from(&mesh)))
}

fn no_mesh(id: i64) -> ExportError {
    ExportError::NoData(format!(
        "session {id} has no mesh: attach one with PUT /api/sessions/{id}/mesh?format=stl|ply|obj"
    ))
}

/// The stored mesh of session `id`, read: `Ok(None)` without such a session.
async fn load(storage: &Storage, id: i64) -> Result<Option<Mesh>, ExportError> {
    if storage.session(id).await?.is_none() {
        return Ok(None);
    }
    let stored = storage.mesh(id).await?.ok_or_else(|| no_mesh(id))?;
    let format = parse_format(&stored.format)?;
    let mesh = tokio::task::spawn_blocking(move || read_mesh(&stored.data, format))
        .await
        .map_err(|e| ExportError::Internal(format!("reading the mesh: {e}")))?
        .map_err(|e| ExportError::Internal(format!("the stored mesh: {e}")))?;
    Ok(Some(mesh))
}

/// Session `id`'s mesh as `kind`: binary STL (metres), or G-code sliced by the slicer that
/// `BOOTHCAP_SLICER` names or `prusa-slicer` on `PATH`, with boothcap's default profile (the
/// mesh's z up). `Ok(None)` without such a session.
pub async fn export(
    storage: &Storage,
    id: i64,
    kind: MeshExport,
) -> Result<Option<Vec<u8>>, ExportError> {
    let Some(mesh) = load(storage, id).await? else {
        return Ok(None);
    };
    let bytes = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, ExportError> {
        match kind {
            MeshExport::Stl => {
                let mut out = Vec::with_capacity(84 + 50 * mesh.triangles.len());
                write_mesh(&mesh, MeshFormat::Stl, &mut out)
                    .map_err(|e| ExportError::Write(e.to_string()))?;
                Ok(out)
            }
            MeshExport::Gcode => {
                let configured = std::env::var_os(SLICER_ENV).map(PathBuf::from);
                let slicer = Slicer::locate(configured.as_deref()).map_err(slice_error)?;
                let sliced = slicer
                    .slice(&mesh, &SliceOptions::default())
                    .map_err(slice_error)?;
                Ok(sliced.gcode.into_bytes())
            }
        }
    })
    .await
    .map_err(|e| ExportError::Internal(format!("the mesh export: {e}")))??;
    Ok(Some(bytes))
}

/// A slicer that is missing is the server's set-up (503); one that fails on the mesh is about
/// the mesh (422).
fn slice_error(e: SliceError) -> ExportError {
    match e {
        SliceError::NotFound { .. }
        | SliceError::NotExecutable { .. }
        | SliceError::Spawn { .. } => ExportError::Unavailable(e.to_string()),
        SliceError::EmptyMesh | SliceError::Failed { .. } | SliceError::NoLayers { .. } => {
            ExportError::NoData(e.to_string())
        }
        SliceError::TimedOut { .. } | SliceError::Io { .. } => ExportError::Internal(e.to_string()),
    }
}

/// The spray-gun model and target film of a film simulation (`export?format=film` and
/// `GET /api/sessions/{id}/film`); every option has a default.
#[derive(Clone, Debug, PartialEq)]
pub struct FilmQuery {
    /// The rigid body that is the gun (default: the target with the most oriented samples).
    pub target: Option<String>,
    pub cone_half_angle_deg: f64,
    pub flow_m3ps: f64,
    pub transfer_efficiency: f64,
    pub deposition: Deposition,
    pub target_min_um: f64,
    pub target_max_um: f64,
}

impl Default for FilmQuery {
    /// A hand-held air spray gun: 20° half angle, 200 ml/min of paint at 40 % solids, 60 %
    /// transfer efficiency, beta profile β = 2.5; a 15–30 µm target.
    fn default() -> Self {
        Self {
            target: None,
            cone_half_angle_deg: 20.0,
            flow_m3ps: 200e-6 / 60.0 * 0.4,
            transfer_efficiency: 0.6,
            deposition: Deposition::Beta { beta: 2.5 },
            target_min_um: 15.0,
            target_max_um: 30.0,
        }
    }
}

/// The query names [`FilmQuery::parse`] takes.
pub const FILM_OPTIONS: &[&str] = &[
    "target",
    "cone_half_angle_deg",
    "flow_m3ps",
    "transfer_efficiency",
    "profile",
    "sigma",
    "beta",
    "target_min_um",
    "target_max_um",
];

impl FilmQuery {
    /// Parses `name=value` pairs (`format` is skipped): `profile=beta|gaussian` with `beta=`
    /// or `sigma=`.
    pub fn parse<'a>(
        pairs: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<Self, ExportError> {
        let mut q = Self::default();
        let (mut profile, mut sigma, mut beta) = (None, 0.5, 2.5);
        for (name, value) in pairs {
            let num = || crate::export::number(name, value, 0.0);
            match name {
                "format" => {}
                "target" => q.target = Some(value.to_owned()),
                "cone_half_angle_deg" => q.cone_half_angle_deg = num()?,
                "flow_m3ps" => q.flow_m3ps = num()?,
                "transfer_efficiency" => q.transfer_efficiency = num()?,
                "profile" => profile = Some(value.to_owned()),
                "sigma" => sigma = num()?,
                "beta" => beta = num()?,
                "target_min_um" => q.target_min_um = num()?,
                "target_max_um" => q.target_max_um = num()?,
                other => {
                    return Err(ExportError::BadOption(format!(
                        "unknown option `{other}` of the film; expected one of: {}",
                        FILM_OPTIONS.join(", ")
                    )));
                }
            }
        }
        q.deposition = match profile.as_deref() {
            None | Some("beta") => Deposition::Beta { beta },
            Some("gaussian") => Deposition::Gaussian { sigma },
            Some(other) => {
                return Err(ExportError::BadOption(format!(
                    "option `profile`: {other:?} is not beta or gaussian"
                )));
            }
        };
        if q.target_max_um < q.target_min_um {
            return Err(ExportError::BadOption(
                "option `target_max_um` is below `target_min_um`".to_owned(),
            ));
        }
        Ok(q)
    }

    fn gun(&self) -> Result<SprayGun, ExportError> {
        SprayGun::new(
            self.cone_half_angle_deg.to_radians(),
            self.flow_m3ps,
            self.transfer_efficiency,
            self.deposition,
        )
        .map_err(|e| ExportError::BadOption(format!("the spray gun: {e}")))
    }
}

/// Mean, least and greatest of some values (`null`s without any).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Range {
    pub mean: Option<f64>,
    pub min: Option<f64>,
    pub max: Option<f64>,
}

impl Range {
    fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        Self {
            mean: Some(values.iter().sum::<f64>() / values.len() as f64),
            min: Some(values.iter().copied().fold(f64::INFINITY, f64::min)),
            max: Some(values.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
        }
    }
}

/// The film a session's spray lays on its mesh, and the gun's stand-off and angle to it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FilmReport {
    pub target: String,
    /// The gun's oriented samples used.
    pub samples: usize,
    /// How long the trigger was on, seconds.
    pub spray_s: f64,
    pub target_min_um: f64,
    pub target_max_um: f64,
    /// The film's figures (min/mean/max/std, uniformity, coverage, thin and thick fractions,
    /// area), as fields of the report.
    #[serde(flatten)]
    pub stats: FilmStats,
    /// Samples taken while spraying whose spray axis met the mesh (within 2 m).
    pub samples_on_surface: usize,
    /// Their stand-off from the TCP along the spray axis to the surface, metres.
    pub stand_off_m: Range,
    /// Their angle between the spray axis and the surface normal, degrees.
    pub angle_to_normal_deg: Range,
    /// The mesh coloured by thickness with `thickness_um` per vertex (binary PLY).
    #[serde(skip)]
    pub ply: Vec<u8>,
}

/// The spray intervals of a session's events, seconds from its start: each `spray_on` to
/// the next `spray_off` (or to `end_s`).
fn spray_intervals(events: &[crate::storage::EventRow], end_s: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut on: Option<f64> = None;
    for e in events {
        match e.kind.as_str() {
            "spray_on" if on.is_none() => on = Some(e.t_s),
            "spray_off" => {
                if let Some(t) = on.take() {
                    out.push((t, e.t_s));
                }
            }
            _ => {}
        }
    }
    if let Some(t) = on {
        out.push((t, end_s));
    }
    out
}

/// The film session `id`'s spray lays on its mesh (in the frame of the session's path: booth,
/// or robot when calibrated): the gun's oriented samples
/// (TCP position and orientation, z the spray axis) integrated with `query`'s gun while the
/// session's spray events say the trigger was on. `Ok(None)` without such a session.
pub async fn film(
    storage: &Storage,
    id: i64,
    query: &FilmQuery,
) -> Result<Option<FilmReport>, ExportError> {
    let Some(session) = storage.session(id).await? else {
        return Ok(None);
    };
    let Some(mesh) = load(storage, id).await? else {
        return Ok(None);
    };
    let gun = query.gun()?;
    // The frame of the session's path.csv: the robot's when the session was recorded with one
    // calibrated, the booth's otherwise; the mesh must be in the same.
    let (path, _) = crate::export::session_path(storage, id).await?;
    let events = storage.events(id, session.started_at_ns).await?;
    let target = match &query.target {
        Some(t) => t.clone(),
        None => {
            let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
            for s in path.iter().filter(|s| s.orientation.is_some()) {
                *counts.entry(s.target.as_str()).or_default() += 1;
            }
            counts
                .into_iter()
                .max_by_key(|&(_, n)| n)
                .map(|(t, _)| t.to_owned())
                .ok_or_else(|| {
                    ExportError::NoData(format!(
                        "session {id} has no oriented samples (a tool's poses) to spray from"
                    ))
                })?
        }
    };
    let samples: Vec<GunSample> = path
        .iter()
        .filter(|s| s.target == target)
        .filter_map(|s| {
            let [w, x, y, z] = s.orientation?;
            let rotation = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
            Some(GunSample {
                t_s: (s.t_ns - session.started_at_ns) as f64 * 1e-9,
                world_from_tcp: Isometry3::from_parts(
                    Translation3::new(s.position_m[0], s.position_m[1], s.position_m[2]),
                    rotation,
                ),
            })
        })
        .collect();
    if samples.len() < 2 {
        return Err(ExportError::NoData(format!(
            "session {id} has {} oriented samples of {target:?}: a film needs two or more",
            samples.len()
        )));
    }
    let end_s = samples.last().map_or(0.0, |s| s.t_s);
    let on = spray_intervals(&events, end_s);
    let query = query.clone();
    let report = tokio::task::spawn_blocking(move || -> Result<FilmReport, ExportError> {
        let film = simulate_film(&mesh, &gun, &samples, &on, &FilmOptions::default())
            .map_err(|e| ExportError::BadOption(format!("the film: {e}")))?;
        let stats = film.stats(query.target_min_um, query.target_max_um, |_| true);
        let caster = MeshRaycaster::new(&mesh);
        let (mut stand_offs, mut angles) = (Vec::new(), Vec::new());
        for s in &samples {
            if !on.iter().any(|&(a, b)| s.t_s >= a && s.t_s <= b) {
                continue;
            }
            if let Some(g) = spray_geometry(&caster, &s.world_from_tcp, 2.0) {
                stand_offs.push(g.stand_off_m);
                angles.push(g.angle_to_normal_rad.to_degrees());
            }
        }
        let top = query.target_max_um * 1.25;
        let values: Vec<f32> = film.thickness_um.iter().map(|&h| h as f32).collect();
        let colours: Vec<[u8; 3]> = film
            .thickness_um
            .iter()
            .map(|&h| ramp_rgb(h, 0.0, top))
            .collect();
        let mut ply = Vec::new();
        write_ply_scalar(&mesh, "thickness_um", &values, &colours, &mut ply)
            .map_err(|e| ExportError::Write(e.to_string()))?;
        Ok(FilmReport {
            target: String::new(),
            samples: samples.len(),
            spray_s: film.spray_s,
            target_min_um: query.target_min_um,
            target_max_um: query.target_max_um,
            stats,
            samples_on_surface: stand_offs.len(),
            stand_off_m: Range::of(&stand_offs),
            angle_to_normal_deg: Range::of(&angles),
            ply,
        })
    })
    .await
    .map_err(|e| ExportError::Internal(format!("the film: {e}")))??;
    Ok(Some(FilmReport { target, ..report }))
}

/// The path CSV's stand-off and angle columns for `samples` (in the frame of the session's
/// path): per oriented sample whose spray axis meets session `id`'s mesh within 2 m, the
/// stand-off (metres) and the angle to the surface normal (degrees). `Ok(None)` when the session
/// has no mesh (its CSV keeps the stable columns only).
pub async fn spray_columns(
    storage: &Storage,
    id: i64,
    samples: &[boothcap_formats::PathSample],
) -> Result<Option<Vec<Option<(f64, f64)>>>, ExportError> {
    if storage.mesh(id).await?.is_none() {
        return Ok(None);
    }
    let Some(mesh) = load(storage, id).await? else {
        return Ok(None);
    };
    let poses: Vec<Option<Isometry3<f64>>> = samples
        .iter()
        .map(|s| {
            let [w, x, y, z] = s.orientation?;
            Some(Isometry3::from_parts(
                Translation3::new(s.position_m[0], s.position_m[1], s.position_m[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            ))
        })
        .collect();
    let cells = tokio::task::spawn_blocking(move || {
        let caster = MeshRaycaster::new(&mesh);
        poses
            .iter()
            .map(|pose| {
                let g = spray_geometry(&caster, pose.as_ref()?, 2.0)?;
                Some((g.stand_off_m, g.angle_to_normal_rad.to_degrees()))
            })
            .collect::<Vec<_>>()
    })
    .await
    .map_err(|e| ExportError::Internal(format!("the spray columns: {e}")))?;
    Ok(Some(cells))
}
