//! Synthetic test images shared by the integration tests: textured backgrounds, anti-aliased
//! discs and rendered balls with depth, all with known ground truth.

#![allow(dead_code)]

use boothcap_vision::{ColorImage, DepthImage, Intrinsics};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

pub const BLUE: [u8; 3] = [30, 60, 200];

pub fn blue_spec() -> boothcap_vision::MarkerSpec {
    "name=blue,h=100..130,s=100..255,v=80..255"
        .parse()
        .expect("valid spec")
}

/// A grey, lightly tinted texture (smooth waves plus a checkerboard), the kind of neutral,
/// structured background a booth wall or a painter's clothes give.
pub fn textured_background(width: u32, height: u32) -> ColorImage {
    let mut img = ColorImage::new(width, height);
    for y in 0..height {
        for x in 0..width {
            let (fx, fy) = (f64::from(x), f64::from(y));
            let wave = 40.0 * (fx / 7.0).sin() * (fy / 11.0).cos();
            let checker = if (x / 16 + y / 16) % 2 == 0 {
                25.0
            } else {
                -25.0
            };
            let g = (120.0 + wave + checker).clamp(0.0, 255.0);
            let px = [
                (g + 6.0).min(255.0) as u8,
                g as u8,
                (g - 4.0).max(0.0) as u8,
            ];
            img.put(x, y, px);
        }
    }
    img
}

fn get(img: &ColorImage, x: u32, y: u32) -> [f64; 3] {
    let i = (y as usize * img.width as usize + x as usize) * 3;
    [
        f64::from(img.data[i]),
        f64::from(img.data[i + 1]),
        f64::from(img.data[i + 2]),
    ]
}

/// Blends an anti-aliased disc over the image: each pixel takes the fraction of its area inside
/// the disc (16×16 supersampling) of `rgb`, as a camera's optics and sensor area do.
pub fn draw_disc(img: &mut ColorImage, cx: f64, cy: f64, radius: f64, rgb: [u8; 3]) {
    draw_disc_with(img, cx, cy, radius, |_, _| rgb);
}

/// Like [`draw_disc`] with a colour that may vary over the disc (per sample position).
pub fn draw_disc_with(
    img: &mut ColorImage,
    cx: f64,
    cy: f64,
    radius: f64,
    rgb_at: impl Fn(f64, f64) -> [u8; 3],
) {
    const S: u32 = 16;
    let x0 = (cx - radius - 1.0).floor().max(0.0) as u32;
    let y0 = (cy - radius - 1.0).floor().max(0.0) as u32;
    let x1 = ((cx + radius + 1.0).ceil() as u32).min(img.width - 1);
    let y1 = ((cy + radius + 1.0).ceil() as u32).min(img.height - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let mut acc = [0.0f64; 3];
            let mut inside = 0u32;
            for sy in 0..S {
                for sx in 0..S {
                    let px = f64::from(x) - 0.5 + (f64::from(sx) + 0.5) / f64::from(S);
                    let py = f64::from(y) - 0.5 + (f64::from(sy) + 0.5) / f64::from(S);
                    if (px - cx).powi(2) + (py - cy).powi(2) <= radius * radius {
                        let c = rgb_at(px, py);
                        for k in 0..3 {
                            acc[k] += f64::from(c[k]);
                        }
                        inside += 1;
                    }
                }
            }
            if inside == 0 {
                continue;
            }
            let a = f64::from(inside) / f64::from(S * S);
            let bg = get(img, x, y);
            let mut out = [0u8; 3];
            for k in 0..3 {
                let fg = acc[k] / f64::from(inside);
                out[k] = (a * fg + (1.0 - a) * bg[k]).round().clamp(0.0, 255.0) as u8;
            }
            img.put(x, y, out);
        }
    }
}

/// Adds independent Gaussian noise of `sigma` grey levels to every channel.
pub fn add_noise(img: &mut ColorImage, sigma: f64, seed: u64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let normal = Normal::new(0.0, sigma).expect("valid sigma");
    for c in &mut img.data {
        *c = (f64::from(*c) + normal.sample(&mut rng))
            .round()
            .clamp(0.0, 255.0) as u8;
    }
}

/// A rendered ball: colour image with the ball's anti-aliased disc over a textured background,
/// and a millimetre depth map of the ball in front of a wall, with per-pixel Gaussian depth
/// noise of `depth_sigma_m` before quantisation.
pub fn render_ball(
    k: &Intrinsics,
    centre: [f64; 3],
    radius_m: f64,
    wall_z_m: f64,
    depth_sigma_m: f64,
    seed: u64,
) -> (ColorImage, DepthImage) {
    let mut rng = StdRng::seed_from_u64(seed);
    let normal = Normal::new(0.0, depth_sigma_m.max(1e-12)).expect("valid sigma");
    let mut color = textured_background(k.width, k.height);
    let mut depth = DepthImage::new(k.width, k.height, 0.001);
    let c = centre;
    // Ray–sphere intersection along the pixel's ray (d = ((u−cx)/fx, (v−cy)/fy, 1)): returns the
    // nearest hit's z.
    let hit_z = |u: f64, v: f64| -> Option<f64> {
        let d = [(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0];
        let a = d[0] * d[0] + d[1] * d[1] + 1.0;
        let b = -2.0 * (d[0] * c[0] + d[1] * c[1] + d[2] * c[2]);
        let cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2] - radius_m * radius_m;
        let disc = b * b - 4.0 * a * cc;
        (disc >= 0.0).then(|| (-b - disc.sqrt()) / (2.0 * a))
    };
    const S: u32 = 8;
    let (u_c, v_c) = (k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy);
    let r_px = k.fx * radius_m / c[2] + 3.0;
    for y in 0..k.height {
        for x in 0..k.width {
            let (fx, fy) = (f64::from(x), f64::from(y));
            let near = (fx - u_c).abs() <= r_px && (fy - v_c).abs() <= r_px;
            let z_m = if near { hit_z(fx, fy) } else { None }.unwrap_or(wall_z_m);
            let noisy = z_m + normal.sample(&mut rng);
            depth.data[(y * k.width + x) as usize] = (noisy * 1000.0).round() as u16;
            if !near {
                continue;
            }
            let mut inside = 0;
            for sy in 0..S {
                for sx in 0..S {
                    let px = fx - 0.5 + (f64::from(sx) + 0.5) / f64::from(S);
                    let py = fy - 0.5 + (f64::from(sy) + 0.5) / f64::from(S);
                    if hit_z(px, py).is_some() {
                        inside += 1;
                    }
                }
            }
            if inside > 0 {
                let a = f64::from(inside) / f64::from(S * S);
                let bg = get(&color, x, y);
                let mut out = [0u8; 3];
                for ch in 0..3 {
                    out[ch] = (a * f64::from(BLUE[ch]) + (1.0 - a) * bg[ch]).round() as u8;
                }
                color.put(x, y, out);
            }
        }
    }
    (color, depth)
}
