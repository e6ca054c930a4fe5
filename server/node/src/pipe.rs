//! `pipe:CMD`: frames in a small raw format on another program's standard output, so a short
//! bridge (libfreenect2, Azure Kinect, RealSense, Orbbec SDKs) can feed a node.
//!
//! Each frame is a 64-byte little-endian header, then the depth map, then the colour image:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `BCF1` |
//! | 4 | 4 | `width`, u32 (pixels, depth and colour alike: depth registered to colour) |
//! | 8 | 4 | `height`, u32 |
//! | 12 | 4 | `metres_per_unit`, f32 (0.001 for millimetres) |
//! | 16 | 32 | `fx`, `fy`, `cx`, `cy`, f64 (pixels, OpenCV convention) |
//! | 48 | 8 | `t_capture_ns`, i64, ns since the Unix epoch; 0 stamps the frame on arrival |
//! | 56 | 8 | reserved, zero |
//! | 64 | 2·w·h | depth, u16 per pixel, row-major, 0 = no reading |
//! | … | 3·w·h | colour, R, G, B per pixel, row-major |
//!
//! The first frame's size and intrinsics are the camera's; a later frame that differs, a bad
//! magic or a truncated frame ends the source with an error naming what was wrong. The end of
//! the stream ends the source.

use std::io::Read;
use std::process::{Child, ChildStdout, Command, Stdio};

use boothcap_vision::{ColorImage, DepthImage, Intrinsics};

use crate::source::{Frame, FrameSource, SourceError, SourceInfo, system_now_ns};

/// Bytes of a frame header.
pub const HEADER_BYTES: usize = 64;
/// The largest frame accepted, pixels (4096 × 4096), so a corrupt header cannot ask for more.
const MAX_PIXELS: u64 = 1 << 24;

/// The fixed part of a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PipeHeader {
    pub intrinsics: Intrinsics,
    pub metres_per_unit: f32,
    pub t_capture_ns: i64,
}

impl PipeHeader {
    /// The header's 64 bytes.
    pub fn encode(&self) -> [u8; HEADER_BYTES] {
        let k = &self.intrinsics;
        let mut out = [0u8; HEADER_BYTES];
        out[..4].copy_from_slice(b"BCF1");
        out[4..8].copy_from_slice(&k.width.to_le_bytes());
        out[8..12].copy_from_slice(&k.height.to_le_bytes());
        out[12..16].copy_from_slice(&self.metres_per_unit.to_le_bytes());
        for (i, f) in [k.fx, k.fy, k.cx, k.cy].iter().enumerate() {
            out[16 + 8 * i..24 + 8 * i].copy_from_slice(&f.to_le_bytes());
        }
        out[48..56].copy_from_slice(&self.t_capture_ns.to_le_bytes());
        out
    }

    /// Parses and checks a header.
    pub fn decode(bytes: &[u8; HEADER_BYTES]) -> Result<Self, String> {
        if &bytes[..4] != b"BCF1" {
            return Err(format!(
                "bad magic {:?}: expected \"BCF1\" at the start of every frame",
                String::from_utf8_lossy(&bytes[..4])
            ));
        }
        let u32_at =
            |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
        let f64_at = |o: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[o..o + 8]);
            f64::from_le_bytes(b)
        };
        let (width, height) = (u32_at(4), u32_at(8));
        let metres_per_unit = f32::from_bits(u32_at(12));
        let mut t = [0u8; 8];
        t.copy_from_slice(&bytes[48..56]);
        let t_capture_ns = i64::from_le_bytes(t);
        if width == 0 || height == 0 || u64::from(width) * u64::from(height) > MAX_PIXELS {
            return Err(format!(
                "width {width} and height {height} must be positive, at most {MAX_PIXELS} pixels"
            ));
        }
        if !(metres_per_unit.is_finite() && metres_per_unit > 0.0) {
            return Err(format!(
                "metres_per_unit must be positive, got {metres_per_unit}"
            ));
        }
        let (fx, fy, cx, cy) = (f64_at(16), f64_at(24), f64_at(32), f64_at(40));
        if !([fx, fy].iter().all(|f| f.is_finite() && *f > 0.0) && cx.is_finite() && cy.is_finite())
        {
            return Err(format!(
                "fx and fy must be positive, cx and cy finite: got {fx}, {fy}, {cx}, {cy}"
            ));
        }
        if t_capture_ns < 0 {
            return Err(format!(
                "t_capture_ns must not be negative, got {t_capture_ns}"
            ));
        }
        Ok(Self {
            intrinsics: Intrinsics {
                width,
                height,
                fx,
                fy,
                cx,
                cy,
            },
            metres_per_unit,
            t_capture_ns,
        })
    }
}

