// One session's page: its 3D path, time plots with trimming, quality strip, statistics, downloads, strokes, the robot check, comparison, delete.

import { api } from './api.js';
import { TimePlots } from './plots.js';
import { RobotPanel } from './robot.js';
import { toast } from './toast.js';
import { $, el, fmt, fmtDuration, fmtTime, nameColour, cssColour } from './util.js';
import { View3D } from './view3d.js';

const PRED = [0.71, 0.48, 1.0];
const REF = [0.55, 0.6, 0.68];

/** Parses the path CSV (documented header; `views` joined by ';'): rows as objects. */
export function parsePathCsv(text) {
  const lines = text.split(/\r?\n/).filter((l) => l.length);
  if (!lines.length) return [];
  const header = lines[0].split(',');
  const col = (name) => header.indexOf(name);
  const [ti, gi, xi, yi, zi, si, vi, ri, pi, qi] = ['t_s', 'target', 'x_m', 'y_m', 'z_m', 'speed_mps', 'views', 'residual_m', 'predicted', 'qw'].map(col);
  const num = (c) => (c === '' || c === undefined ? null : Number(c));
  return lines.slice(1).map((line) => {
    const c = line.split(',');
    return {
      t: num(c[ti]),
      target: c[gi],
      x: num(c[xi]),
      y: num(c[yi]),
      z: num(c[zi]),
      speed: num(c[si]),
      views: c[vi] ? c[vi].split(';').filter(Boolean) : [],
      residual: num(c[ri]),
      predicted: c[pi] === 'true' || c[pi] === '1',
      oriented: qi >= 0 && c[qi] !== undefined && c[qi] !== '',
    };
  }).filter((r) => Number.isFinite(r.t) && Number.isFinite(r.x));
}

/**
 * Pairs spray_on with the next spray_off of the same source (the trigger LED's, or marked by
 * hand over the API) into strokes, in time order: [{on_s, off_s|null, source}].
 */
export function strokes(events) {
  const out = [];
  const open = new Map();
  for (const e of [...events].sort((a, b) => a.t_s - b.t_s)) {
    const current = open.get(e.source);
    if (e.kind === 'spray_on' && !current) {
      const stroke = { on_s: e.t_s, off_s: null, source: e.source };
      open.set(e.source, stroke);
      out.push(stroke);
    } else if (e.kind === 'spray_off' && current) {
      current.off_s = e.t_s;
      open.delete(e.source);
    }
  }
  return out;
}

/** The quality colour of a stored sample (like the live trail's). */
function quality(r) {
  if (r.predicted) return PRED;
  const res = Number.isFinite(r.residual) ? r.residual : 0;
  if (r.views.length >= 2 && res <= 0.005) return [0.24, 0.86, 0.52];
  if (r.views.length >= 1 && res <= 0.015) return [0.96, 0.77, 0.26];
  return [1.0, 0.36, 0.36];
}

export class SessionPage {
  /** sessions: the SessionsList (for the comparison choices and deleting); getNodes() for camera poses. */
  constructor({ sessions, getNodes }) {
    this.sessionsList = sessions;
    this.getNodes = getNodes;
    this.session = null;
    this.rows = [];
    this.trim = null;
    this.view = null;
    this.plots = null;
    this.loadSeq = 0;
    $('sess-view-reset').addEventListener('click', () => this.view?.resetView());
    $('sess-delete').addEventListener('click', () => this.remove());
    $('sess-download').addEventListener('input', () => this.updateLink());
    $('sess-download').addEventListener('submit', (ev) => ev.preventDefault());
    $('dl-clear-trim').addEventListener('click', () => this.setTrim(null));
    $('sess-compare').addEventListener('submit', (ev) => {
      ev.preventDefault();
      this.compare();
    });
    for (const id of ['dl-from', 'dl-to']) {
      $(id).addEventListener('input', () => {
        const from = Number($('dl-from').value);
        const to = Number($('dl-to').value);
        const sel = $('dl-from').value || $('dl-to').value
          ? { from: $('dl-from').value ? from : 0, to: $('dl-to').value ? to : this.duration() }
          : null;
        this.trim = sel;
        this.plots?.setSelection(sel);
      });
    }
  }

