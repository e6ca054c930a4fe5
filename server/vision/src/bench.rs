//! Timings of the tracker's hot paths on fixed synthetic inputs, behind `boothcap bench tracker`:
//! full-frame detection and windowed tracking on a 1920×1080 BGRA frame with one marker, and the
//! cloud step on a 512×424 depth map. The inputs are public so peers (OpenCV, Open3D) can be
//! timed on exactly the same data.

use std::time::Instant;

use boothcap_geometry::math::Point3;

use crate::camera::Intrinsics;
use crate::cloud::{CloudBuilder, crop, deproject, voxel_downsample};
use crate::image::{BgraView, DepthImage};
use crate::marker::{MarkerLut, MarkerSpec, detect_view};
use crate::tracker::Tracker;

/// The benchmark's inputs: two consecutive colour frames and one depth map.
#[derive(Clone, Debug)]
pub struct Inputs {
    pub width: u32,
    pub height: u32,
    /// BGRA, row-major; the marker at [`Inputs::marker_px`].
    pub frame_bgra: Vec<u8>,
    /// The next frame: the same background with the marker moved by a few pixels.
    pub next_frame_bgra: Vec<u8>,
    /// Where the marker's disc is centred in each frame, and its radius, in pixels.
    pub marker_px: [(f64, f64); 2],
    pub marker_radius_px: f64,
    /// The spec the marker is detected with (its colour is well inside it).
    pub spec: MarkerSpec,
    /// Depth in millimetres (`metres_per_unit` 0.001) with holes, Kinect v2 size.
    pub depth: DepthImage,
    pub depth_intrinsics: Intrinsics,
    /// The crop box in the depth camera's frame, and the voxel size.
    pub crop_min_m: Point3<f32>,
    pub crop_max_m: Point3<f32>,
    pub voxel_m: f32,
}

/// The marker's BGRA colour: HSV (119, 217, 200), inside `h=100..130,s=100..255,v=80..255`.
const MARKER_BGRA: [u8; 4] = [200, 60, 30, 255];

fn frame(width: u32, height: u32, marker: (f64, f64), radius: f64) -> Vec<u8> {
    // A textured, partly saturated background: a third of it (the green-tinted bands) passes
    // the saturation test, so the hue test is exercised too, not only the cheap rejection.
    let mut bgra = vec![0u8; width as usize * height as usize * 4];
    let mut state = 12345u32;
    for (i, px) in bgra.chunks_exact_mut(4).enumerate() {
        let (x, y) = ((i % width as usize) as i32, (i / width as usize) as i32);
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        let n = (state >> 24) as i32 - 128;
        let base = 110 + ((x / 40 + y / 40) % 2) * 40 + n / 8;
        let tint = ((x / 200) % 3) * 30;
        px[0] = (base - tint / 2).clamp(0, 255) as u8;
        px[1] = (base + tint).clamp(0, 255) as u8;
        px[2] = (base + 20).clamp(0, 255) as u8;
        px[3] = 255;
    }
    let (mx, my) = marker;
    let y0 = (my - radius).floor().max(0.0) as u32;
    let x0 = (mx - radius).floor().max(0.0) as u32;
    let y1 = ((my + radius).ceil() as u32).min(height - 1);
    let x1 = ((mx + radius).ceil() as u32).min(width - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            if (f64::from(x) - mx).hypot(f64::from(y) - my) <= radius {
                let i = (y as usize * width as usize + x as usize) * 4;
                bgra[i..i + 4].copy_from_slice(&MARKER_BGRA);
            }
        }
    }
    bgra
}

/// The fixed inputs (deterministic: the same bytes on every run and machine).
pub fn inputs() -> Inputs {
    let (width, height) = (1920u32, 1080u32);
    let marker_px = [(1203.4, 611.7), (1206.0, 613.0)];
    let marker_radius_px = 14.0;
    let k = Intrinsics::kinect_v2_depth();
    let mut depth = DepthImage::new(k.width, k.height, 0.001);
    for (i, d) in depth.data.iter_mut().enumerate() {
        let (u, v) = (i as u32 % k.width, i as u32 / k.width);
        // A slanted, folded surface 1.5–3.9 m away with a regular pattern of holes.
        *d = if (u * 7 + v * 13) % 17 == 0 {
            0
        } else {
            1500 + ((u + v) % 800) as u16 * 3
        };
    }
    Inputs {
        width,
        height,
        frame_bgra: frame(width, height, marker_px[0], marker_radius_px),
        next_frame_bgra: frame(width, height, marker_px[1], marker_radius_px),
        marker_px,
        marker_radius_px,
        spec: MarkerSpec::new("blue", (100, 130), (100, 255), (80, 255)),
        depth,
        depth_intrinsics: k,
        crop_min_m: Point3::new(-2.0, -2.0, 0.5),
        crop_max_m: Point3::new(2.0, 2.0, 4.5),
        voxel_m: 0.02,
    }
}

