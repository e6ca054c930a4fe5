// Camera cards: one per node with its state, timing figures and latest preview JPEG from the live socket.

import { paintMask } from './hsv.js';
import { el, fmt, fmtSigned } from './util.js';

/** Mask tints per marker index (as on the markers page). */
const MASK_COLOURS = [[255, 0, 255], [0, 255, 255], [255, 255, 0], [255, 128, 0], [0, 255, 0], [255, 64, 64]];

// The figures each card shows; adding one (e.g. a calibration residual) is one line here.
// Units sit in the labels so the values stay short enough to read from across the booth.
const STATS = [
  { key: 'fps', label: 'fps', title: 'marker batches per second received', format: (n) => fmt(n.fps, 1), bad: (n) => n.connected && typeof n.fps === 'number' && n.fps < 5 },
  { key: 'latency_ms', label: 'latency ms', title: 'capture to aggregator', format: (n) => fmt(n.latency_ms, 1) },
  { key: 'clock_offset_ms', label: 'offset ms', title: 'node clock minus aggregator clock', format: (n) => fmtSigned(n.clock_offset_ms, 1) },
  { key: 'rtt_ms', label: 'rtt ms', title: 'round trip of the clock-sync ping', format: (n) => fmt(n.rtt_ms, 2) },
  { key: 'drops', label: 'drops', title: 'messages lost or dropped', format: (n) => (typeof n.drops === 'number' ? String(n.drops) : '—'), bad: (n) => n.drops > 0 },
  { key: 'refused', label: 'refused', title: 'data refused from this name: forged sequence numbers, capture or pong times off the clock (last reason in /api/nodes)', format: (n) => String(refusedCount(n)), bad: (n) => refusedCount(n) > 0 },
  { key: 'calibration_residual_m', label: 'calib mm', title: 'calibration RMS residual', optional: true, format: (n) => fmt(n.calibration_residual_m * 1000, 1) },
  { key: 'calibration_latency_ms', label: 'cam latency ms', title: 'the camera latency the active calibration takes out of its stamps (wand time offset against the reference camera), ± its standard deviation', optional: true, format: formatLatency },
];

/** A calibrated latency with its σ when the calibration estimated one: "41.3 ±0.4". */
function formatLatency(n) {
  const sigma = n.calibration_latency_sigma_ms;
  const text = fmt(n.calibration_latency_ms, 1);
  return typeof sigma === 'number' && sigma > 0 ? `${text} ±${fmt(sigma, 1)}` : text;
}

/** How many messages the aggregator refused from a node (0 from an older aggregator). */
function refusedCount(n) {
  const r = n.refused || {};
  return (r.seq || 0) + (r.time || 0) + (r.pongs || 0);
}

/** The state of a node in words, and whether it is bad (red). */
export function nodeState(node) {
  if (!node.connected) return { text: 'DISCONNECTED', bad: true };
  if (node.tracking === false) return { text: 'NO MARKER', bad: true };
  if (node.moved === true) return { text: 'MOVED', bad: true };
  return { text: 'TRACKING', bad: false };
}

export class CameraCards {
  constructor(container, emptyNote, countNode) {
    this.container = container;
    this.emptyNote = emptyNote;
    this.countNode = countNode;
    this.cards = new Map(); // name -> { root, state, stats: Map, img, noPreview, url }
    this.stale = false;
    this.specs = []; // marker specs whose masks are drawn over the previews
  }

  /** The marker specs (OpenCV HSV ranges) whose masks the previews show. */
  setSpecs(specs) {
    this.specs = Array.isArray(specs) ? specs : [];
    if (!this.specs.length) for (const card of this.cards.values()) card.mask.hidden = true;
  }

  /** Updates every card from a nodes list (the ~1 Hz nodes message or GET /api/nodes). */
  update(nodes) {
    const seen = new Set();
    for (const node of nodes) {
      if (!node || typeof node.name !== 'string') continue;
      seen.add(node.name);
      this.fill(this.card(node.name), node);
    }
    for (const [name, card] of this.cards) {
      if (!seen.has(name)) {
        if (card.url) URL.revokeObjectURL(card.url);
        card.root.remove();
        this.cards.delete(name);
      }
    }
    this.emptyNote.hidden = this.cards.size > 0;
    const bad = nodes.filter((n) => nodeState(n).bad).length;
    this.countNode.textContent = nodes.length ? `${nodes.length - bad}/${nodes.length} OK` : '';
  }