  /** Created on first use: the page's WebGL context only exists once someone opens a session. */
  ensureViews() {
    if (this.view) return;
    this.view = new View3D($('sess-canvas'), $('sess-labels'), (message) => toast(message, 'warn'));
    this.plots = new TimePlots({ x: $('sess-plot-x'), y: $('sess-plot-y'), z: $('sess-plot-z'), speed: $('sess-plot-speed') }, { windowS: 10 });
    this.plots.enableSelection((sel) => this.setTrim(sel, false));
    new ResizeObserver(() => this.drawQuality()).observe($('sess-quality'));
    this.robot = new RobotPanel(this);
  }

  duration() {
    return this.rows.length ? this.rows[this.rows.length - 1].t : (this.session?.duration_s ?? 0);
  }

  async show(id) {
    this.ensureViews();
    const seq = ++this.loadSeq;
    $('sess-title').textContent = `Session #${id}`;
    $('sess-meta').textContent = 'Loading…';
    $('cmp-stats').hidden = true;
    $('cmp-error').hidden = true;
    this.setTrim(null);
    const path = encodeURIComponent(id);
    let session;
    let csv;
    let events;
    try {
      [session, csv, events] = await Promise.all([
        api('GET', `api/sessions/${path}`),
        api('GET', `api/sessions/${path}/path.csv`),
        api('GET', `api/sessions/${path}/events`).catch(() => []),
      ]);
    } catch (err) {
      if (seq !== this.loadSeq) return;
      $('sess-meta').textContent = err.message;
      return;
    }
    if (seq !== this.loadSeq) return;
    this.session = session;
    this.rows = parsePathCsv(typeof csv === 'string' ? csv : '');
    this.events = Array.isArray(events) ? events : [];
    this.render();
  }

  render() {
    const s = this.session;
    const root = $('page-session');
    $('sess-title').textContent = s.name ?? `Session #${s.id}`;
    $('sess-meta').textContent = [
      `#${s.id}`, s.status, s.operator && `operator ${s.operator}`, s.part && `part ${s.part}`,
      `started ${fmtTime(s.started_at)}`, s.notes,
    ].filter(Boolean).join(' · ');
    $('sess-delete').disabled = s.status === 'recording';
    const rows = this.rows;
    const predicted = rows.filter((r) => r.predicted).length;
    const residuals = rows.map((r) => r.residual).filter(Number.isFinite);
    const meanViews = rows.length ? rows.reduce((a, r) => a + r.views.length, 0) / rows.length : null;
    const stats = [
      ['duration', fmtDuration(s.duration_s)],
      ['samples', rows.length.toLocaleString()],
      ['target', s.target ?? '—'],
      ['tracked', typeof s.tracked_fraction === 'number' ? `${(s.tracked_fraction * 100).toFixed(1)} %` : '—'],
      ['predicted', rows.length ? `${((predicted / rows.length) * 100).toFixed(1)} %` : '—'],
      ['path length m', fmt(s.path_length_m, 2)],
      ['mean speed m/s', fmt(s.mean_speed_mps, 3)],
      ['max speed m/s', fmt(s.max_speed_mps, 3)],
      ['mean residual mm', residuals.length ? fmt((residuals.reduce((a, b) => a + b, 0) / residuals.length) * 1000, 2) : '—'],
      ['cameras per sample', fmt(meanViews, 2)],
    ];
    $('sess-stats').replaceChildren(...stats.map(([k, v]) => el('div', {}, el('dt', { textContent: k }), el('dd', { textContent: v }))));

    // 3D: the cameras at their poses and the path coloured by quality (no robot until it is checked).
    this.view.setNodes(this.getNodes());
    this.view.setPaths([{ points: rows.map((r) => [r.x, r.y, r.z]), colours: rows.map(quality) }]);
    this.view.setRobot(null);
    this.robot.reset();
    this.legend([]);

    // Plots over the whole session.
    const duration = Math.max(1, this.duration());
    this.plots.clear();
    this.plots.windowS = duration;
    for (const r of rows) this.plots.push(r.target, { t: r.t, x: r.x, y: r.y, z: r.z, speed: r.speed, predicted: r.predicted });
    if (!rows.length) this.plots.requestDraw();
    this.drawQuality();

    // Strokes from the spray events.
    const list = strokes(this.events);
    $('sess-strokes-empty').hidden = list.length > 0;
    $('sess-strokes').replaceChildren(...list.map((k, i) => el('tr', {},
      el('td', { textContent: String(i + 1) }),
      el('td', { textContent: fmt(k.on_s, 2) }),
      el('td', { textContent: k.off_s === null ? 'still on' : fmt(k.off_s, 2) }),
      el('td', { textContent: k.off_s === null ? '—' : fmt(k.off_s - k.on_s, 2) }),
      el('td', { textContent: k.source }))));

    // Comparison choices: every other stopped session.
    const others = (this.sessionsList.list || []).filter((o) => o.id !== s.id && o.status !== 'recording');
    $('cmp-ref').replaceChildren(...others.map((o) => el('option', { value: String(o.id), textContent: `#${o.id} ${o.name}` })));
    $('cmp-run').disabled = others.length === 0;
    this.updateLink();
    root.dataset.loaded = String(s.id);
  }