/// Medians of the timed paths, milliseconds, single thread.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Timings {
    /// Full-frame detection (coarse grid, then full resolution around the hits).
    pub full_frame_ms: f64,
    /// Windowed tracking of the next frame by a tracker that saw the first one.
    pub window_ms: f64,
    /// Deproject, crop and 2 cm voxels in one pass ([`CloudBuilder`]).
    pub cloud_ms: f64,
    /// For reference: detection with a dense threshold of every pixel of the frame.
    pub full_frame_dense_ms: f64,
    /// For reference: the same cloud as three separate steps (deproject, crop, downsample).
    pub cloud_three_step_ms: f64,
    /// Points inside the crop box and voxels out, so peers can be checked against them.
    pub cloud_points: usize,
    pub cloud_voxels: usize,
}

/// Everything that went wrong in a run: the inputs did not give the expected answers, so the
/// timings would not mean anything.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BenchError {
    #[error("benchmark input is inconsistent: {0}")]
    Input(#[from] crate::VisionError),
    #[error("{0} did not find the marker where it was drawn")]
    Missed(&'static str),
}

fn median_ms(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples.get(samples.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Median of `reps` timed calls of `f` after one untimed warm-up call; `setup` runs untimed
/// before each call and its result is handed to `f`.
fn time<S, T>(reps: usize, mut setup: impl FnMut() -> S, mut f: impl FnMut(S) -> T) -> f64 {
    std::hint::black_box(f(setup()));
    median_ms(
        (0..reps.max(1))
            .map(|_| {
                let s = setup();
                let t = Instant::now();
                std::hint::black_box(f(s));
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

/// Times every path on `inputs`, `reps` times each (the medians are reported), calling
/// `progress` with the name of each step before it starts. Checks the answers first.
pub fn run(
    inputs: &Inputs,
    reps: usize,
    mut progress: impl FnMut(&str),
) -> Result<Timings, BenchError> {
    let (w, h) = (inputs.width, inputs.height);
    let view = BgraView::new(w, h, &inputs.frame_bgra)?;
    let next = BgraView::new(w, h, &inputs.next_frame_bgra)?;
    let lut = MarkerLut::new(&inputs.spec);
    let near = |b: Option<crate::Blob>, (u, v): (f64, f64)| {
        b.is_some_and(|b| (b.u - u).hypot(b.v - v) < 0.5)
    };
    let whole = Some((0, 0, w - 1, h - 1));

    progress("full-frame detection");
    if !near(detect_view(view, &lut, None, None), inputs.marker_px[0]) {
        return Err(BenchError::Missed("full-frame detection"));
    }
    if !near(detect_view(view, &lut, whole, None), inputs.marker_px[0]) {
        return Err(BenchError::Missed("dense detection"));
    }
    let full_frame_ms = time(reps, || (), |()| detect_view(view, &lut, None, None));
    let full_frame_dense_ms = time(reps, || (), |()| detect_view(view, &lut, whole, None));

    progress("windowed tracking");
    let mut primed = Tracker::new(vec![inputs.spec.clone()], Intrinsics::kinect_v2_color());
    primed.track_view(view, None);
    let obs = primed.clone().track_view(next, None);
    let windowed = obs.first().is_some_and(|o| {
        o.flags & crate::flags::WINDOWED != 0
            && (o.u - inputs.marker_px[1].0).hypot(o.v - inputs.marker_px[1].1) < 0.5
    });
    if !windowed {
        return Err(BenchError::Missed("windowed tracking"));
    }
    let window_ms = time(
        reps * 5,
        || primed.clone(),
        |mut tracker| tracker.track_view(next, None),
    );

    progress("cloud step");
    let depth = inputs.depth.view();
    let k = &inputs.depth_intrinsics;
    let (min, max, voxel) = (inputs.crop_min_m, inputs.crop_max_m, inputs.voxel_m);
    let three_step = || {
        let mut points = deproject(depth, None, k);
        crop(&mut points, min, max);
        let n = points.len();
        (n, voxel_downsample(&points, voxel))
    };
    let mut builder = CloudBuilder::new();
    let (cloud_points, expected) = three_step();
    if builder.build(depth, None, k, min, max, voxel) != expected {
        return Err(BenchError::Missed("the one-pass cloud step"));
    }
    let cloud_ms = time(
        reps,
        || (),
        |()| builder.build(depth, None, k, min, max, voxel),
    );
    let cloud_three_step_ms = time(reps, || (), |()| three_step());
    Ok(Timings {
        full_frame_ms,
        window_ms,
        cloud_ms,
        full_frame_dense_ms,
        cloud_three_step_ms,
        cloud_points,
        cloud_voxels: expected.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_give_the_expected_answers() {
        let inputs = inputs();
        let t = run(&inputs, 1, |_| {}).expect("inputs are consistent");
        assert!(
            t.cloud_voxels > 1000 && t.cloud_points > t.cloud_voxels,
            "{t:?}"
        );
        assert!(t.full_frame_ms.is_finite() && t.window_ms.is_finite());
    }
}
