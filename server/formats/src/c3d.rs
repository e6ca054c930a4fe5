//! C3D files (the biomechanics and motion-capture binary format Vicon, Qualisys, Mokka, ezc3d
//! and OpenSim read): a writer of a session's markers and a reader of C3D files, ours and other
//! tools'.
//!
//! The writer's file: Intel processor type (little-endian, IEEE floats), float data
//! (`POINT:SCALE` -0.1: residuals in 0.1 mm steps), markers in millimetres (`POINT:UNITS` `mm`)
//! on a uniform frame grid from the first sample at `POINT:RATE`: each sample goes to the frame
//! nearest its time, and a marker without a sample in a frame is invalid there (residual word -1,
//! coordinates 0). One analog channel, `trigger`, at the point rate: 1 while spraying (between a
//! `spray_on` and the next `spray_off` event), 0 otherwise. The `EVENT` group holds every session
//! event (`LABELS` the kind, `CONTEXTS` `General`, `DESCRIPTIONS` the source, `TIMES` minutes
//! and seconds from the first frame). The `BOOTHCAP` group says the frame (`FRAME`: booth or
//! robot) and, as decimal strings, the first frame's and the session start's Unix time in ns
//! (`FIRST_FRAME_NS`, `SESSION_START_NS`).
//!
//! The reader takes Intel files with float or integer data (what ezc3d, Vicon and Qualisys write
//! on PCs); DEC and MIPS files are refused by name.

use std::collections::BTreeMap;

use crate::{FormatError, PathSample, SessionEvent};

/// Most frames a written file has: `POINT:FRAMES` is a 16-bit signed integer.
pub const MAX_FRAMES: usize = i16::MAX as usize;
/// `POINT:SCALE` of the written files: negative for float data; its size is the residual's unit.
const POINT_SCALE: f32 = -0.1;
const PROCESSOR_INTEL: u8 = 84;
const BLOCK: usize = 512;

/// What a session's C3D export is made of.
#[derive(Clone, Debug)]
pub struct C3dExport<'a> {
    /// The samples of every target (any order; positions in metres).
    pub samples: &'a [PathSample],
    /// The frame rate, Hz.
    pub rate_hz: f64,
    pub events: &'a [SessionEvent],
    /// `booth` or `robot`.
    pub frame_id: &'a str,
    pub session_start_ns: i64,
}

/// One parameter's values.
#[derive(Clone, Debug, PartialEq)]
enum Data {
    Chars(Vec<u8>),
    Bytes(Vec<u8>),
    Ints(Vec<i16>),
    Floats(Vec<f32>),
}

#[derive(Clone, Debug, PartialEq)]
struct Param {
    dims: Vec<usize>,
    data: Data,
}

/// The parameter section being written: group and parameter records, each pointing to the next.
struct ParamWriter {
    buf: Vec<u8>,
    /// Where the last record's "offset to the next record" field is.
    last_offset_at: Option<usize>,
}

impl ParamWriter {
    fn new() -> Self {
        // Two ignored bytes (1 and the key 0x50 by convention), the block count, the processor.
        Self {
            buf: vec![1, 0x50, 0, PROCESSOR_INTEL],
            last_offset_at: None,
        }
    }

    fn link(&mut self) {
        if let Some(at) = self.last_offset_at {
            let offset = (self.buf.len() - at) as u16;
            self.buf[at..at + 2].copy_from_slice(&offset.to_le_bytes());
        }
    }

    fn name(&mut self, id: i8, name: &str) {
        self.link();
        self.buf.push(name.len() as u8);
        self.buf.push(id as u8);
        self.buf.extend_from_slice(name.as_bytes());
        self.last_offset_at = Some(self.buf.len());
        self.buf.extend_from_slice(&[0, 0]);
    }

    fn description(&mut self, text: &str) {
        let text = &text.as_bytes()[..text.len().min(255)];
        self.buf.push(text.len() as u8);
        self.buf.extend_from_slice(text);
    }

    fn group(&mut self, id: i8, name: &str, description: &str) {
        self.name(-id, name);
        self.description(description);
    }

    fn param(&mut self, group: i8, name: &str, description: &str, dims: &[usize], data: &Data) {
        self.name(group, name);
        let kind: i8 = match data {
            Data::Chars(_) => -1,
            Data::Bytes(_) => 1,
            Data::Ints(_) => 2,
            Data::Floats(_) => 4,
        };
        self.buf.push(kind as u8);
        self.buf.push(dims.len() as u8);
        self.buf.extend(dims.iter().map(|d| *d as u8));
        match data {
            Data::Chars(v) | Data::Bytes(v) => self.buf.extend_from_slice(v),
            Data::Ints(v) => v
                .iter()
                .for_each(|x| self.buf.extend_from_slice(&x.to_le_bytes())),
            Data::Floats(v) => v
                .iter()
                .for_each(|x| self.buf.extend_from_slice(&x.to_le_bytes())),
        }
        self.description(description);
    }