  legend(extra) {
    this.legend3d([['#3ddc84', 'good'], ['#f5c542', 'fair'], ['#ff5c5c', 'poor'], ['#b57bff', 'predicted'], ...extra]);
  }

  /** The 3D view's legend: [[css colour, words], ...]. */
  legend3d(items) {
    $('sess-legend').replaceChildren(...items.map(([c, t]) => {
      const swatch = el('i');
      swatch.style.background = c;
      return el('span', {}, swatch, t);
    }));
  }

  /** The quality strip: a row per camera (lit where it saw the target), then predicted stretches. */
  drawQuality() {
    const c = $('sess-quality');
    const dpr = Math.min(window.devicePixelRatio || 1, 2);
    const cams = [...new Set(this.rows.flatMap((r) => r.views))].sort();
    const rowH = 14;
    const h = (cams.length + 1) * rowH + 4;
    c.style.height = `${h}px`;
    const w = Math.max(1, c.clientWidth);
    c.width = Math.round(w * dpr);
    c.height = Math.round(h * dpr);
    const ctx = c.getContext('2d');
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const left = 46;
    const pw = Math.max(10, w - left - 8);
    const duration = Math.max(1e-3, this.duration());
    const X = (t) => left + (t / duration) * pw;
    ctx.font = '11px system-ui, sans-serif';
    ctx.textBaseline = 'middle';
    ctx.textAlign = 'right';
    const labels = [...cams, 'pred.'];
    labels.forEach((name, i) => {
      ctx.fillStyle = '#9aa0a8';
      ctx.fillText(name, left - 4, i * rowH + rowH / 2 + 2);
      ctx.fillStyle = '#1c1e21';
      ctx.fillRect(left, i * rowH + 2, pw, rowH - 3);
    });
    const rows = this.rows;
    for (let k = 0; k < rows.length; k++) {
      const r = rows[k];
      const next = rows[k + 1];
      const x0 = X(r.t);
      const x1 = next ? Math.max(x0 + 1, X(next.t)) : x0 + 1;
      cams.forEach((cam, i) => {
        if (!r.views.includes(cam)) return;
        ctx.fillStyle = cssColour(nameColour(cam, i));
        ctx.fillRect(x0, i * rowH + 2, x1 - x0, rowH - 3);
      });
      if (r.predicted) {
        ctx.fillStyle = cssColour(PRED);
        ctx.fillRect(x0, cams.length * rowH + 2, x1 - x0, rowH - 3);
      }
    }
    if (this.trim) {
      ctx.fillStyle = 'rgba(0, 0, 0, 0.55)';
      ctx.fillRect(left, 0, Math.max(0, X(this.trim.from) - left), h);
      ctx.fillRect(X(this.trim.to), 0, Math.max(0, left + pw - X(this.trim.to)), h);
    }
  }

