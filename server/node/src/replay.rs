//! Replay of recorded RGB-D frames: TUM RGB-D benchmark folders (`rgb.txt`, `depth.txt`, 16-bit
//! PNG depth at 5000 units per metre) and PCL TIFF sequences (`frame_<time>_depth.tiff` with
//! `frame_<time>_rgb.tiff`, millimetres, `intrinsics.xml`), timed by their timestamps, in real
//! time and looping.

use std::path::{Path, PathBuf};
use std::time::Duration;

use boothcap_formats::date::pcl_stamp_ns;
use boothcap_vision::{ColorImage, DepthImage, Intrinsics};

use crate::source::{Frame, FrameSource, SourceError, SourceInfo, system_now_ns};

/// The TUM RGB-D benchmark's published intrinsics (the ROS defaults of each Freiburg camera).
const TUM_FR1: [f64; 4] = [517.3, 516.5, 318.6, 255.3];
const TUM_FR2: [f64; 4] = [520.9, 521.0, 325.1, 249.7];
const TUM_FR3: [f64; 4] = [535.4, 539.2, 320.1, 247.6];
/// TUM depth PNGs hold 5000 units per metre.
const TUM_METRES_PER_UNIT: f32 = 1.0 / 5000.0;
/// TUM's `associate.py` default: colour and depth stamps at most 20 ms apart form a frame.
const TUM_MAX_ASSOCIATION_NS: i64 = 20_000_000;

/// One recorded frame on disk.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayEntry {
    /// The recording's timestamp of the frame (the depth image's), ns since the Unix epoch.
    pub t_ns: i64,
    pub color_path: PathBuf,
    pub depth_path: PathBuf,
}

/// Which kind of recording a folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReplayFormat {
    Tum,
    PclTiff,
}

/// Plays a recorded folder as a camera: frame `i` of loop `l` is stamped
/// `start + (t_i − t_0) + l · loop_ns` on the node's (system) clock and, in real time, delivered
/// no earlier than that.
pub struct ReplaySource {
    root: PathBuf,
    format: ReplayFormat,
    entries: Vec<ReplayEntry>,
    intrinsics: Intrinsics,
    metres_per_unit: f32,
    realtime: bool,
    next: usize,
    loops: i64,
    /// The node-clock time of the first frame of loop 0.
    start_ns: i64,
    /// One loop: the recording's span plus one typical frame interval.
    loop_ns: i64,
}

fn io_error(path: &Path, e: std::io::Error) -> SourceError {
    SourceError::Io {
        path: path.to_owned(),
        source: e,
    }
}

fn replay_error(path: &Path, why: impl Into<String>) -> SourceError {
    SourceError::Replay {
        path: path.to_owned(),
        why: why.into(),
    }
}

impl ReplaySource {
    /// Opens a TUM RGB-D folder or a PCL TIFF sequence, recognised by its files.
    pub fn open(root: &Path) -> Result<Self, SourceError> {
        let (format, entries, intrinsics_partial, metres_per_unit) =
            if root.join("rgb.txt").is_file() && root.join("depth.txt").is_file() {
                let entries = tum_entries(root)?;
                let k = tum_intrinsics(root)?;
                (ReplayFormat::Tum, entries, k, TUM_METRES_PER_UNIT)
            } else {
                let entries = pcl_entries(root)?;
                let (k, scale) = pcl_intrinsics(root)?;
                (ReplayFormat::PclTiff, entries, k, scale)
            };
        if entries.is_empty() {
            return Err(replay_error(root, "no frames"));
        }
        // The image size comes from the first depth image.
        let first_depth = decode_depth(&entries[0].depth_path, metres_per_unit)?;
        let [fx, fy, cx, cy] = intrinsics_partial;
        let intrinsics = Intrinsics {
            width: first_depth.width,
            height: first_depth.height,
            fx,
            fy,
            cx,
            cy,
        };
        let span_ns = entries[entries.len() - 1].t_ns - entries[0].t_ns;
        let typical_ns = if entries.len() > 1 {
            span_ns / (entries.len() as i64 - 1)
        } else {
            33_333_333
        };
        Ok(Self {
            root: root.to_owned(),
            format,
            entries,
            intrinsics,
            metres_per_unit,
            realtime: true,
            next: 0,
            loops: 0,
            start_ns: system_now_ns(),
            loop_ns: span_ns + typical_ns.max(1),
        })
    }

    /// Delivers frames as fast as they decode (still stamped on the recording's timeline)
    /// instead of waiting for each one's time: for tests and offline evaluation.
    pub fn without_pacing(mut self) -> Self {
        self.realtime = false;
        self
    }

