//! G-code from a mesh through a real slicer, the seed's way: PrusaSlicer's headless CLI (Debian
//! packages it as `prusa-slicer`) run on the mesh written as binary STL in millimetres, with
//! boothcap's default profile ([`DEFAULT_PROFILE_INI`]: FFF, 0.4 mm nozzle, 0.2 mm layers) or
//! the caller's, in a temporary directory of its own; the G-code comes back as text with its
//! layer heights read from the slicer's `;Z:` marks.
//!
//! This crate runs a program and touches files (a temporary directory), which `boothcap-scan`
//! must not; it does no async and no network. Callers on an async runtime run [`Slicer::slice`]
//! on a blocking thread.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use boothcap_scan::{Mesh, write_stl_scaled};
use thiserror::Error;

/// boothcap's default profile (`profiles/boothcap-fff-0.2mm.ini`, README "G-code"): a generic FFF
/// printer with a 0.4 mm nozzle and 0.2 mm layers on a 500 mm bed.
pub const DEFAULT_PROFILE_INI: &str = include_str!("../profiles/boothcap-fff-0.2mm.ini");

/// The environment variable that names the slicer program (a path, or a name on `PATH`).
pub const SLICER_ENV: &str = "BOOTHCAP_SLICER";

/// The program names looked for on `PATH`, in order (Debian's package, then the upstream
/// AppImage's usual name).
pub const SLICER_NAMES: [&str; 2] = ["prusa-slicer", "PrusaSlicer"];

/// Why a mesh could not be sliced.
#[derive(Debug, Error)]
pub enum SliceError {
    #[error(
        "no slicer found: none of {names:?} is on PATH; install PrusaSlicer (Debian: \
         `apt-get install --no-install-recommends prusa-slicer`) or name it with --slicer or \
         {SLICER_ENV}"
    )]
    NotFound { names: Vec<&'static str> },
    #[error("the configured slicer {path:?} ({source_of}) is not an executable file")]
    NotExecutable { path: PathBuf, source_of: String },
    #[error("could not start the slicer {program:?}: {source}")]
    Spawn {
        program: PathBuf,
        source: std::io::Error,
    },
    #[error("the slicer {program:?} failed ({status}): {stderr}")]
    Failed {
        program: PathBuf,
        status: String,
        stderr: String,
    },
    #[error("the slicer {program:?} took longer than {seconds} s and was stopped")]
    TimedOut { program: PathBuf, seconds: f64 },
    #[error("the slicer {program:?} wrote G-code without layers (no `;Z:` marks)")]
    NoLayers { program: PathBuf },
    #[error("the mesh has no triangles to slice")]
    EmptyMesh,
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> SliceError {
    let what = what.into();
    move |source| SliceError::Io { what, source }
}

/// How to slice.
#[derive(Clone, Debug)]
pub struct SliceOptions {
    /// The profile's text (PrusaSlicer `.ini`); `None` for [`DEFAULT_PROFILE_INI`].
    pub profile_ini: Option<String>,
    /// Millimetres per unit of the mesh's coordinates: 1000 for boothcap's meshes (metres).
    pub mm_per_unit: f32,
    /// The slicer is stopped after this long.
    pub timeout: Duration,
}

impl Default for SliceOptions {
    fn default() -> Self {
        Self {
            profile_ini: None,
            mm_per_unit: 1000.0,
            timeout: Duration::from_secs(600),
        }
    }
}

/// A sliced mesh.
#[derive(Clone, Debug)]
pub struct Sliced {
    pub gcode: String,
    /// Each layer's print height in the G-code's frame (the bed at 0), millimetres, in order.
    pub layers_z_mm: Vec<f64>,
    /// The slicer's wall-clock time, seconds.
    pub seconds: f64,
}

/// A slicer program found on this machine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Slicer {
    pub program: PathBuf,
}