    fn int(&mut self, group: i8, name: &str, description: &str, v: i16) {
        self.param(group, name, description, &[], &Data::Ints(vec![v]));
    }

    fn float(&mut self, group: i8, name: &str, description: &str, v: f32) {
        self.param(group, name, description, &[], &Data::Floats(vec![v]));
    }

    fn ints(&mut self, group: i8, name: &str, description: &str, v: Vec<i16>) {
        self.param(group, name, description, &[v.len()], &Data::Ints(v));
    }

    fn floats(&mut self, group: i8, name: &str, description: &str, v: Vec<f32>) {
        self.param(group, name, description, &[v.len()], &Data::Floats(v));
    }

    /// One string (a 1-D character array).
    fn string(&mut self, group: i8, name: &str, description: &str, s: &str) {
        let s = if s.is_empty() { " " } else { s };
        self.param(
            group,
            name,
            description,
            &[s.len()],
            &Data::Chars(s.as_bytes().to_vec()),
        );
    }

    /// Strings padded with spaces to the longest (a 2-D character array, length first).
    fn strings(&mut self, group: i8, name: &str, description: &str, v: &[String]) {
        let width = v.iter().map(String::len).max().unwrap_or(0).max(1);
        let mut chars = Vec::with_capacity(width * v.len());
        for s in v {
            chars.extend_from_slice(s.as_bytes());
            chars.resize(chars.len() + width - s.len(), b' ');
        }
        self.param(
            group,
            name,
            description,
            &[width, v.len()],
            &Data::Chars(chars),
        );
    }

    /// The section padded to whole blocks, its block count in its third byte.
    fn finish(mut self) -> Vec<u8> {
        let blocks = self.buf.len().div_ceil(BLOCK).max(1);
        self.buf.resize(blocks * BLOCK, 0);
        self.buf[2] = blocks as u8;
        self.buf
    }
}

/// A name fit for a C3D string parameter: printable ASCII, at most 255 bytes.
fn c3d_text(what: &str, s: &str) -> Result<String, FormatError> {
    if s.len() > 255 {
        return Err(FormatError::Invalid(format!(
            "{what} {s:?} is longer than the 255 characters a C3D parameter holds"
        )));
    }
    Ok(s.chars()
        .map(|c| {
            if c.is_ascii_graphic() || c == ' ' {
                c
            } else {
                '_'
            }
        })
        .collect())
}

fn u16_at(header: &mut [u8], word: usize, v: u16) {
    let at = 2 * (word - 1);
    header[at..at + 2].copy_from_slice(&v.to_le_bytes());
}

