//! Fused samples packed into blocks (table `sample_blocks`): a stopped session's samples are
//! kept in `samples`, one row each, and also as blocks of up to [`BLOCK_SAMPLES`] per target,
//! so reading a one-hour path (108,000 samples) is a few hundred SQLite rows instead of 108,000.
//! Each row costs sqlx a hand-over between its SQLite thread and the reader (about 5–10 µs),
//! which made that read take a second; SQLite itself reads them in 40 ms.
//!
//! The values are the rows' own, bit for bit as SQLite gives them back (f64 little-endian, -0 as
//! +0; the views as the joined text `samples.views` holds), so a path read from blocks is the
//! one read from rows. Pure: bytes in,
//! bytes out; `storage.rs` does the SQL.
//!
//! Layout of a block, little-endian: per sample `t_ns` i64; `x_m`, `y_m`, `z_m` f64; one flags
//! byte (bit 0: has an orientation, bit 1: predicted); `qw`, `qx`, `qy`, `qz` f64 when it has
//! one; `speed_mps`, `residual_m` f64; the views text as u16 length and UTF-8 bytes.

use boothcap_formats::PathSample;

/// Samples per block at most.
pub const BLOCK_SAMPLES: usize = 512;

/// Why a block could not be read.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BlockError {
    #[error("sample block ends inside sample {0}")]
    Truncated(usize),
    #[error("sample block: views of sample {0} are not UTF-8")]
    Utf8(usize),
    #[error("sample block holds {found} samples, its row says {said}")]
    Count { found: usize, said: usize },
}

/// One sample's values as a `samples` row holds them.
#[derive(Clone, Copy, Debug)]
pub struct BlockSample<'a> {
    pub t_ns: i64,
    pub position_m: [f64; 3],
    pub orientation: Option<[f64; 4]>,
    pub speed_mps: f64,
    pub residual_m: f64,
    pub predicted: bool,
    /// The camera names joined by `;`.
    pub views: &'a str,
}

/// A value as a REAL column gives it back: SQLite stores whole numbers as integers, so -0 comes
/// back as +0 (and the CSV would print `-0.000000` for one and `0.000000` for the other).
fn real(v: f64) -> [u8; 8] {
    let v = if v == 0.0 { 0.0 } else { v };
    v.to_le_bytes()
}

/// Packs samples (one target, in time order) into one block.
pub fn encode<'a>(samples: impl IntoIterator<Item = BlockSample<'a>>) -> Vec<u8> {
    let mut out = Vec::new();
    for s in samples {
        out.extend_from_slice(&s.t_ns.to_le_bytes());
        for v in s.position_m {
            out.extend_from_slice(&real(v));
        }
        out.push(u8::from(s.orientation.is_some()) | (u8::from(s.predicted) << 1));
        if let Some(q) = s.orientation {
            for v in q {
                out.extend_from_slice(&real(v));
            }
        }
        out.extend_from_slice(&real(s.speed_mps));
        out.extend_from_slice(&real(s.residual_m));
        // Names are at most 64 bytes and a few cameras see a sample; longer text is cut at a
        // character boundary (never reached by checked names).
        let mut n = s.views.len().min(usize::from(u16::MAX));
        while !s.views.is_char_boundary(n) {
            n -= 1;
        }
        out.extend_from_slice(&(n as u16).to_le_bytes());
        out.extend_from_slice(&s.views.as_bytes()[..n]);
    }
    out
}

struct Reader<'a> {
    data: &'a [u8],
    at: usize,
    sample: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], BlockError> {
        let bytes = self
            .data
            .get(self.at..self.at + n)
            .ok_or(BlockError::Truncated(self.sample))?;
        self.at += n;
        Ok(bytes)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], BlockError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn f64(&mut self) -> Result<f64, BlockError> {
        Ok(f64::from_le_bytes(self.array()?))
    }
}

