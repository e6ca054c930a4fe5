// OpenCV-style HSV (H 0–179, S and V 0–255) bit-exact with server/vision/src/hsv.rs, marker masks, and pixel picking.

const SHIFT = 12;
const HALF = 1 << (SHIFT - 1);
const SDIV = new Int32Array(256);
const HDIV = new Int32Array(256);
for (let i = 1; i < 256; i++) {
  SDIV[i] = Math.trunc((2 * (255 << SHIFT) + i) / (2 * i));
  HDIV[i] = Math.trunc((2 * (180 << SHIFT) + 6 * i) / (12 * i));
}

/** RGB (0–255 each) to OpenCV's 8-bit HSV: [h 0–179, s 0–255, v 0–255]. */
export function rgbToHsv(r, g, b) {
  const v = Math.max(r, g, b);
  const diff = v - Math.min(r, g, b);
  const s = (diff * SDIV[v] + HALF) >> SHIFT;
  let num;
  if (v === r) num = g - b;
  else if (v === g) num = b - r + 2 * diff;
  else num = r - g + 4 * diff;
  let h = (num * HDIV[diff] + HALF) >> SHIFT;
  if (h < 0) h += 180;
  return [h, s, v];
}

/** OpenCV HSV back to RGB (for swatches). */
export function hsvToRgb(h, s, v) {
  const hd = Math.min(h, 179) * 2;
  const sf = s / 255;
  const c = v * sf;
  const hp = hd / 60;
  const x = c * (1 - Math.abs((hp % 2) - 1));
  const [r1, g1, b1] = [[c, x, 0], [x, c, 0], [0, c, x], [0, x, c], [x, 0, c], [c, 0, x]][Math.min(5, Math.floor(hp))];
  const m = v - c;
  const q = (t) => Math.max(0, Math.min(255, Math.round(t + m)));
  return [q(r1), q(g1), q(b1)];
}

/** Whether a hue is inside [lo, hi], which wraps past 0 when lo > hi (red: [170, 10]). */
export function hueIn(h, [lo, hi]) {
  return lo <= hi ? h >= lo && h <= hi : h >= lo || h <= hi;
}

/** Whether an HSV triple passes a marker spec {hue, sat, val}. */
export function specContains(spec, h, s, v) {
  return hueIn(h, spec.hue) && s >= spec.sat[0] && s <= spec.sat[1] && v >= spec.val[0] && v <= spec.val[1];
}

/**
 * Paints the pixels of `image` (ImageData of the preview) that pass each spec into `out`
 * (ImageData of the same size) in that spec's colour, transparent elsewhere; returns the counts.
 */
export function paintMask(image, specs, colours, out) {
  const src = image.data;
  const dst = out.data;
  const counts = specs.map(() => 0);
  for (let i = 0; i < src.length; i += 4) {
    const [h, s, v] = rgbToHsv(src[i], src[i + 1], src[i + 2]);
    let hit = -1;
    for (let k = 0; k < specs.length; k++) {
      if (specContains(specs[k], h, s, v)) {
        hit = k;
        break;
      }
    }
    if (hit >= 0) {
      const c = colours[hit % colours.length];
      dst[i] = c[0];
      dst[i + 1] = c[1];
      dst[i + 2] = c[2];
      dst[i + 3] = 200;
      counts[hit] += 1;
    } else {
      dst[i + 3] = 0;
    }
  }
  return counts;
}

/**
 * A spec range around a picked HSV colour: hue ± dh (wrapping past 0), saturation and value from
 * a fraction of the pick up to 255 (a ball is lit unevenly, darker and paler at its edge).
 */
export function rangeAround([h, s, v], { dh = 10, sFrac = 0.6, vFrac = 0.45 } = {}) {
  const lo = (h - dh + 180) % 180;
  const hi = (h + dh) % 180;
  return {
    hue: [lo, hi],
    sat: [Math.max(0, Math.floor(s * sFrac)), 255],
    val: [Math.max(0, Math.floor(v * vFrac)), 255],
  };
}

/**
 * The marker colour under (x, y) in ImageData: of the pixels within `radius`, the most saturated
 * one. Markers are saturated balls only a few preview pixels wide, so a median over the square
 * would mix in the background around them.
 */
export function pickHsv(image, x, y, radius = 1) {
  let best = null;
  for (let dy = -radius; dy <= radius; dy++) {
    for (let dx = -radius; dx <= radius; dx++) {
      const px = Math.min(image.width - 1, Math.max(0, Math.round(x) + dx));
      const py = Math.min(image.height - 1, Math.max(0, Math.round(y) + dy));
      const i = (py * image.width + px) * 4;
      const hsv = rgbToHsv(image.data[i], image.data[i + 1], image.data[i + 2]);
      if (!best || hsv[1] * hsv[2] > best[1] * best[2]) best = hsv;
    }
  }
  return best;
}