fn f32_at(header: &mut [u8], word: usize, v: f32) {
    let at = 2 * (word - 1);
    header[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

/// The spray state (trigger pressed) at each time of a sorted list, from the events.
fn trigger_state(events: &[SessionEvent], t_ns: i64) -> bool {
    let mut on = false;
    for e in events.iter().filter(|e| e.t_ns <= t_ns) {
        match e.kind.as_str() {
            "spray_on" => on = true,
            "spray_off" => on = false,
            _ => {}
        }
    }
    on
}

/// Writes the C3D file of `export` (see the module's documentation); refuses more than
/// [`MAX_FRAMES`] frames, a rate that is not positive, or no samples.
pub fn write_c3d(export: &C3dExport<'_>) -> Result<Vec<u8>, FormatError> {
    let rate = export.rate_hz;
    if !(rate.is_finite() && rate > 0.0) {
        return Err(FormatError::Invalid(format!(
            "a C3D frame rate must be a positive number of Hz, not {rate}"
        )));
    }
    let Some(origin_ns) = export.samples.iter().map(|s| s.t_ns).min() else {
        return Err(FormatError::Invalid(
            "no samples to write as C3D frames".into(),
        ));
    };
    let frame_of = |t_ns: i64| ((t_ns - origin_ns) as f64 * rate * 1e-9).round() as usize;
    let frames = export
        .samples
        .iter()
        .map(|s| frame_of(s.t_ns))
        .max()
        .unwrap_or(0)
        + 1;
    if frames > MAX_FRAMES {
        return Err(FormatError::Invalid(format!(
            "{frames} frames at {rate} Hz: a C3D file holds at most {MAX_FRAMES} \
             (POINT:FRAMES is 16-bit); trim with from_s and to_s or lower resample_hz"
        )));
    }
    let mut labels: Vec<&str> = Vec::new();
    for s in export.samples {
        if !labels.contains(&s.target.as_str()) {
            labels.push(&s.target);
        }
    }
    let mut cameras: Vec<&str> = export
        .samples
        .iter()
        .flat_map(|s| s.views.iter().map(String::as_str))
        .collect();
    cameras.sort_unstable();
    cameras.dedup();
    // x, y, z (mm) and the residual word, per frame and marker: invalid until a sample comes.
    let mut points = vec![[0.0f32, 0.0, 0.0, -1.0]; frames * labels.len()];
    for s in export.samples {
        let marker = labels.iter().position(|l| *l == s.target).unwrap_or(0);
        let [x, y, z] = s.position_m.map(|v| (v * 1e3) as f32);
        // The residual word: cameras that saw it (one bit each, the first seven by name) in the
        // high byte, the residual in units of |POINT:SCALE| mm in the low byte.
        let mask = s
            .views
            .iter()
            .filter_map(|v| cameras.iter().position(|c| c == v))
            .filter(|i| *i < 7)
            .fold(0u16, |m, i| m | (1 << i));
        let residual = (s.residual_m * 1e3 / f64::from(POINT_SCALE.abs()))
            .round()
            .clamp(0.0, 255.0) as u16;
        points[frame_of(s.t_ns) * labels.len() + marker] =
            [x, y, z, f32::from((mask << 8) | residual)];
    }
    let mut events: Vec<&SessionEvent> = export.events.iter().collect();
    events.sort_by_key(|e| e.t_ns);
    let sorted: Vec<SessionEvent> = events.iter().map(|e| (*e).clone()).collect();

    let labels_text = labels
        .iter()
        .map(|l| c3d_text("marker name", l))
        .collect::<Result<Vec<_>, _>>()?;
    let parameters = |data_start: u16| -> Result<Vec<u8>, FormatError> {
        let mut p = ParamWriter::new();
        let (point, analog, event, manufacturer, boothcap) = (1, 2, 3, 4, 5);
        p.group(point, "POINT", "3-D point parameters");
        p.int(point, "USED", "markers", labels.len() as i16);
        p.float(
            point,
            "SCALE",
            "negative: float data; residual unit, mm",
            POINT_SCALE,
        );
        p.float(point, "RATE", "frames per second", rate as f32);
        p.int(
            point,
            "DATA_START",
            "first block of the data",
            data_start as i16,
        );
        p.int(point, "FRAMES", "frames", frames as i16);
        p.strings(point, "LABELS", "marker names", &labels_text);
        p.strings(
            point,
            "DESCRIPTIONS",
            "marker descriptions",
            &vec![String::from("boothcap target"); labels.len()],
        );
        p.string(point, "UNITS", "length unit", "mm");
        p.group(analog, "ANALOG", "analog channels");
        p.int(analog, "USED", "channels", 1);
        p.strings(analog, "LABELS", "channel names", &["trigger".into()]);
        p.strings(
            analog,
            "DESCRIPTIONS",
            "channel descriptions",
            &["1 while spraying (spray_on to spray_off)".into()],
        );
        p.strings(analog, "UNITS", "channel units", &["state".into()]);
        p.floats(analog, "SCALE", "per channel", vec![1.0]);
        p.ints(analog, "OFFSET", "per channel", vec![0]);
        p.float(analog, "GEN_SCALE", "all channels", 1.0);
        p.float(analog, "RATE", "samples per second", rate as f32);
        p.string(
            analog,
            "FORMAT",
            "integer form (unused: float data)",
            "SIGNED",
        );
        p.int(analog, "BITS", "converter resolution", 16);
        p.group(event, "EVENT", "timed events");
        p.int(event, "USED", "events", sorted.len() as i16);
        if !sorted.is_empty() {
            let text = |f: &dyn Fn(&SessionEvent) -> &str, what| {
                sorted
                    .iter()
                    .map(|e| c3d_text(what, f(e)))
                    .collect::<Result<Vec<_>, _>>()
            };
            p.strings(
                event,
                "CONTEXTS",
                "event contexts",
                &vec!["General".to_owned(); sorted.len()],
            );
            p.strings(
                event,
                "LABELS",
                "event kinds",
                &text(&|e: &SessionEvent| e.kind.as_str(), "event kind")?,
            );
            p.strings(
                event,
                "DESCRIPTIONS",
                "where each came from",
                &text(&|e: &SessionEvent| e.source.as_str(), "event source")?,
            );
            let mut times = Vec::with_capacity(2 * sorted.len());
            for e in &sorted {
                let t_s = (e.t_ns - origin_ns) as f64 * 1e-9;
                let minutes = (t_s / 60.0).floor();
                times.extend([minutes as f32, (t_s - 60.0 * minutes) as f32]);
            }
            p.param(
                event,
                "TIMES",
                "minutes and seconds from the first frame",
                &[2, sorted.len()],
                &Data::Floats(times),
            );
            p.ints(event, "ICON_IDS", "display icons", vec![0; sorted.len()]);
            p.ints(event, "GENERIC_FLAGS", "flags", vec![0; sorted.len()]);
        }
        p.group(manufacturer, "MANUFACTURER", "who wrote the file");
        p.string(manufacturer, "COMPANY", "", "boothcap");
        p.string(manufacturer, "SOFTWARE", "", "boothcap");
        p.string(manufacturer, "VERSION_LABEL", "", env!("CARGO_PKG_VERSION"));
        p.group(boothcap, "BOOTHCAP", "boothcap session");
        p.string(boothcap, "FRAME", "coordinate frame", export.frame_id);
        p.string(
            boothcap,
            "FIRST_FRAME_NS",
            "first frame, ns since the Unix epoch",
            &origin_ns.to_string(),
        );
        p.string(
            boothcap,
            "SESSION_START_NS",
            "session start, ns since the Unix epoch",
            &export.session_start_ns.to_string(),
        );
        let section = p.finish();
        if section.len() / BLOCK > 255 {
            return Err(FormatError::Invalid(
                "the C3D parameters need more than 255 blocks".into(),
            ));
        }
        Ok(section)
    };
    // The parameters' size does not depend on DATA_START's value: write once to learn it.
    let blocks = parameters(0)?.len() / BLOCK;
    let data_start = 2 + blocks;
    let section = parameters(data_start as u16)?;

    let mut header = vec![0u8; BLOCK];
    header[0] = 2;
    header[1] = 0x50;
    u16_at(&mut header, 2, labels.len() as u16);
    u16_at(&mut header, 3, 1); // analog measurements per frame: one channel, one sample
    u16_at(&mut header, 4, 1); // first frame
    u16_at(&mut header, 5, frames as u16); // last frame
    u16_at(&mut header, 6, 0); // largest interpolation gap
    f32_at(&mut header, 7, POINT_SCALE);
    u16_at(&mut header, 9, data_start as u16);
    u16_at(&mut header, 10, 1); // analog samples per frame and channel
    f32_at(&mut header, 11, rate as f32);

    let frame_bytes = labels.len() * 16 + 4;
    let mut out = Vec::with_capacity(header.len() + section.len() + frames * frame_bytes);
    out.extend_from_slice(&header);
    out.extend_from_slice(&section);
    for f in 0..frames {
        for p in &points[f * labels.len()..(f + 1) * labels.len()] {
            for v in p {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        let t_ns = origin_ns + (f as f64 * 1e9 / rate).round() as i64;
        let on = trigger_state(&sorted, t_ns);
        out.extend_from_slice(&(if on { 1.0f32 } else { 0.0 }).to_le_bytes());
    }
    let padded = out.len().div_ceil(BLOCK) * BLOCK;
    out.resize(padded, 0);
    Ok(out)
}

/// One event of a C3D file.
#[derive(Clone, Debug, PartialEq)]
pub struct C3dEvent {
    pub context: String,
    pub label: String,
    pub description: String,
    /// Seconds (the file's minutes and seconds added up).
    pub time_s: f64,
}

/// A C3D file as read.
#[derive(Clone, Debug, PartialEq)]
pub struct C3d {
    pub rate_hz: f64,
    /// The header's first frame number (1 in files that start at the beginning).
    pub first_frame: u32,
    /// `POINT:UNITS` (empty when missing).
    pub units: String,
    pub labels: Vec<String>,
    /// Per frame, per marker: the position in `units`, `None` where invalid.
    pub frames: Vec<Vec<Option<[f64; 3]>>>,
    pub analog_labels: Vec<String>,
    pub analog_rate_hz: f64,
    /// Per analog channel: every sample, scaled (`(raw - OFFSET) * SCALE * GEN_SCALE`).
    pub analog: Vec<Vec<f64>>,
    pub events: Vec<C3dEvent>,
    parameters: BTreeMap<(String, String), Param>,
}

impl C3d {
    /// A character parameter's strings (trailing spaces and NULs trimmed); empty when missing.
    pub fn strings(&self, group: &str, name: &str) -> Vec<String> {
        let Some(Param {
            dims,
            data: Data::Chars(chars),
        }) = self.parameters.get(&(group.to_owned(), name.to_owned()))
        else {
            return Vec::new();
        };
        let width = dims.first().copied().unwrap_or(chars.len()).max(1);
        chars
            .chunks(width)
            .map(|c| {
                String::from_utf8_lossy(c)
                    .trim_end_matches([' ', '\0'])
                    .to_owned()
            })
            .collect()
    }

    /// A numeric parameter's values; empty when missing or characters.
    pub fn numbers(&self, group: &str, name: &str) -> Vec<f64> {
        match self.parameters.get(&(group.to_owned(), name.to_owned())) {
            Some(Param { data, .. }) => match data {
                Data::Bytes(v) => v.iter().map(|b| f64::from(*b as i8)).collect(),
                Data::Ints(v) => v.iter().map(|x| f64::from(*x)).collect(),
                Data::Floats(v) => v.iter().map(|x| f64::from(*x)).collect(),
                Data::Chars(_) => Vec::new(),
            },
            None => Vec::new(),
        }
    }

    /// The groups and parameters of the file, as `GROUP:NAME`.
    pub fn parameter_names(&self) -> Vec<String> {
        self.parameters
            .keys()
            .map(|(g, p)| format!("{g}:{p}"))
            .collect()
    }

    /// Unix time of the first frame in ns: `BOOTHCAP:FIRST_FRAME_NS` in boothcap's files, the
    /// header's first frame's time from 0 otherwise.
    pub fn first_frame_ns(&self) -> i64 {
        self.strings("BOOTHCAP", "FIRST_FRAME_NS")
            .first()
            .and_then(|s| s.trim().parse::<i64>().ok())
            .unwrap_or_else(|| {
                (f64::from(self.first_frame.saturating_sub(1)) * 1e9 / self.rate_hz).round() as i64
            })
    }

    /// One marker's samples (the first when `marker` is `None`) in metres, at the frames where
    /// it is valid.
    pub fn samples(&self, marker: Option<&str>) -> Result<Vec<PathSample>, FormatError> {
        let index = match marker {
            None if self.labels.is_empty() => {
                return Err(FormatError::Invalid("the C3D file has no markers".into()));
            }
            None => 0,
            Some(name) => self.labels.iter().position(|m| m == name).ok_or_else(|| {
                FormatError::Invalid(format!(
                    "no marker {name:?} in the C3D file; it has {}",
                    self.labels.join(", ")
                ))
            })?,
        };
        let scale = crate::trc::unit_in_m(&self.units).ok_or_else(|| {
            FormatError::Invalid(format!("unknown C3D POINT:UNITS {:?}", self.units))
        })?;
        let t0 = self.first_frame_ns();
        let name = &self.labels[index];
        Ok(self
            .frames
            .iter()
            .enumerate()
            .filter_map(|(f, frame)| {
                let p = frame.get(index).copied().flatten()?;
                let t_ns = t0 + (f as f64 * 1e9 / self.rate_hz).round() as i64;
                Some(PathSample::at(t_ns, name, p.map(|v| v * scale)))
            })
            .collect())
    }
}

/// A little-endian cursor over the file that names what it was reading when the file ended.
struct Bytes<'a> {
    data: &'a [u8],
}

impl<'a> Bytes<'a> {
    fn slice(&self, at: usize, len: usize, what: &str) -> Result<&'a [u8], FormatError> {
        at.checked_add(len)
            .and_then(|end| self.data.get(at..end))
            .ok_or_else(|| {
                FormatError::Invalid(format!(
                    "the C3D file ends in {what} (byte {at}, {} bytes long)",
                    self.data.len()
                ))
            })
    }

    fn u8(&self, at: usize, what: &str) -> Result<u8, FormatError> {
        Ok(self.slice(at, 1, what)?[0])
    }

    fn u16(&self, at: usize, what: &str) -> Result<u16, FormatError> {
        let b = self.slice(at, 2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn f32(&self, at: usize, what: &str) -> Result<f32, FormatError> {
        let b = self.slice(at, 4, what)?;
        Ok(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
}

fn parse_parameters(
    bytes: &Bytes<'_>,
    start: usize,
) -> Result<BTreeMap<(String, String), Param>, FormatError> {
    let blocks = usize::from(bytes.u8(start + 2, "the parameter section's start")?);
    let end = if blocks == 0 {
        bytes.data.len()
    } else {
        (start + blocks * BLOCK).min(bytes.data.len())
    };
    let mut groups: BTreeMap<i8, String> = BTreeMap::new();
    let mut params: Vec<(i8, String, Param)> = Vec::new();
    let mut pos = start + 4;
    while pos + 2 <= end {
        let what = "a parameter record";
        let name_len = usize::from((bytes.u8(pos, what)? as i8).unsigned_abs());
        if name_len == 0 {
            break;
        }
        let id = bytes.u8(pos + 1, what)? as i8;
        let name = String::from_utf8_lossy(bytes.slice(pos + 2, name_len, what)?)
            .trim()
            .to_ascii_uppercase();
        let offset_at = pos + 2 + name_len;
        let offset = usize::from(bytes.u16(offset_at, what)?);
        let body = offset_at + 2;
        if id < 0 {
            groups.insert(-id, name);
        } else if id > 0 {
            let kind = bytes.u8(body, what)? as i8;
            let ndims = usize::from(bytes.u8(body + 1, what)?);
            let dims: Vec<usize> = bytes
                .slice(body + 2, ndims, what)?
                .iter()
                .map(|d| usize::from(*d))
                .collect();
            let count: usize = dims.iter().product();
            let at = body + 2 + ndims;
            let size = usize::from(kind.unsigned_abs());
            let raw = bytes.slice(at, count * size, &format!("parameter {name}"))?;
            let data = match kind {
                -1 => Data::Chars(raw.to_vec()),
                1 => Data::Bytes(raw.to_vec()),
                2 => Data::Ints(
                    raw.chunks_exact(2)
                        .map(|c| i16::from_le_bytes([c[0], c[1]]))
                        .collect(),
                ),
                4 => Data::Floats(
                    raw.chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                ),
                other => {
                    return Err(FormatError::Invalid(format!(
                        "C3D parameter {name}: unknown data type {other}"
                    )));
                }
            };
            params.push((id, name, Param { dims, data }));
        }
        if offset == 0 {
            break;
        }
        pos = offset_at + offset;
    }
    Ok(params
        .into_iter()
        .filter_map(|(id, name, p)| Some(((groups.get(&id)?.clone(), name), p)))
        .collect())
}

/// Reads a C3D file (Intel processor type, float or integer data).
pub fn read_c3d(data: &[u8]) -> Result<C3d, FormatError> {
    let bytes = Bytes { data };
    let what = "the header";
    let param_block = usize::from(bytes.u8(0, what)?);
    if bytes.u8(1, what)? != 0x50 || param_block == 0 {
        return Err(FormatError::Invalid(
            "not a C3D file (its second byte is not 0x50)".into(),
        ));
    }
    let start = (param_block - 1) * BLOCK;
    match bytes.u8(start + 3, "the parameter section's start")? {
        PROCESSOR_INTEL => {}
        85 => {
            return Err(FormatError::Invalid(
                "a DEC (VAX) C3D file: only Intel (PC) files are read".into(),
            ));
        }
        86 => {
            return Err(FormatError::Invalid(
                "a MIPS (big-endian) C3D file: only Intel (PC) files are read".into(),
            ));
        }
        other => {
            return Err(FormatError::Invalid(format!(
                "unknown C3D processor type {other}"
            )));
        }
    }
    let word = |n: usize| bytes.u16(2 * (n - 1), what);
    let parameters = parse_parameters(&bytes, start)?;
    let mut c3d = C3d {
        rate_hz: 0.0,
        first_frame: u32::from(word(4)?),
        units: String::new(),
        labels: Vec::new(),
        frames: Vec::new(),
        analog_labels: Vec::new(),
        analog_rate_hz: 0.0,
        analog: Vec::new(),
        events: Vec::new(),
        parameters,
    };
    let first = |v: Vec<f64>| v.first().copied();
    let points = first(c3d.numbers("POINT", "USED")).map_or(usize::from(word(2)?), |n| n as usize);
    let scale = first(c3d.numbers("POINT", "SCALE")).unwrap_or(f64::from(bytes.f32(2 * 6, what)?));
    c3d.rate_hz =
        first(c3d.numbers("POINT", "RATE")).unwrap_or(f64::from(bytes.f32(2 * 10, what)?));
    if !(c3d.rate_hz.is_finite() && c3d.rate_hz > 0.0) {
        return Err(FormatError::Invalid(format!(
            "the C3D file's frame rate is {} Hz",
            c3d.rate_hz
        )));
    }
    let data_start = first(c3d.numbers("POINT", "DATA_START"))
        .map(|b| b as u16)
        .unwrap_or(word(9)?);
    let last_frame = u32::from(word(5)?);
    let frames = (last_frame + 1).saturating_sub(c3d.first_frame) as usize;
    c3d.units = c3d
        .strings("POINT", "UNITS")
        .into_iter()
        .next()
        .unwrap_or_default();
    c3d.labels = c3d.strings("POINT", "LABELS");
    c3d.labels.resize(points, String::new());
    for (k, l) in c3d.labels.iter_mut().enumerate() {
        if l.is_empty() {
            *l = format!("point{}", k + 1);
        }
    }
    let analog_total = usize::from(word(3)?);
    let channels = first(c3d.numbers("ANALOG", "USED")).map_or(0, |n| n.max(0.0) as usize);
    let per_frame = analog_total.checked_div(channels).unwrap_or(0);
    c3d.analog_rate_hz = first(c3d.numbers("ANALOG", "RATE")).unwrap_or(0.0);
    c3d.analog_labels = c3d.strings("ANALOG", "LABELS");
    c3d.analog_labels.resize(channels, String::new());
    let per_channel = |values: Vec<f64>, default: f64| -> Vec<f64> {
        (0..channels)
            .map(|c| values.get(c).or(values.first()).copied().unwrap_or(default))
            .collect()
    };
    let a_scale = per_channel(c3d.numbers("ANALOG", "SCALE"), 1.0);
    let a_offset = per_channel(c3d.numbers("ANALOG", "OFFSET"), 0.0);
    let gen_scale = first(c3d.numbers("ANALOG", "GEN_SCALE")).unwrap_or(1.0);
    let unsigned = c3d
        .strings("ANALOG", "FORMAT")
        .first()
        .is_some_and(|f| f.eq_ignore_ascii_case("UNSIGNED"));

    let float = scale < 0.0;
    let word_bytes = if float { 4 } else { 2 };
    let frame_bytes = (points * 4 + per_frame * channels) * word_bytes;
    let mut at = (usize::from(data_start).max(1) - 1) * BLOCK;
    c3d.analog = vec![Vec::with_capacity(frames * per_frame); channels];
    c3d.frames.reserve(frames);
    for f in 0..frames {
        let frame = bytes.slice(at, frame_bytes, &format!("frame {} of {frames}", f + 1))?;
        at += frame_bytes;
        let value = |i: usize| -> f64 {
            let b = &frame[i * word_bytes..(i + 1) * word_bytes];
            if float {
                f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            } else {
                f64::from(i16::from_le_bytes([b[0], b[1]]))
            }
        };
        let unit = if float { 1.0 } else { scale };
        c3d.frames.push(
            (0..points)
                .map(|p| {
                    let residual = value(4 * p + 3);
                    let xyz = [value(4 * p), value(4 * p + 1), value(4 * p + 2)].map(|v| v * unit);
                    (residual >= 0.0 && xyz.iter().all(|v| v.is_finite())).then_some(xyz)
                })
                .collect(),
        );
        for s in 0..per_frame {
            for (c, samples) in c3d.analog.iter_mut().enumerate() {
                let i = points * 4 + s * channels + c;
                let raw = if !float && unsigned {
                    let b = &frame[i * 2..i * 2 + 2];
                    f64::from(u16::from_le_bytes([b[0], b[1]]))
                } else {
                    value(i)
                };
                samples.push((raw - a_offset[c]) * a_scale[c] * gen_scale);
            }
        }
    }
    let used = first(c3d.numbers("EVENT", "USED")).map_or(0, |n| n.max(0.0) as usize);
    let labels = c3d.strings("EVENT", "LABELS");
    let contexts = c3d.strings("EVENT", "CONTEXTS");
    let descriptions = c3d.strings("EVENT", "DESCRIPTIONS");
    let times = c3d.numbers("EVENT", "TIMES");
    c3d.events = (0..used.min(times.len() / 2))
        .map(|k| C3dEvent {
            context: contexts.get(k).cloned().unwrap_or_default(),
            label: labels.get(k).cloned().unwrap_or_default(),
            description: descriptions.get(k).cloned().unwrap_or_default(),
            time_s: 60.0 * times[2 * k] + times[2 * k + 1],
        })
        .collect();
    Ok(c3d)
}

#[cfg(test)]
mod tests {
    use super::*;

    const T0: i64 = 1_700_000_000_000_000_000;

    fn event(t_ns: i64, kind: &str) -> SessionEvent {
        SessionEvent {
            t_ns,
            kind: kind.into(),
            source: "trigger".into(),
        }
    }

    fn export_of(samples: &[PathSample], events: &[SessionEvent]) -> Vec<u8> {
        write_c3d(&C3dExport {
            samples,
            rate_hz: 30.0,
            events,
            frame_id: "robot",
            session_start_ns: T0 - 500_000_000,
        })
        .expect("writes")
    }

    #[test]
    fn round_trips_markers_gaps_events_and_the_trigger() {
        let period = 33_333_333;
        let mut samples = Vec::new();
        for k in 0..90i64 {
            let t = T0 + k * period;
            let mut blue = PathSample::at(t, "blue", [0.001 * k as f64, -0.25, 1.2345678]);
            blue.views = vec!["cam2".into(), "cam1".into()];
            blue.residual_m = 0.0012;
            samples.push(blue);
            // "gun" is missing for frames 30..40.
            if !(30..40).contains(&k) {
                samples.push(PathSample::at(t, "gun", [0.5, 0.4, 0.3 + 0.01 * k as f64]));
            }
        }
        let events = vec![
            event(T0 + 20 * period, "spray_on"),
            event(T0 + 50 * period, "spray_off"),
            event(T0 + 95 * period + 61_000_000_000, "note"),
        ];
        let bytes = export_of(&samples, &events);
        assert_eq!(bytes.len() % BLOCK, 0);
        let c3d = read_c3d(&bytes).expect("reads its own file");
        assert_eq!(c3d.labels, ["blue", "gun"]);
        assert_eq!(c3d.units, "mm");
        assert_eq!(c3d.rate_hz, 30.0);
        assert_eq!(c3d.first_frame, 1);
        assert_eq!(c3d.frames.len(), 90);
        assert_eq!(c3d.first_frame_ns(), T0);
        assert_eq!(c3d.strings("BOOTHCAP", "FRAME"), ["robot"]);
        assert_eq!(
            c3d.strings("BOOTHCAP", "SESSION_START_NS"),
            [(T0 - 500_000_000).to_string()]
        );
        for (f, frame) in c3d.frames.iter().enumerate() {
            let blue = frame[0].expect("blue everywhere");
            let want = [f as f64, -250.0, 1234.5678];
            assert!((0..3).all(|k| (blue[k] - want[k]).abs() < 1e-3), "{blue:?}");
            assert_eq!(frame[1].is_none(), (30..40).contains(&f), "frame {f}");
        }
        let gun = c3d.samples(Some("gun")).expect("gun");
        assert_eq!(gun.len(), 80);
        assert_eq!(gun[0].t_ns, T0);
        assert!((gun[79].position_m[2] - (0.3 + 0.89)).abs() < 1e-6);
        assert!((gun[79].t_ns - (T0 + 89 * period)).abs() < 100);
        assert_eq!(c3d.analog_labels, ["trigger"]);
        let trigger = &c3d.analog[0];
        assert_eq!(trigger.len(), 90);
        for (f, v) in trigger.iter().enumerate() {
            assert_eq!(*v, if (20..50).contains(&f) { 1.0 } else { 0.0 }, "{f}");
        }
        let kinds: Vec<&str> = c3d.events.iter().map(|e| e.label.as_str()).collect();
        assert_eq!(kinds, ["spray_on", "spray_off", "note"]);
        assert!((c3d.events[0].time_s - 20.0 * period as f64 * 1e-9).abs() < 1e-6);
        // Past a minute: one whole minute and the seconds.
        assert!((c3d.events[2].time_s - (95.0 * period as f64 * 1e-9 + 61.0)).abs() < 1e-5);
        assert_eq!(c3d.events[2].context, "General");
        assert_eq!(c3d.events[2].description, "trigger");
    }

    #[test]
    fn the_residual_word_holds_cameras_and_residual() {
        let mut s = PathSample::at(T0, "m", [0.0; 3]);
        s.views = vec!["b".into(), "c".into()];
        s.residual_m = 0.00123;
        let mut other = PathSample::at(T0, "n", [0.0; 3]);
        other.views = vec!["a".into()];
        let bytes = export_of(&[s, other], &[]);
        let c3d = read_c3d(&bytes).expect("reads");
        let at = (c3d.numbers("POINT", "DATA_START")[0] as usize - 1) * BLOCK;
        let word = f32::from_le_bytes(bytes[at + 12..at + 16].try_into().expect("4 bytes"));
        // Cameras a, b, c are bits 0, 1, 2: this one was seen by b and c; 1.23 mm is 12 × 0.1.
        assert_eq!(word, f32::from((0b110u16 << 8) | 12));
    }

    #[test]
    fn refuses_what_it_cannot_write_or_read() {
        let long: Vec<PathSample> = [0, (MAX_FRAMES as i64) * 33_333_334]
            .iter()
            .map(|t| PathSample::at(T0 + t, "m", [0.0; 3]))
            .collect();
        let e = write_c3d(&C3dExport {
            samples: &long,
            rate_hz: 30.0,
            events: &[],
            frame_id: "booth",
            session_start_ns: T0,
        })
        .expect_err("too long");
        assert!(e.to_string().contains("at most 32767"), "{e}");
        let e = write_c3d(&C3dExport {
            samples: &[],
            rate_hz: 30.0,
            events: &[],
            frame_id: "booth",
            session_start_ns: T0,
        })
        .expect_err("empty");
        assert!(e.to_string().contains("no samples"), "{e}");

        let good = export_of(&[PathSample::at(T0, "m", [0.0; 3])], &[]);
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (vec![2u8], "ends in the header"),
            (b"ply\n".to_vec(), "not a C3D file"),
            (vec![0u8; 600], "not a C3D file"),
            (
                {
                    let mut b = good.clone();
                    b[BLOCK + 3] = 86;
                    b
                },
                "MIPS",
            ),
            (good[..good.len() - BLOCK].to_vec(), "frame 1 of 1"),
        ];
        for (bytes, want) in cases {
            let e = read_c3d(&bytes).expect_err(want);
            assert!(e.to_string().contains(want), "{e} / {want}");
        }
    }

    #[test]
    fn reads_integer_data() {
        // One marker, two frames, integer data at 0.5 mm per unit, the second frame invalid.
        let mut p = ParamWriter::new();
        p.group(1, "POINT", "");
        p.int(1, "USED", "", 1);
        p.float(1, "SCALE", "", 0.5);
        p.float(1, "RATE", "", 100.0);
        p.int(1, "DATA_START", "", 3);
        p.strings(1, "LABELS", "", &["HEEL".into()]);
        p.string(1, "UNITS", "", "mm");
        let section = p.finish();
        assert_eq!(section.len(), BLOCK);
        let mut header = vec![0u8; BLOCK];
        header[0] = 2;
        header[1] = 0x50;
        u16_at(&mut header, 2, 1);
        u16_at(&mut header, 4, 1);
        u16_at(&mut header, 5, 2);
        let mut file = [header, section].concat();
        for v in [2i16, -4, 6, 0, 0, 0, 0, -1] {
            file.extend_from_slice(&v.to_le_bytes());
        }
        let c3d = read_c3d(&file).expect("reads");
        assert_eq!(c3d.frames, [vec![Some([1.0, -2.0, 3.0])], vec![None]]);
        assert_eq!(c3d.rate_hz, 100.0);
        let s = c3d.samples(None).expect("samples");
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].position_m, [0.001, -0.002, 0.003]);
    }
}
