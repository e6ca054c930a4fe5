//! `boothcap gcode MESH --out FILE.gcode`: a mesh file (STL, PLY or OBJ; boothcap's are in
//! metres) sliced into G-code by PrusaSlicer with boothcap's default profile or the user's
//! (`boothcap-slicer`).

use std::path::PathBuf;

use anyhow::{Context, bail};
use boothcap_geometry::math::{Isometry3, UnitQuaternion, Vector3};
use boothcap_scan::{MeshFormat, read_mesh};
use boothcap_slicer::{SliceOptions, Slicer};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The mesh to slice (.stl, .ply or .obj, by its extension).
    pub mesh: PathBuf,
    /// The G-code file to write.
    #[arg(long, short = 'o', env = "BOOTHCAP_OUT")]
    pub out: PathBuf,
    /// The slicer program, a path or a name on PATH (default: prusa-slicer on PATH).
    #[arg(long, env = "BOOTHCAP_SLICER")]
    pub slicer: Option<PathBuf>,
    /// A PrusaSlicer profile (.ini) instead of boothcap's default (FFF, 0.4 mm nozzle, 0.2 mm
    /// layers: server/slicer/profiles/boothcap-fff-0.2mm.ini, built into the binary).
    #[arg(long, env = "BOOTHCAP_SLICER_PROFILE")]
    pub profile: Option<PathBuf>,
    /// The unit of the mesh's coordinates: m (boothcap's meshes) or mm (most CAD and printing
    /// tools' STL files).
    #[arg(long, env = "BOOTHCAP_MESH_UNITS", default_value = "m")]
    pub units: String,
    /// The mesh's axis that points up on the printer's bed: x, y, z, -x, -y or -z (a hand-held
    /// scan in its first camera's frame has -y up).
    #[arg(
        long,
        env = "BOOTHCAP_UP",
        default_value = "z",
        allow_hyphen_values = true
    )]
    pub up: String,
    /// Stop the slicer after this many seconds.
    #[arg(long, env = "BOOTHCAP_SLICER_TIMEOUT_S", default_value_t = 600.0)]
    pub timeout_s: f64,
    /// Print one JSON object: {"layers", "first_layer_z_mm", "last_layer_z_mm", ...}.
    #[arg(long, env = "BOOTHCAP_JSON")]
    pub json: bool,
}

/// The rotation that turns the mesh's `up` axis onto +z.
fn up_rotation(up: &str) -> anyhow::Result<Isometry3<f64>> {
    let axis = match up {
        "x" | "+x" => Vector3::x(),
        "y" | "+y" => Vector3::y(),
        "z" | "+z" => Vector3::z(),
        "-x" => -Vector3::x(),
        "-y" => -Vector3::y(),
        "-z" => -Vector3::z(),
        _ => bail!("--up takes x, y, z, -x, -y or -z, not {up:?}"),
    };
    // rotation_between has no unique answer for opposite vectors: turn -z over about x.
    let rotation = UnitQuaternion::rotation_between(&axis, &Vector3::z()).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    Ok(Isometry3::from_parts(Vector3::zeros().into(), rotation))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let format = MeshFormat::from_path(&args.mesh)?;
    let mm_per_unit = match args.units.as_str() {
        "m" => 1000.0,
        "mm" => 1.0,
        other => bail!("--units takes m or mm, not {other:?}"),
    };
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        bail!("--timeout-s must be a positive number of seconds");
    }
    let bytes =
        std::fs::read(&args.mesh).with_context(|| format!("reading {}", args.mesh.display()))?;
    let mesh = read_mesh(&bytes, format).with_context(|| format!("{}", args.mesh.display()))?;
    let mesh = mesh.transformed(&up_rotation(&args.up)?);
    let profile_ini = match &args.profile {
        Some(p) => Some(
            std::fs::read_to_string(p)
                .with_context(|| format!("reading profile {}", p.display()))?,
        ),
        None => None,
    };
    let slicer = Slicer::locate(args.slicer.as_deref())?;
    let sliced = slicer.slice(
        &mesh,
        &SliceOptions {
            profile_ini,
            mm_per_unit,
            timeout: std::time::Duration::from_secs_f64(args.timeout_s),
        },
    )?;
    std::fs::write(&args.out, &sliced.gcode)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let (lo, hi) = mesh
        .vertices_m
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[2]), hi.max(p[2]))
        });
    let first = sliced.layers_z_mm.first().copied().unwrap_or(f64::NAN);
    let last = sliced.layers_z_mm.last().copied().unwrap_or(f64::NAN);
    let height_mm = f64::from(hi - lo) * f64::from(mm_per_unit);
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "layers": sliced.layers_z_mm.len(),
                "first_layer_z_mm": first,
                "last_layer_z_mm": last,
                "mesh_height_mm": height_mm,
                "triangles": mesh.triangles.len(),
                "seconds": sliced.seconds,
                "bytes": sliced.gcode.len(),
                "slicer": slicer.program,
            })
        );
    } else {
        println!(
            "{} layers from {first:.2} to {last:.2} mm (mesh {height_mm:.1} mm tall), sliced by {} in {:.1} s -> {}",
            sliced.layers_z_mm.len(),
            slicer.program.display(),
            sliced.seconds,
            args.out.display()
        );
    }
    Ok(())
}