  /** Shows a preview JPEG (bytes) for a node, replacing and revoking the previous Blob URL. */
  preview(name, jpeg) {
    const card = this.card(name);
    const url = URL.createObjectURL(new Blob([jpeg], { type: 'image/jpeg' }));
    const old = card.url;
    card.url = url;
    card.img.src = url;
    card.img.hidden = false;
    card.noPreview.hidden = true;
    if (old) URL.revokeObjectURL(old);
    if (this.specs.length && !card.masking) this.drawMask(card, jpeg);
  }

  /** Draws the marker masks over a card's preview, computed here from the preview's pixels. */
  async drawMask(card, jpeg) {
    card.masking = true;
    try {
      const bitmap = await createImageBitmap(new Blob([jpeg], { type: 'image/jpeg' }));
      const { width, height } = bitmap;
      const c = card.mask;
      if (c.width !== width || c.height !== height) {
        c.width = width;
        c.height = height;
      }
      const ctx = c.getContext('2d', { willReadFrequently: true });
      ctx.drawImage(bitmap, 0, 0);
      bitmap.close();
      const image = ctx.getImageData(0, 0, width, height);
      const out = ctx.createImageData(width, height);
      const counts = paintMask(image, this.specs, MASK_COLOURS, out);
      ctx.putImageData(out, 0, 0);
      c.hidden = false;
      card.root.dataset.maskPixels = String(counts.reduce((a, b) => a + b, 0));
    } catch {
      /* a preview that does not decode is skipped */
    } finally {
      card.masking = false;
    }
  }

  /** Dims every card while the node figures are out of date (the live socket is down). */
  setStale(stale) {
    if (stale === this.stale) return;
    this.stale = stale;
    for (const card of this.cards.values()) {
      card.root.classList.toggle('is-stale', stale);
      if (stale) card.state.textContent = 'NO DATA';
      else if (card.node) this.fill(card, card.node);
    }
    if (stale) this.countNode.textContent = 'no data';
  }

  card(name) {
    let card = this.cards.get(name);
    if (card) return card;
    const nameNode = el('span', { className: 'cam-name', textContent: name, title: name });
    const state = el('span', { className: 'cam-state bad', textContent: '…' });
    const img = el('img', { alt: `latest frame of ${name}`, decoding: 'async', hidden: true });
    const noPreview = el('span', { className: 'no-preview', textContent: 'no preview yet' });
    const mask = el('canvas', { className: 'cam-mask', hidden: true, 'aria-hidden': 'true' });
    const moved = el('span', { className: 'cam-moved', textContent: 'moved — recalibrate', hidden: true, title: 'the camera moved since it was calibrated' });
    const stats = new Map();
    const dl = el('dl', { className: 'cam-stats' });
    for (const s of STATS) {
      const dd = el('dd', { textContent: '—' });
      const wrap = el('div', { hidden: s.optional ? true : undefined, title: s.title }, el('dt', { textContent: s.label }), dd);
      stats.set(s.key, { dd, wrap });
      dl.append(wrap);
    }
    const root = el('article', { className: 'cam-card', dataset: { node: name } },
      el('div', { className: 'cam-preview' }, img, mask, noPreview),
      el('div', { className: 'cam-body' }, el('div', { className: 'cam-head' }, nameNode, state), moved, dl));
    if (this.stale) root.classList.add('is-stale');
    card = { root, state, stats, img, mask, moved, noPreview, url: null, masking: false };
    this.cards.set(name, card);
    // Cards keep the order in which nodes first appear (the server's order on the first message).
    this.container.append(root);
    this.emptyNote.hidden = true;
    return card;
  }

  fill(card, node) {
    card.node = node;
    const st = this.stale ? { text: 'NO DATA', bad: false } : nodeState(node);
    card.state.textContent = st.text;
    card.state.className = `cam-state ${st.bad ? 'bad' : 'ok'}`;
    card.root.classList.toggle('is-bad', st.bad);
    card.root.dataset.state = st.bad ? 'bad' : 'ok';
    card.root.classList.toggle('is-moved', node.moved === true);
    card.moved.hidden = node.moved !== true;
    for (const s of STATS) {
      const { dd, wrap } = card.stats.get(s.key);
      if (s.optional) {
        const has = typeof node[s.key] === 'number';
        wrap.hidden = !has;
        if (!has) continue;
      }
      dd.textContent = s.format(node);
      dd.classList.toggle('bad', Boolean(s.bad && s.bad(node)));
    }
  }
}