  /** Sets the trimmed range (seconds) from a drag on the plots or clears it. */
  setTrim(sel, redrawPlots = true) {
    const clamp = (t) => Math.max(0, Math.min(this.duration(), t));
    this.trim = sel ? { from: clamp(sel.from), to: clamp(sel.to) } : null;
    $('dl-from').value = this.trim ? this.trim.from.toFixed(2) : '';
    $('dl-to').value = this.trim ? this.trim.to.toFixed(2) : '';
    $('sess-trim').textContent = this.trim
      ? `trimmed to ${this.trim.from.toFixed(2)}–${this.trim.to.toFixed(2)} s`
      : 'drag on a plot to trim';
    if (redrawPlots) this.plots?.setSelection(this.trim);
    this.drawQuality();
    this.updateLink();
  }

  /** The export URL for the chosen format and processing options. */
  exportUrl() {
    if (!this.session) return '';
    const q = new URLSearchParams({ format: $('dl-format').value });
    const smooth = $('dl-smooth').value;
    if (smooth) q.set('smooth', smooth);
    const add = (key, id, factor = 1) => {
      const v = $(id).value.trim();
      if (v !== '' && Number.isFinite(Number(v))) q.set(key, String(Number(v) * factor));
    };
    add('simplify_m', 'dl-simplify', 0.001);
    add('resample_hz', 'dl-resample');
    add('max_gap_s', 'dl-gap');
    add('from_s', 'dl-from');
    add('to_s', 'dl-to');
    return `api/sessions/${encodeURIComponent(this.session.id)}/export?${q}`;
  }

  updateLink() {
    const url = this.exportUrl();
    const link = $('dl-link');
    link.href = url || '#';
    // The server's file name extensions (boothcap_formats::Format::extension).
    const ext = { kinectlog: 'log', rapid: 'mod', tum: 'txt', krl: 'zip', fanuc: 'zip', urscript: 'script' }[$('dl-format').value]
      ?? $('dl-format').value;
    link.download = this.session ? `session-${this.session.id}.${ext}` : '';
    $('dl-url').textContent = url;
  }

  async compare() {
    const s = this.session;
    const ref = $('cmp-ref').value;
    if (!s || !ref) return;
    const q = new URLSearchParams({ reference: ref });
    if ($('cmp-align').value) q.set('align', $('cmp-align').value);
    const maxDt = Number($('cmp-maxdt').value);
    // Two takes sample on grids of their own phase: pairs are matched within this time.
    if ($('cmp-maxdt').value !== '' && Number.isFinite(maxDt)) q.set('max_dt_s', String(maxDt));
    $('cmp-error').hidden = true;
    try {
      const [answer, csv] = await Promise.all([
        api('GET', `api/sessions/${encodeURIComponent(s.id)}/compare?${q}`),
        api('GET', `api/sessions/${encodeURIComponent(ref)}/path.csv`),
      ]);
      const mm = (v) => fmt(v * 1000, 1);
      const items = [
        ['pairs', String(answer.n)], ['RMSE mm', mm(answer.rmse_m)], ['mean mm', mm(answer.mean_m)],
        ['median mm', mm(answer.median_m)], ['std mm', mm(answer.std_m)], ['min mm', mm(answer.min_m)],
        ['max mm', mm(answer.max_m)], ['alignment', String(answer.align)],
      ];
      const box = $('cmp-stats');
      box.replaceChildren(...items.map(([k, v]) => el('div', {}, el('dt', { textContent: k }), el('dd', { textContent: v }))));
      box.hidden = false;
      const refRows = parsePathCsv(typeof csv === 'string' ? csv : '');
      this.view.setPaths([
        { points: this.rows.map((r) => [r.x, r.y, r.z]), colours: this.rows.map(quality) },
        { points: refRows.map((r) => [r.x, r.y, r.z]), colour: REF },
      ]);
      this.legend([[cssColour(REF), `#${ref} (reference)`]]);
    } catch (err) {
      $('cmp-error').textContent = err.message;
      $('cmp-error').hidden = false;
    }
  }

  async remove() {
    if (!this.session) return;
    if (await this.sessionsList.remove(this.session)) window.location.hash = '#/sessions';
  }
}
