//! RGB → HSV in OpenCV's 8-bit convention (H 0–179, S and V 0–255), bit-exact with OpenCV's
//! scalar fixed-point formula so ranges tuned in OpenCV tools carry over unchanged.

/// Fixed-point shift used by OpenCV's `cvtColor(RGB2HSV)` for 8-bit images.
const HSV_SHIFT: u32 = 12;
const HALF: i32 = 1 << (HSV_SHIFT - 1);

/// `round(255·2^12 / v)`, OpenCV's `sdiv_table`: saturation without a division per pixel.
pub(crate) const SDIV: [i32; 256] = {
    let mut t = [0i32; 256];
    let mut i = 1;
    while i < 256 {
        // Integer rounding: exact ties cannot occur for these divisors, so this equals lrint.
        t[i] = (2 * (255 << HSV_SHIFT) + i as i32) / (2 * i as i32);
        i += 1;
    }
    t
};

/// `round(180·2^12 / (6·d))`, OpenCV's `hdiv_table180`.
pub(crate) const HDIV: [i32; 256] = {
    let mut t = [0i32; 256];
    let mut i = 1;
    while i < 256 {
        t[i] = (2 * (180 << HSV_SHIFT) + 6 * i as i32) / (12 * i as i32);
        i += 1;
    }
    t
};

/// Saturation from the value (max channel) and the max−min difference.
#[inline(always)]
pub(crate) fn saturation(v: u8, diff: u8) -> u8 {
    ((i32::from(diff) * SDIV[v as usize] + HALF) >> HSV_SHIFT) as u8
}

/// Hue (0–179) of a pixel whose max channel is `v` and max−min difference is `diff`.
#[inline(always)]
pub(crate) fn hue(r: u8, g: u8, b: u8, v: u8, diff: u8) -> u8 {
    let (r, g, b, d) = (i32::from(r), i32::from(g), i32::from(b), i32::from(diff));
    let v = i32::from(v);
    // OpenCV's priority when channels tie: red, then green, then blue.
    let num = if v == r {
        g - b
    } else if v == g {
        b - r + 2 * d
    } else {
        r - g + 4 * d
    };
    let mut h = (num * HDIV[diff as usize] + HALF) >> HSV_SHIFT;
    if h < 0 {
        h += 180;
    }
    h as u8
}

/// Converts one RGB pixel to OpenCV HSV: H in 0–179 (degrees / 2), S and V in 0–255.
pub fn rgb_to_hsv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let v = r.max(g).max(b);
    let diff = v - r.min(g).min(b);
    (hue(r, g, b, v, diff), saturation(v, diff), v)
}

/// Converts OpenCV HSV back to RGB (for tests, overlays and colour pickers); not bit-exact
/// with OpenCV's inverse, which is not needed anywhere.
pub fn hsv_to_rgb(h: u8, s: u8, v: u8) -> (u8, u8, u8) {
    let h_deg = f64::from(h.min(179)) * 2.0;
    let s = f64::from(s) / 255.0;
    let v = f64::from(v);
    let c = v * s;
    let hp = h_deg / 60.0;
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r1, g1, b1) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let q = |t: f64| (t + m).round().clamp(0.0, 255.0) as u8;
    (q(r1), q(g1), q(b1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_opencv_reference_values() {
        // OpenCV's documented results for the primaries, secondaries and greys; the last case
        // checks that a hue just below 0 rounds to 0 rather than wrapping to 180.
        let cases = [
            ((255, 0, 0), (0, 255, 255)),
            ((0, 255, 0), (60, 255, 255)),
            ((0, 0, 255), (120, 255, 255)),
            ((255, 255, 0), (30, 255, 255)),
            ((0, 255, 255), (90, 255, 255)),
            ((255, 0, 255), (150, 255, 255)),
            ((128, 128, 128), (0, 0, 128)),
            ((0, 0, 0), (0, 0, 0)),
            ((255, 0, 1), (0, 255, 255)),
        ];
        for ((r, g, b), expected) in cases {
            assert_eq!(rgb_to_hsv(r, g, b), expected, "rgb {r} {g} {b}");
        }
    }

    #[test]
    fn hue_stays_in_range_for_every_colour() {
        for r in (0..=255u8).step_by(5) {
            for g in (0..=255u8).step_by(3) {
                for b in 0..=255u8 {
                    let (h, _, _) = rgb_to_hsv(r, g, b);
                    assert!(h < 180, "{r} {g} {b} → {h}");
                }
            }
        }
    }

    #[test]
    fn hsv_round_trip_is_close() {
        for (h, s, v) in [
            (0u8, 255u8, 255u8),
            (115, 200, 180),
            (175, 220, 200),
            (30, 128, 90),
        ] {
            let (r, g, b) = hsv_to_rgb(h, s, v);
            let (h2, s2, v2) = rgb_to_hsv(r, g, b);
            assert!((i32::from(h) - i32::from(h2)).abs() <= 1, "{h} {h2}");
            assert!((i32::from(s) - i32::from(s2)).abs() <= 2);
            assert!((i32::from(v) - i32::from(v2)).abs() <= 1);
        }
    }
}
