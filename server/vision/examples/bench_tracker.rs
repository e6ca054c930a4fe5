//! Times the tracker's hot paths in one process: full-frame detection and windowed tracking on a
//! 1920×1080 BGRA frame with one marker, and the cloud step on a 512×424 depth map. Run with
//! `cargo run --release -p boothcap-vision --example bench_tracker`.

use std::time::Instant;

use boothcap_geometry::math::Point3;
use boothcap_vision::marker::{MarkerLut, detect_view};
use boothcap_vision::{
    BgraView, DepthImage, Intrinsics, MarkerSpec, Tracker, crop, deproject, voxel_downsample,
};

fn median_ms(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    median_ms(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (w, h) = (1920u32, 1080u32);
    // A textured, partly saturated background so the threshold's slow path is exercised too.
    let mut bgra = vec![0u8; (w * h * 4) as usize];
    let mut state = 12345u32;
    for y in 0..h {
        for x in 0..w {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let n = (state >> 24) as i32 - 128;
            let base = 110 + ((x / 40 + y / 40) % 2) as i32 * 40 + n / 8;
            let i = ((y * w + x) * 4) as usize;
            let tint = ((x / 200) % 3) as i32 * 30;
            bgra[i] = (base - tint / 2).clamp(0, 255) as u8;
            bgra[i + 1] = (base + tint).clamp(0, 255) as u8;
            bgra[i + 2] = (base + 20).clamp(0, 255) as u8;
            bgra[i + 3] = 255;
        }
    }
    let (mx, my, r) = (1203.4f64, 611.7f64, 14.0f64);
    for y in (my - r) as u32..=(my + r) as u32 + 1 {
        for x in (mx - r) as u32..=(mx + r) as u32 + 1 {
            if (f64::from(x) - mx).hypot(f64::from(y) - my) <= r {
                let i = ((y * w + x) * 4) as usize;
                bgra[i..i + 4].copy_from_slice(&[200, 60, 30, 255]);
            }
        }
    }
    let view = BgraView::new(w, h, &bgra)?;
    let spec: MarkerSpec = "name=blue,h=100..130,s=100..255,v=80..255".parse()?;
    let lut = MarkerLut::new(&spec);
    let full_ms = time(30, || {
        std::hint::black_box(detect_view(view, &lut, None, None));
    });
    let mut tracker = Tracker::new(vec![spec], Intrinsics::kinect_v2_color());
    let window_ms = time(200, || {
        let obs = tracker.track_view(view, None);
        std::hint::black_box(obs);
    });

    let k = Intrinsics::kinect_v2_depth();
    let mut depth = DepthImage::new(k.width, k.height, 0.001);
    for (i, d) in depth.data.iter_mut().enumerate() {
        let (u, v) = (i as u32 % k.width, i as u32 / k.width);
        *d = if (u * 7 + v * 13) % 17 == 0 {
            0
        } else {
            1500 + ((u + v) % 800) as u16 * 3
        };
    }
    let cloud_ms = time(30, || {
        let mut pts = deproject(depth.view(), None, &k);
        crop(
            &mut pts,
            Point3::new(-2.0, -2.0, 0.5),
            Point3::new(2.0, 2.0, 4.5),
        );
        std::hint::black_box(voxel_downsample(&pts, 0.02));
    });
    let deproject_ms = time(30, || {
        std::hint::black_box(deproject(depth.view(), None, &k));
    });
    let mut pts = deproject(depth.view(), None, &k);
    crop(
        &mut pts,
        Point3::new(-2.0, -2.0, 0.5),
        Point3::new(2.0, 2.0, 4.5),
    );
    let crop_ms = time(30, || {
        let mut all = deproject(depth.view(), None, &k);
        crop(
            &mut all,
            Point3::new(-2.0, -2.0, 0.5),
            Point3::new(2.0, 2.0, 4.5),
        );
        std::hint::black_box(all);
    }) - deproject_ms;
    let voxel_ms = time(30, || {
        std::hint::black_box(voxel_downsample(&pts, 0.02));
    });
    eprintln!(
        "cloud: deproject {deproject_ms:.3} ms, crop {crop_ms:.3} ms, voxel {voxel_ms:.3} ms, {} points → {} voxels",
        pts.len(),
        voxel_downsample(&pts, 0.02).len()
    );
    println!(
        "{{\"full_frame_ms\": {full_ms:.3}, \"window_ms\": {window_ms:.3}, \"cloud_ms\": {cloud_ms:.3}}}"
    );
    Ok(())
}