/// Unpacks a block of `target` that its row says holds `count` samples, appending them to `out`.
pub fn decode(
    target: &str,
    count: usize,
    data: &[u8],
    out: &mut Vec<PathSample>,
) -> Result<(), BlockError> {
    let mut r = Reader {
        data,
        at: 0,
        sample: 0,
    };
    out.reserve(count);
    // Consecutive samples mostly share their views: split the text only when it changes.
    let mut last_views: (&[u8], Vec<String>) = (&[], Vec::new());
    while r.at < data.len() {
        let t_ns = i64::from_le_bytes(r.array()?);
        let position_m = [r.f64()?, r.f64()?, r.f64()?];
        let [flags] = r.array()?;
        let orientation = if flags & 1 == 1 {
            Some([r.f64()?, r.f64()?, r.f64()?, r.f64()?])
        } else {
            None
        };
        let speed_mps = r.f64()?;
        let residual_m = r.f64()?;
        let n = usize::from(u16::from_le_bytes(r.array()?));
        let text = r.take(n)?;
        if text != last_views.0 {
            let views = std::str::from_utf8(text).map_err(|_| BlockError::Utf8(r.sample))?;
            last_views = (
                text,
                views
                    .split(';')
                    .filter(|v| !v.is_empty())
                    .map(str::to_owned)
                    .collect(),
            );
        }
        out.push(PathSample {
            t_ns,
            target: target.to_owned(),
            position_m,
            orientation,
            speed_mps,
            views: last_views.1.clone(),
            residual_m,
            predicted: flags & 2 == 2,
        });
        r.sample += 1;
    }
    if r.sample != count {
        return Err(BlockError::Count {
            found: r.sample,
            said: count,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_give_back_the_values_bit_for_bit() {
        let views = ["cam0;cam1", "", "cam2"];
        let samples: Vec<BlockSample<'_>> = (0..40)
            .map(|k| BlockSample {
                t_ns: 1_700_000_000_000_000_000 + k * 33_333_333,
                position_m: [0.1 * k as f64, -0.0, f64::MIN_POSITIVE / 3.0],
                orientation: (k % 3 == 0).then_some([1.0, 0.0, -1e-300, 0.5]),
                speed_mps: 0.123456789 * k as f64,
                residual_m: 1.0 / 3.0,
                predicted: k % 5 == 0,
                views: views[k as usize % 3],
            })
            .collect();
        let data = encode(samples.iter().copied());
        let mut back = Vec::new();
        decode("blue", samples.len(), &data, &mut back).expect("decodes");
        assert_eq!(back.len(), samples.len());
        for (b, s) in back.iter().zip(&samples) {
            assert_eq!(b.target, "blue");
            assert_eq!(b.t_ns, s.t_ns);
            // -0 becomes +0, as in a REAL column; every other value bit for bit.
            let bits = |v: f64| (if v == 0.0 { 0.0 } else { v }).to_bits();
            assert_eq!(b.position_m.map(f64::to_bits), s.position_m.map(bits));
            assert_eq!(
                b.orientation.map(|q| q.map(f64::to_bits)),
                s.orientation.map(|q| q.map(bits))
            );
            assert_eq!(b.speed_mps.to_bits(), s.speed_mps.to_bits());
            assert_eq!(b.residual_m.to_bits(), s.residual_m.to_bits());
            assert_eq!(b.predicted, s.predicted);
            assert_eq!(b.views.join(";"), s.views);
        }
        assert_eq!(
            decode("blue", 40, &data[..data.len() - 1], &mut Vec::new()),
            Err(BlockError::Truncated(39))
        );
        assert_eq!(
            decode("blue", 41, &data, &mut Vec::new()),
            Err(BlockError::Count {
                found: 40,
                said: 41
            })
        );
    }

    /// A stopped session's path read from its blocks is the path read from its rows, and so is
    /// its CSV, byte for byte; writing rows again drops the blocks.
    #[tokio::test]
    async fn a_path_from_blocks_is_the_path_from_rows() {
        use boothcap_geometry::fusion::FusedSample;
        use boothcap_geometry::math::{Point3, UnitQuaternion, Vector3};

        let dir = tempfile::tempdir().expect("tempdir");
        let storage = crate::Storage::open(dir.path()).await.expect("storage");
        let session = storage
            .create_session(
                &crate::storage::NewSession {
                    name: "blocks".into(),
                    ..Default::default()
                },
                1_000,
            )
            .await
            .expect("session");
        // Two targets (one with an orientation), 1,300 steps: blocks of 512, 512 and 276.
        let mut samples = Vec::new();
        for k in 0..1300i64 {
            for (target, turns) in [("blue", false), ("gun", true)] {
                let a = k as f64 * 0.0137;
                samples.push(FusedSample {
                    t_ns: 1_000 + k * 33_333_333,
                    target: target.into(),
                    position_m: Point3::new(a.cos() * 0.4, a.sin() / 3.0, 1.2 + a * 1e-7),
                    velocity_mps: Vector3::new(-a.sin(), a.cos(), 0.1),
                    orientation: turns.then(|| UnitQuaternion::from_euler_angles(a, 0.1, -a)),
                    views: if k % 7 == 0 {
                        Vec::new()
                    } else {
                        vec!["cam0".into(), format!("cam{}", k % 3 + 1)]
                    },
                    residual_m: 0.001 + a * 1e-6,
                    predicted: k % 7 == 0,
                });
            }
        }
        storage
            .replace_samples(session.id, &samples)
            .await
            .expect("replace");
        let from_rows = storage.path_from_rows(session.id).await.expect("rows");
        let from_blocks = storage
            .path_from_blocks(session.id)
            .await
            .expect("blocks")
            .expect("the session has blocks");
        assert_eq!(from_rows.len(), 2600);
        assert_eq!(from_blocks, from_rows);
        let csv = |path: &[PathSample]| {
            let mut out = Vec::new();
            boothcap_formats::csv::write_path_csv(
                &mut out,
                1_000,
                path,
                boothcap_formats::csv::PathCsvColumns::WithUnixTime,
            )
            .expect("csv");
            out
        };
        assert_eq!(csv(&from_blocks), csv(&from_rows));
        // A late row: the blocks go, the path is read from the rows.
        let (writer, task) = storage.spawn_writer(
            16,
            std::sync::Arc::new(crate::maintenance::Health::default()),
        );
        let mut late = samples[0].clone();
        late.t_ns += 1;
        writer
            .send(crate::storage::WriteOp::Samples {
                session_id: session.id,
                samples: vec![late],
            })
            .await
            .expect("send");
        let (done, wait) = tokio::sync::oneshot::channel();
        writer
            .send(crate::storage::WriteOp::Flush(done))
            .await
            .expect("flush");
        wait.await.expect("flushed");
        assert_eq!(
            storage.path_from_blocks(session.id).await.expect("read"),
            None
        );
        assert_eq!(storage.path(session.id).await.expect("path").len(), 2601);
        // Packed again (a stop that kept the live samples): blocks again.
        storage.pack_samples(session.id).await.expect("pack");
        let packed = storage
            .path_from_blocks(session.id)
            .await
            .expect("blocks")
            .expect("packed");
        assert_eq!(
            packed,
            storage.path_from_rows(session.id).await.expect("rows")
        );
        drop(writer);
        let _ = task.await;
    }
}