impl Slicer {
    /// The slicer `configured` names (a `--slicer` flag, or [`SLICER_ENV`] read by the caller), a
    /// path or a program name looked up on `PATH`; without one, the first of [`SLICER_NAMES`] on
    /// `PATH`.
    pub fn locate(configured: Option<&Path>) -> Result<Self, SliceError> {
        let path_var = std::env::var_os("PATH").unwrap_or_default();
        let on_path = |name: &Path| {
            std::env::split_paths(&path_var)
                .map(|dir| dir.join(name))
                .find(|p| is_executable(p))
        };
        match configured {
            Some(c) if c.components().count() > 1 || c.is_absolute() => {
                if is_executable(c) {
                    Ok(Self {
                        program: c.to_path_buf(),
                    })
                } else {
                    Err(SliceError::NotExecutable {
                        path: c.to_path_buf(),
                        source_of: "--slicer or BOOTHCAP_SLICER".to_owned(),
                    })
                }
            }
            Some(name) => on_path(name)
                .map(|program| Self { program })
                .ok_or_else(|| SliceError::NotExecutable {
                    path: name.to_path_buf(),
                    source_of: "--slicer or BOOTHCAP_SLICER, not found on PATH".to_owned(),
                }),
            None => SLICER_NAMES
                .iter()
                .find_map(|n| on_path(Path::new(n)))
                .map(|program| Self { program })
                .ok_or(SliceError::NotFound {
                    names: SLICER_NAMES.to_vec(),
                }),
        }
    }

    /// Slices `mesh` (its z up: the slicer lays it on the bed and centres it) and returns the
    /// G-code. The slicer runs in a temporary directory that is removed afterwards, with its
    /// settings directory there too (nothing of the user's PrusaSlicer set-up is read or
    /// written).
    pub fn slice(&self, mesh: &Mesh, options: &SliceOptions) -> Result<Sliced, SliceError> {
        if mesh.triangles.is_empty() {
            return Err(SliceError::EmptyMesh);
        }
        let dir = tempfile::Builder::new()
            .prefix("boothcap-slice-")
            .tempdir()
            .map_err(io("creating a temporary directory"))?;
        let stl = dir.path().join("part.stl");
        let ini = dir.path().join("profile.ini");
        let gcode = dir.path().join("part.gcode");
        let mut bytes = Vec::with_capacity(84 + 50 * mesh.triangles.len());
        write_stl_scaled(
            mesh,
            options.mm_per_unit,
            "boothcap mesh for slicing, binary STL, millimetres",
            &mut bytes,
        )
        .map_err(io("writing the STL"))?;
        std::fs::write(&stl, bytes).map_err(io(format!("writing {}", stl.display())))?;
        let profile = options
            .profile_ini
            .as_deref()
            .unwrap_or(DEFAULT_PROFILE_INI);
        std::fs::write(&ini, profile).map_err(io(format!("writing {}", ini.display())))?;
        let stdout_path = dir.path().join("stdout.txt");
        let stderr_path = dir.path().join("stderr.txt");
        let file =
            |p: &Path| std::fs::File::create(p).map_err(io(format!("creating {}", p.display())));
        let started = Instant::now();
        // Output goes to files, not pipes, so a chatty slicer never blocks on a full pipe while
        // this thread waits for it with a deadline.
        let mut child = Command::new(&self.program)
            .arg("--loglevel")
            .arg("1")
            .arg("--datadir")
            .arg(dir.path().join("datadir"))
            .arg("--export-gcode")
            .arg("--load")
            .arg(&ini)
            .arg("--output")
            .arg(&gcode)
            .arg(&stl)
            .current_dir(dir.path())
            .stdin(Stdio::null())
            .stdout(file(&stdout_path)?)
            .stderr(file(&stderr_path)?)
            .spawn()
            .map_err(|source| SliceError::Spawn {
                program: self.program.clone(),
                source,
            })?;
        let status = loop {
            match child.try_wait().map_err(io("waiting for the slicer"))? {
                Some(status) => break status,
                None if started.elapsed() > options.timeout => {
                    // Best effort: it may have ended on its own in between.
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(SliceError::TimedOut {
                        program: self.program.clone(),
                        seconds: options.timeout.as_secs_f64(),
                    });
                }
                None => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        let seconds = started.elapsed().as_secs_f64();
        let output = std::fs::read_to_string(&gcode);
        if !status.success() || output.is_err() {
            let stderr = std::fs::read_to_string(&stderr_path).unwrap_or_default();
            let stdout = std::fs::read_to_string(&stdout_path).unwrap_or_default();
            return Err(SliceError::Failed {
                program: self.program.clone(),
                status: if status.success() {
                    "exited 0 without writing G-code".to_owned()
                } else {
                    status.to_string()
                },
                stderr: what_went_wrong(&stderr, &stdout),
            });
        }
        let gcode = output.map_err(io(format!("reading {}", gcode.display())))?;
        let layers_z_mm = layer_heights_mm(&gcode);
        if layers_z_mm.is_empty() {
            return Err(SliceError::NoLayers {
                program: self.program.clone(),
            });
        }
        Ok(Sliced {
            gcode,
            layers_z_mm,
            seconds,
        })
    }
}

fn is_executable(path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    }
    #[cfg(not(unix))]
    {
        path.is_file()
    }
}

/// The slicer's own words on a failure: its stderr without the start-up trace line it always
/// prints, else the end of its stdout; at most the last 20 lines.
fn what_went_wrong(stderr: &str, stdout: &str) -> String {
    let keep = |text: &str| -> Vec<String> {
        text.lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.contains("Initializing StaticPrintConfigs"))
            .map(str::to_owned)
            .collect()
    };
    let mut lines = keep(stderr);
    if lines.is_empty() {
        lines = keep(stdout);
    }
    if lines.is_empty() {
        return "(it printed nothing)".to_owned();
    }
    let from = lines.len().saturating_sub(20);
    lines[from..].join(" | ")
}

