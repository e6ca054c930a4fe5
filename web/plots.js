// Live time plots (canvas 2D) of the fused marker's x, y, z and speed over the last seconds.

import { cssColour, nameColour } from './util.js';

const PRED = '#b57bff';
const GRID = '#2a2d31';
const AXIS_TEXT = '#9aa0a8';
const PAD_LEFT = 46;
const PAD_RIGHT = 8;

/**
 * One plot per channel over a shared sliding window. Data are pushed per target as
 * {t, x, y, z, speed, predicted}; drawing happens on requestAnimationFrame only after new data.
 */
export class TimePlots {
  constructor(canvases, { windowS = 10 } = {}) {
    this.windowS = windowS;
    this.channels = [
      { key: 'x', label: 'x', unit: 'm', canvas: canvases.x, minSpan: 0.1, decimals: 3 },
      { key: 'y', label: 'y', unit: 'm', canvas: canvases.y, minSpan: 0.1, decimals: 3 },
      { key: 'z', label: 'z', unit: 'm', canvas: canvases.z, minSpan: 0.1, decimals: 3 },
      { key: 'speed', label: 'speed', unit: 'm/s', canvas: canvases.speed, minSpan: 0.5, decimals: 2, floorZero: true },
    ];
    this.series = new Map(); // target -> { colour, points: [] }
    this.selection = null; // { from, to } in seconds: shaded outside (trimming a session)
    this.latest = -Infinity;
    this.pending = false;
    this.sizeDirty = true;
    this.frameFn = () => this.draw();
    const ro = new ResizeObserver(() => {
      this.sizeDirty = true;
      this.requestDraw();
    });
    for (const ch of this.channels) ro.observe(ch.canvas);
  }

  push(target, point) {
    let s = this.series.get(target);
    if (!s) {
      s = { colour: cssColour(nameColour(target, this.series.size)), points: [], start: 0 };
      this.series.set(target, s);
    }
    s.points.push(point);
    if (point.t > this.latest) this.latest = point.t;
    this.requestDraw();
  }

  /** The time (s) under a client x position on one of the plots (same layout as drawChannel). */
  timeAt(canvas, clientX) {
    const rect = canvas.getBoundingClientRect();
    const pw = Math.max(10, rect.width - PAD_LEFT - PAD_RIGHT);
    const f = Math.min(1, Math.max(0, (clientX - rect.left - PAD_LEFT) / pw));
    return this.latest - this.windowS + f * this.windowS;
  }

  /** Shades everything outside [from, to] (null clears it). */
  setSelection(sel) {
    this.selection = sel;
    this.requestDraw();
  }

  /** Lets the user drag a time range on any plot (mouse or finger); onSelect({from, to}) after each drag. */
  enableSelection(onSelect) {
    for (const ch of this.channels) {
      const c = ch.canvas;
      c.style.touchAction = 'pan-y';
      c.style.cursor = 'col-resize';
      let start = null;
      c.addEventListener('pointerdown', (ev) => {
        start = this.timeAt(c, ev.clientX);
        c.setPointerCapture(ev.pointerId);
      });
      c.addEventListener('pointermove', (ev) => {
        if (start === null) return;
        const t = this.timeAt(c, ev.clientX);
        this.setSelection({ from: Math.min(start, t), to: Math.max(start, t) });
      });
      const end = (ev) => {
        if (start === null) return;
        const t = this.timeAt(c, ev.clientX);
        const sel = { from: Math.min(start, t), to: Math.max(start, t) };
        start = null;
        // A click without a drag clears the trim.
        const keep = sel.to - sel.from > this.windowS * 0.005;
        this.setSelection(keep ? sel : null);
        onSelect(keep ? sel : null);
      };
      c.addEventListener('pointerup', end);
      c.addEventListener('pointercancel', () => { start = null; });
    }
  }

  clear() {
    this.series.clear();
    this.latest = -Infinity;
    this.requestDraw();
  }