    pub fn format(&self) -> ReplayFormat {
        self.format
    }

    pub fn entries(&self) -> &[ReplayEntry] {
        &self.entries
    }

    /// Decodes entry `index` (no timing): colour RGB8 and raw depth.
    pub fn load(&self, index: usize) -> Result<(ColorImage, DepthImage), SourceError> {
        let entry = self
            .entries
            .get(index)
            .ok_or_else(|| replay_error(&self.root, format!("no frame {index}")))?;
        let depth = decode_depth(&entry.depth_path, self.metres_per_unit)?;
        let color = decode_color(&entry.color_path)?;
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        for (what, size, path) in [
            ("depth", (depth.width, depth.height), &entry.depth_path),
            ("colour", (color.width, color.height), &entry.color_path),
        ] {
            if size != (w, h) {
                return Err(replay_error(
                    path,
                    format!("{what} is {}×{}, the sequence is {w}×{h}", size.0, size.1),
                ));
            }
        }
        Ok((color, depth))
    }
}

impl FrameSource for ReplaySource {
    fn info(&self) -> SourceInfo {
        let model = match self.format {
            ReplayFormat::Tum => "replay-tum",
            ReplayFormat::PclTiff => "replay-pcl",
        };
        SourceInfo {
            model: model.to_owned(),
            intrinsics: self.intrinsics,
            // Neither format's camera file carries a lens model: pinhole.
            distortion: Default::default(),
            // Both formats store depth registered to colour (OpenNI registration).
            depth_registered: true,
            depth_camera: None,
            colour_readout_ns: 0,
            booth_from_camera: None,
            correction_hint: None,
            markers: Vec::new(),
        }
    }

    fn now_ns(&self) -> i64 {
        system_now_ns()
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let index = self.next;
        let entry_offset_ns = self.entries[index].t_ns - self.entries[0].t_ns;
        let mut t_capture_ns = self.start_ns + self.loops * self.loop_ns + entry_offset_ns;
        if self.realtime {
            let now = system_now_ns();
            if now < t_capture_ns {
                std::thread::sleep(Duration::from_nanos((t_capture_ns - now) as u64));
            } else if now - t_capture_ns > 100_000_000 {
                // Decoding fell behind: move the timeline rather than stamp frames in the past.
                self.start_ns += now - t_capture_ns;
                t_capture_ns = now;
            }
        }
        let (color, depth) = self.load(index)?;
        self.next += 1;
        if self.next == self.entries.len() {
            self.next = 0;
            self.loops += 1;
        }
        Ok(Some(Frame {
            t_capture_ns,
            color,
            depth,
        }))
    }
}

fn decode(path: &Path) -> Result<image::DynamicImage, SourceError> {
    image::ImageReader::open(path)
        .map_err(|e| io_error(path, e))?
        .with_guessed_format()
        .map_err(|e| io_error(path, e))?
        .decode()
        .map_err(|e| replay_error(path, format!("cannot decode: {e}")))
}

fn decode_depth(path: &Path, metres_per_unit: f32) -> Result<DepthImage, SourceError> {
    DepthImage::from_dynamic_image(decode(path)?, metres_per_unit)
        .map_err(|e| replay_error(path, format!("not a 16-bit depth image: {e}")))
}

fn decode_color(path: &Path) -> Result<ColorImage, SourceError> {
    Ok(ColorImage::from_rgb_image(decode(path)?.to_rgb8()))
}

fn seconds_to_ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

/// `timestamp filename` lines of a TUM list, `#` comments skipped, sorted by time.
fn tum_list(root: &Path, name: &str) -> Result<Vec<(i64, PathBuf)>, SourceError> {
    let path = root.join(name);
    let text = std::fs::read_to_string(&path).map_err(|e| io_error(&path, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut fields = line.split_whitespace();
        let (Some(t), Some(file)) = (fields.next(), fields.next()) else {
            return Err(replay_error(
                &path,
                format!("line {}: expected `timestamp file`", i + 1),
            ));
        };
        let t_s: f64 = t
            .parse()
            .map_err(|_| replay_error(&path, format!("line {}: bad timestamp {t:?}", i + 1)))?;
        out.push((seconds_to_ns(t_s), root.join(file)));
    }
    out.sort_by_key(|(t, _)| *t);
    Ok(out)
}

/// Pairs each depth image with the nearest colour image within 20 ms (as TUM's `associate.py`).
fn tum_entries(root: &Path) -> Result<Vec<ReplayEntry>, SourceError> {
    let rgb = tum_list(root, "rgb.txt")?;
    let depth = tum_list(root, "depth.txt")?;
    let mut out = Vec::new();
    for (t_ns, depth_path) in depth {
        let i = rgb.partition_point(|(t, _)| *t < t_ns);
        let nearest = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| rgb.get(j))
            .min_by_key(|(t, _)| (t - t_ns).abs());
        if let Some((t_rgb, color_path)) = nearest
            && (t_rgb - t_ns).abs() <= TUM_MAX_ASSOCIATION_NS
        {
            out.push(ReplayEntry {
                t_ns,
                color_path: color_path.clone(),
                depth_path,
            });
        }
    }
    Ok(out)
}