/// The layer heights of PrusaSlicer's (and Slic3r's) G-code, millimetres: the `;Z:` comment
/// written at each layer change.
pub fn layer_heights_mm(gcode: &str) -> Vec<f64> {
    gcode
        .lines()
        .filter_map(|l| l.strip_prefix(";Z:"))
        .filter_map(|z| z.trim().parse().ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layers_are_read_from_the_z_marks() {
        let g = ";LAYER_CHANGE\n;Z:0.2\n;HEIGHT:0.2\nG1 Z.2 F720\n;LAYER_CHANGE\n;Z:0.4\nG1 X1\n";
        assert_eq!(layer_heights_mm(g), vec![0.2, 0.4]);
        assert!(layer_heights_mm("G1 Z5\n").is_empty());
    }

    #[test]
    fn a_configured_slicer_that_is_not_there_is_named() {
        let err = Slicer::locate(Some(Path::new("/nonexistent/prusa-slicer"))).expect_err("none");
        assert!(
            err.to_string().contains("/nonexistent/prusa-slicer"),
            "{err}"
        );
        let err = Slicer::locate(Some(Path::new("no-such-slicer-here"))).expect_err("none");
        assert!(err.to_string().contains("not found on PATH"), "{err}");
    }

    #[test]
    fn the_default_profile_says_what_the_readme_says() {
        for line in [
            "printer_technology = FFF",
            "layer_height = 0.2",
            "nozzle_diameter = 0.4",
        ] {
            assert!(DEFAULT_PROFILE_INI.contains(line), "{line}");
        }
    }

    #[test]
    fn failures_keep_the_slicer_s_words() {
        let stderr =
            "[trace]   Initializing StaticPrintConfigs\n[error] The input is an empty file\n";
        assert_eq!(
            what_went_wrong(stderr, "10 => Processing"),
            "[error] The input is an empty file"
        );
        assert_eq!(what_went_wrong("", "bad.stl: failed"), "bad.stl: failed");
    }
}