  requestDraw() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(this.frameFn);
  }

  /** Drops points older than the window (with a little margin so the left edge stays drawn). */
  trim() {
    const cutoff = this.latest - this.windowS - 0.5;
    for (const s of this.series.values()) {
      let i = 0;
      while (i < s.points.length && s.points[i].t < cutoff) i++;
      if (i > 0) s.points.splice(0, i);
    }
  }

  draw() {
    this.pending = false;
    this.trim();
    const dpr = Math.min(window.devicePixelRatio || 1, 2);
    for (const ch of this.channels) this.drawChannel(ch, dpr);
    this.sizeDirty = false;
  }

  drawChannel(ch, dpr) {
    const c = ch.canvas;
    if (this.sizeDirty || c.width === 0) {
      const w = Math.max(1, Math.round(c.clientWidth * dpr));
      const h = Math.max(1, Math.round(c.clientHeight * dpr));
      if (c.width !== w || c.height !== h) {
        c.width = w;
        c.height = h;
      }
    }
    const ctx = c.getContext('2d');
    const W = c.width;
    const H = c.height;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, W, H);
    ctx.scale(dpr, dpr);
    const w = W / dpr;
    const h = H / dpr;
    const left = PAD_LEFT;
    const right = PAD_RIGHT;
    const top = 6;
    const bottom = 6;
    const pw = Math.max(10, w - left - right);
    const ph = Math.max(10, h - top - bottom);
    const t1 = this.latest;
    const t0 = t1 - this.windowS;

    // Value range over the visible window, padded, with a minimum span so noise does not fill the plot.
    let lo = Infinity;
    let hi = -Infinity;
    let current = null;
    for (const s of this.series.values()) {
      for (const p of s.points) {
        if (p.t < t0) continue;
        const v = p[ch.key];
        if (typeof v !== 'number' || !Number.isFinite(v)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
      const last = s.points[s.points.length - 1];
      if (last && current === null) current = last[ch.key];
    }
    const empty = !Number.isFinite(lo);
    if (empty) {
      lo = 0;
      hi = ch.minSpan;
    }
    const mid = (lo + hi) / 2;
    let span = Math.max(ch.minSpan, (hi - lo) * 1.15);
    lo = mid - span / 2;
    hi = mid + span / 2;
    if (ch.floorZero && lo < 0) {
      hi -= lo;
      lo = 0;
    }
    span = hi - lo;
    const X = (t) => left + ((t - t0) / this.windowS) * pw;
    const Y = (v) => top + (1 - (v - lo) / span) * ph;

    // Grid: a line per second, and three value lines with labels.
    ctx.strokeStyle = GRID;
    ctx.lineWidth = 1;
    ctx.beginPath();
    if (Number.isFinite(t1)) {
      for (let t = Math.ceil(t0); t <= t1; t += 1) {
        const x = Math.round(X(t)) + 0.5;
        ctx.moveTo(x, top);
        ctx.lineTo(x, top + ph);
      }
    }
    for (let i = 0; i <= 2; i++) {
      const y = Math.round(top + (i * ph) / 2) + 0.5;
      ctx.moveTo(left, y);
      ctx.lineTo(left + pw, y);
    }
    ctx.stroke();
    ctx.fillStyle = AXIS_TEXT;
    ctx.font = '11px system-ui, sans-serif';
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    const labelDecimals = span < 0.05 ? 3 : span < 1 ? 2 : 1;
    for (let i = 0; i <= 2 && !empty; i++) {
      const v = hi - (i * span) / 2;
      ctx.fillText(fixed(v, labelDecimals), left - 6, Math.min(h - 6, Math.max(6, top + (i * ph) / 2)));
    }

    // Lines: measured stretches in the target's colour, predicted stretches in violet.
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, pw, ph);
    ctx.clip();
    ctx.lineWidth = 2;
    ctx.lineJoin = 'round';
    for (const s of this.series.values()) {
      let prevPred = null;
      let started = false;
      for (const p of s.points) {
        const v = p[ch.key];
        if (typeof v !== 'number' || !Number.isFinite(v)) {
          started = false;
          continue;
        }
        const x = X(p.t);
        const y = Y(v);
        if (!started || p.predicted !== prevPred) {
          if (started) {
            ctx.lineTo(x, y);
            ctx.stroke();
          }
          ctx.beginPath();
          ctx.strokeStyle = p.predicted ? PRED : s.colour;
          ctx.moveTo(x, y);
          started = true;
          prevPred = p.predicted;
        } else {
          ctx.lineTo(x, y);
        }
      }
      if (started) ctx.stroke();
    }
    ctx.restore();

    if (this.selection) {
      // Trimmed-off stretches dimmed, the kept range's edges marked.
      const a = Math.max(left, X(this.selection.from));
      const b = Math.min(left + pw, X(this.selection.to));
      ctx.fillStyle = 'rgba(0, 0, 0, 0.55)';
      ctx.fillRect(left, top, Math.max(0, a - left), ph);
      ctx.fillRect(b, top, Math.max(0, left + pw - b), ph);
      ctx.fillStyle = '#f5c542';
      ctx.fillRect(a - 1, top, 2, ph);
      ctx.fillRect(b - 1, top, 2, ph);
    }

    // Channel name and current value, large enough to read from the spray booth.
    ctx.textAlign = 'left';
    ctx.textBaseline = 'top';
    ctx.font = '600 13px system-ui, sans-serif';
    ctx.fillStyle = AXIS_TEXT;
    ctx.fillText(ch.label, left + 6, top + 2);
    ctx.textAlign = 'right';
    ctx.font = '700 20px system-ui, sans-serif';
    const text = typeof current === 'number' && Number.isFinite(current) ? `${fixed(current, ch.decimals)} ${ch.unit}` : `— ${ch.unit}`;
    const tw = ctx.measureText(text).width;
    ctx.fillStyle = 'rgba(17, 18, 20, 0.8)';
    ctx.fillRect(left + pw - tw - 10, top, tw + 10, 24);
    ctx.fillStyle = '#e6e7e9';
    ctx.fillText(text, left + pw - 4, top + 2);
  }
}

/** toFixed without a "-0.00" for values that round to zero. */
function fixed(v, decimals) {
  const t = v.toFixed(decimals);
  return /^-0\.?0*$/.test(t) ? t.slice(1) : t;
}