/// A frame in the pipe format: header, depth, colour.
pub fn encode_frame(header: &PipeHeader, depth: &[u16], rgb: &[u8]) -> Vec<u8> {
    let mut out = header.encode().to_vec();
    out.reserve(depth.len() * 2 + rgb.len());
    for d in depth {
        out.extend_from_slice(&d.to_le_bytes());
    }
    out.extend_from_slice(rgb);
    out
}

/// Frames read from a child process's standard output.
pub struct PipeSource {
    command: String,
    child: Child,
    stdout: ChildStdout,
    header: PipeHeader,
    /// The first frame, read to learn the camera before the node starts.
    first: Option<Frame>,
}

impl PipeSource {
    /// Starts `sh -c command` and reads its first frame.
    pub fn spawn(command: &str) -> Result<Self, SourceError> {
        let error = |why: String| SourceError::Pipe {
            command: command.to_owned(),
            why,
        };
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(command)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| error(format!("cannot start it: {e}")))?;
        let Some(stdout) = child.stdout.take() else {
            return Err(error("no standard output".into()));
        };
        let mut source = Self {
            command: command.to_owned(),
            child,
            stdout,
            header: PipeHeader {
                intrinsics: Intrinsics::kinect_v1(),
                metres_per_unit: 0.001,
                t_capture_ns: 0,
            },
            first: None,
        };
        match source.read_frame(None)? {
            Some((header, frame)) => {
                source.header = header;
                source.first = Some(frame);
                Ok(source)
            }
            None => Err(error("the stream ended before its first frame".into())),
        }
    }

    fn error(&self, why: String) -> SourceError {
        SourceError::Pipe {
            command: self.command.clone(),
            why,
        }
    }

    /// Reads one frame; `None` at a clean end of the stream (between frames). With `expected`,
    /// a frame whose size or intrinsics differ is an error.
    fn read_frame(
        &mut self,
        expected: Option<&PipeHeader>,
    ) -> Result<Option<(PipeHeader, Frame)>, SourceError> {
        let mut head = [0u8; HEADER_BYTES];
        let mut got = 0;
        while got < HEADER_BYTES {
            match self.stdout.read(&mut head[got..]) {
                Ok(0) if got == 0 => return Ok(None),
                Ok(0) => {
                    return Err(self.error(format!(
                        "the stream ended inside a frame header ({got} of {HEADER_BYTES} bytes)"
                    )));
                }
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.error(format!("reading: {e}"))),
            }
        }
        let header = PipeHeader::decode(&head).map_err(|why| self.error(why))?;
        if let Some(e) = expected
            && (header.intrinsics, header.metres_per_unit) != (e.intrinsics, e.metres_per_unit)
        {
            return Err(self.error(format!(
                "a frame's camera changed from {:?} ({} m per unit) to {:?} ({} m per unit)",
                e.intrinsics, e.metres_per_unit, header.intrinsics, header.metres_per_unit
            )));
        }
        let k = header.intrinsics;
        let pixels = k.width as usize * k.height as usize;
        let mut body = vec![0u8; pixels * 5];
        self.stdout.read_exact(&mut body).map_err(|e| {
            self.error(format!(
                "the stream ended inside a {}×{} frame's pixels: {e}",
                k.width, k.height
            ))
        })?;
        let (depth_bytes, rgb) = body.split_at(pixels * 2);
        let mut depth = DepthImage::new(k.width, k.height, header.metres_per_unit);
        for (d, b) in depth.data.iter_mut().zip(depth_bytes.chunks_exact(2)) {
            *d = u16::from_le_bytes([b[0], b[1]]);
        }
        let mut color = ColorImage::new(k.width, k.height);
        color.data.copy_from_slice(rgb);
        let t_capture_ns = if header.t_capture_ns == 0 {
            system_now_ns()
        } else {
            header.t_capture_ns
        };
        Ok(Some((
            header,
            Frame {
                t_capture_ns,
                color,
                depth,
            },
        )))
    }
}