/// `camera.json` (`{"fx", "fy", "cx", "cy"}`) if present, else the Freiburg camera named in the
/// folder's name (`freiburg1`/`fr1`, 2, 3).
fn tum_intrinsics(root: &Path) -> Result<[f64; 4], SourceError> {
    let json_path = root.join("camera.json");
    if json_path.is_file() {
        return camera_json(&json_path);
    }
    let name = root
        .canonicalize()
        .unwrap_or_else(|_| root.to_owned())
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    for (tags, k) in [
        (["freiburg1", "fr1"], TUM_FR1),
        (["freiburg2", "fr2"], TUM_FR2),
        (["freiburg3", "fr3"], TUM_FR3),
    ] {
        if tags.iter().any(|t| name.contains(t)) {
            return Ok(k);
        }
    }
    Err(replay_error(
        root,
        "cannot tell the camera: name the folder after its Freiburg camera (freiburg1/2/3) or \
         add camera.json with fx, fy, cx, cy",
    ))
}

fn camera_json(path: &Path) -> Result<[f64; 4], SourceError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_error(path, e))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| replay_error(path, format!("bad JSON: {e}")))?;
    let field = |name: &str| {
        value
            .get(name)
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| replay_error(path, format!("needs a number {name:?}")))
    };
    Ok([field("fx")?, field("fy")?, field("cx")?, field("cy")?])
}

/// `frame_<time>_depth.tiff` files with their `_rgb.tiff` partners, by time.
fn pcl_entries(root: &Path) -> Result<Vec<ReplayEntry>, SourceError> {
    let dir = std::fs::read_dir(root).map_err(|e| io_error(root, e))?;
    let mut out = Vec::new();
    for item in dir {
        let item = item.map_err(|e| io_error(root, e))?;
        let name = item.file_name().to_string_lossy().into_owned();
        let Some(stamp) = name
            .strip_prefix("frame_")
            .and_then(|rest| rest.strip_suffix("_depth.tiff"))
        else {
            continue;
        };
        let color_path = root.join(format!("frame_{stamp}_rgb.tiff"));
        if !color_path.is_file() {
            continue;
        }
        let t_ns = pcl_stamp_ns(stamp).ok_or_else(|| {
            replay_error(&item.path(), "time should look like 20121214T142255.814212")
        })?;
        out.push(ReplayEntry {
            t_ns,
            color_path,
            depth_path: item.path(),
        });
    }
    if out.is_empty() {
        return Err(replay_error(
            root,
            "neither a TUM folder (rgb.txt, depth.txt) nor a PCL sequence (frame_<time>_depth.tiff)",
        ));
    }
    out.sort_by_key(|e| e.t_ns);
    Ok(out)
}