impl FrameSource for PipeSource {
    fn info(&self) -> SourceInfo {
        SourceInfo {
            model: "pipe".to_owned(),
            intrinsics: self.header.intrinsics,
            distortion: Default::default(),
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
        if let Some(frame) = self.first.take() {
            return Ok(Some(frame));
        }
        let expected = self.header;
        Ok(self.read_frame(Some(&expected))?.map(|(_, frame)| frame))
    }
}

impl Drop for PipeSource {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::open;

    fn header(t_capture_ns: i64) -> PipeHeader {
        PipeHeader {
            intrinsics: Intrinsics {
                width: 4,
                height: 3,
                fx: 5.0,
                fy: 5.0,
                cx: 1.5,
                cy: 1.0,
            },
            metres_per_unit: 0.001,
            t_capture_ns,
        }
    }

    fn frame_bytes(t: i64, fill: u16) -> Vec<u8> {
        let depth: Vec<u16> = (0..12).map(|i| fill + i).collect();
        let rgb: Vec<u8> = (0..36).map(|i| i as u8 * 7).collect();
        encode_frame(&header(t), &depth, &rgb)
    }

    #[test]
    fn frames_from_a_program_arrive_as_sent() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("frames.raw");
        let mut bytes = frame_bytes(1_700_000_000_000_000_000, 1000);
        bytes.extend(frame_bytes(1_700_000_000_033_000_000, 2000));
        std::fs::write(&file, &bytes).expect("write");
        let mut source = open(&format!("pipe:cat '{}'", file.display()), 1).expect("pipe");
        assert_eq!(source.info().intrinsics, header(0).intrinsics);
        let a = source.next_frame().expect("frame").expect("frame");
        assert_eq!(a.t_capture_ns, 1_700_000_000_000_000_000);
        assert_eq!(a.depth.data[5], 1005);
        assert_eq!(a.depth.metres_per_unit, 0.001);
        assert_eq!(a.color.data[35], 245);
        let b = source.next_frame().expect("frame").expect("frame");
        assert_eq!(
            (b.t_capture_ns, b.depth.data[0]),
            (1_700_000_000_033_000_000, 2000)
        );
        assert!(source.next_frame().expect("clean end").is_none());
    }

    #[test]
    fn bad_streams_say_what_was_wrong() {
        let dir = tempfile::tempdir().expect("tempdir");
        let check = |bytes: &[u8], needle: &str, on_first: bool| {
            let file = dir.path().join("bad.raw");
            std::fs::write(&file, bytes).expect("write");
            let spec = format!("pipe:cat '{}'", file.display());
            let err = match open(&spec, 1) {
                Err(e) => e,
                Ok(mut s) => {
                    assert!(!on_first, "{needle}: the first frame was accepted");
                    s.next_frame().expect("first");
                    s.next_frame().expect_err("an error on the second frame")
                }
            };
            assert!(err.to_string().contains(needle), "{needle}: {err}");
        };
        check(b"", "before its first frame", true);
        check(&[b"XXXX".as_slice(), &[0; 60]].concat(), "bad magic", true);
        check(&frame_bytes(0, 1)[..40], "inside a frame header", true);
        check(&frame_bytes(0, 1)[..100], "inside a 4×3 frame", true);
        let mut huge = frame_bytes(0, 1);
        huge[4..8].copy_from_slice(&100_000u32.to_le_bytes());
        huge[8..12].copy_from_slice(&1_000u32.to_le_bytes());
        check(&huge, "at most", true);
        let mut changed = frame_bytes(0, 1);
        let mut other = header(0);
        other.intrinsics.fx = 6.0;
        changed.extend(encode_frame(&other, &[0; 12], &[0; 36]));
        check(&changed, "camera changed", false);
        assert!(open("pipe:   ", 1).is_err());
    }
}