/// The `<depth>` block of PCL's `intrinsics.xml` (focal lengths, principal point,
/// `z_multiplication_factor`), or the Kinect v1 defaults in millimetres without the file.
fn pcl_intrinsics(root: &Path) -> Result<([f64; 4], f32), SourceError> {
    let path = root.join("intrinsics.xml");
    if !path.is_file() {
        tracing::warn!(
            "{}: no intrinsics.xml, assuming Kinect v1 defaults",
            root.display()
        );
        let k = Intrinsics::kinect_v1();
        return Ok(([k.fx, k.fy, k.cx, k.cy], 0.001));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| io_error(&path, e))?;
    let cam = boothcap_formats::camera::read_pcl_intrinsics(&text)
        .map_err(|e| replay_error(&path, e.to_string()))?;
    let k = cam.color;
    Ok(([k.fx, k.fy, k.cx, k.cy], cam.depth_scale_m.unwrap_or(0.001)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared_data(dir: &str) -> Option<PathBuf> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data")
            .join(dir);
        if path.is_dir() {
            Some(path)
        } else {
            eprintln!("skipping: {} not present", path.display());
            None
        }
    }

    #[test]
    fn replays_the_pcl_kinect_sequence() {
        let Some(root) = shared_data("pcl-kinect-v1") else {
            return;
        };
        let mut source = ReplaySource::open(&root).expect("open");
        assert_eq!(source.format(), ReplayFormat::PclTiff);
        let info = source.info();
        assert_eq!(
            info.intrinsics,
            Intrinsics {
                width: 640,
                height: 480,
                fx: 525.0,
                fy: 525.0,
                cx: 320.0,
                cy: 240.0
            }
        );
        assert!(info.depth_registered);
        let start = std::time::Instant::now();
        let frames: Vec<Frame> = (0..3)
            .map(|_| source.next_frame().expect("frame").expect("not finite"))
            .collect();
        // Real time: the three frames span the recording's 0.518 s.
        let elapsed_s = start.elapsed().as_secs_f64();
        assert!(elapsed_s > 0.45, "{elapsed_s}");
        let entries = source.entries();
        for (frame, entry) in frames.iter().zip(entries) {
            assert_eq!(
                frame.t_capture_ns - frames[0].t_capture_ns,
                entry.t_ns - entries[0].t_ns
            );
            assert_eq!((frame.depth.width, frame.depth.height), (640, 480));
            assert_eq!(frame.color.data.len(), 640 * 480 * 3);
            assert_eq!(frame.depth.metres_per_unit, 0.001);
        }
        let valid = frames[0].depth.data.iter().filter(|&&d| d != 0).count();
        let fraction = valid as f64 / (640.0 * 480.0);
        assert!((fraction - 0.884).abs() < 0.0005, "{fraction}");
        // Then it loops, one frame interval after the last.
        let again = source
            .without_pacing()
            .next_frame()
            .expect("frame")
            .expect("loop");
        assert_eq!(again.depth.data, frames[0].depth.data);
        assert!(again.t_capture_ns > frames[2].t_capture_ns);
    }

    #[test]
    fn replays_a_tum_folder() {
        let Some(data) = shared_data("tum-rgbd") else {
            return;
        };
        // A two-frame TUM folder built from the shared freiburg2 pair.
        let dir =
            std::env::temp_dir().join(format!("boothcap-tum-freiburg2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        for i in [1, 2] {
            std::fs::copy(
                data.join(format!("fr2_pair_{i}.png")),
                dir.join(format!("c{i}.png")),
            )
            .expect("copy");
            std::fs::copy(
                data.join(format!("fr2_pair_{i}_depth.png")),
                dir.join(format!("d{i}.png")),
            )
            .expect("copy");
        }
        std::fs::write(
            dir.join("rgb.txt"),
            "# colour images\n1311868164.363181 c1.png\n1311868164.399034 c2.png\n",
        )
        .expect("write");
        std::fs::write(
            dir.join("depth.txt"),
            "# depth images\n1311868164.373557 d1.png\n1311868164.407150 d2.png\n1311868170.0 d2.png\n",
        )
        .expect("write");
        let source = ReplaySource::open(&dir).expect("open");
        assert_eq!(source.format(), ReplayFormat::Tum);
        // The third depth image has no colour within 20 ms.
        assert_eq!(source.entries().len(), 2);
        let k = source.info().intrinsics;
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (520.9, 521.0, 325.1, 249.7));
        let mut source = source.without_pacing();
        let frame = source.next_frame().expect("frame").expect("frame");
        assert_eq!(frame.depth.metres_per_unit, 1.0 / 5000.0);
        assert_eq!((frame.color.width, frame.color.height), (k.width, k.height));
        let valid: Vec<f64> = frame
            .depth
            .data
            .iter()
            .filter(|&&d| d != 0)
            .map(|&d| f64::from(d) / 5000.0)
            .collect();
        assert!(!valid.is_empty());
        let mean_m = valid.iter().sum::<f64>() / valid.len() as f64;
        assert!((0.5..5.0).contains(&mean_m), "{mean_m}");
        // camera.json overrides the folder name.
        std::fs::write(
            dir.join("camera.json"),
            r#"{"fx": 1, "fy": 2, "cx": 3, "cy": 4}"#,
        )
        .expect("write");
        let k = ReplaySource::open(&dir).expect("open").info().intrinsics;
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (1.0, 2.0, 3.0, 4.0));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_folders_are_errors() {
        let missing = Path::new("/nonexistent/boothcap-replay");
        assert!(ReplaySource::open(missing).is_err());
        let empty = std::env::temp_dir().join(format!("boothcap-empty-{}", std::process::id()));
        std::fs::create_dir_all(&empty).expect("tmp");
        let err = ReplaySource::open(&empty).err().expect("no frames");
        assert!(err.to_string().contains("neither a TUM folder"), "{err}");
        let _ = std::fs::remove_dir_all(&empty);
    }
}
