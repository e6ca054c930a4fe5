// The markers page: pick a marker's colour from a camera preview, tune its HSV ranges over a live mask, and push the list to the nodes.

import { api } from './api.js';
import { paintMask, pickHsv, rangeAround, hsvToRgb } from './hsv.js';
import { toast } from './toast.js';
import { $, el } from './util.js';

/** Mask tints per marker index (the live cards use the same). */
export const MASK_COLOURS = [[255, 0, 255], [0, 255, 255], [255, 255, 0], [255, 128, 0], [0, 255, 0], [255, 64, 64]];

const SLIDERS = [
  ['hue', 0, 'H low', 179], ['hue', 1, 'H high', 179],
  ['sat', 0, 'S low', 255], ['sat', 1, 'S high', 255],
  ['val', 0, 'V low', 255], ['val', 1, 'V high', 255],
];

const clone = (specs) => specs.map((s) => ({ ...s, hue: [...s.hue], sat: [...s.sat], val: [...s.val] }));

export class MarkersPage {
  /** onSpecs(specs) runs when the list in use changes (the live cards draw its masks). */
  constructor({ onSpecs }) {
    this.onSpecs = onSpecs;
    this.specs = []; // being edited
    this.saved = []; // as the server has it
    this.configured = false;
    this.selected = 0;
    this.visible = false;
    this.image = null; // ImageData of the shown preview
    this.camera = '';
    this.pollTimer = null;
    this.decoding = false;
    this.canvas = $('mk-canvas');
    this.ctx = this.canvas.getContext('2d', { willReadFrequently: true });
    this.inputs = [];
    const box = $('mk-sliders');
    for (const [key, i, label, max] of SLIDERS) {
      const range = el('input', { type: 'range', min: '0', max: String(max), step: '1', 'aria-label': label, dataset: { key, i: String(i) } });
      const out = el('output', { className: 'mono' });
      range.addEventListener('input', () => {
        const spec = this.current();
        if (!spec) return;
        spec[key][i] = Number(range.value);
        out.textContent = range.value;
        this.changed();
      });
      box.append(el('label', { className: 'slider' }, el('span', { textContent: label }), range, out));
      this.inputs.push({ range, out, key, i });
    }
    $('mk-radius').addEventListener('input', () => {
      const spec = this.current();
      const mm = Number($('mk-radius').value);
      if (spec && Number.isFinite(mm) && mm > 0) {
        spec.radius_m = mm / 1000;
        this.changed();
      }
    });
    $('mk-marker').addEventListener('change', () => {
      this.selected = Number($('mk-marker').value) || 0;
      this.renderEditor();
      this.drawPreview();
    });
    $('mk-camera').addEventListener('change', () => {
      this.camera = $('mk-camera').value;
      this.image = null;
      this.drawPreview();
    });
    $('mk-show-mask').addEventListener('change', () => this.drawPreview());
    $('mk-add').addEventListener('click', () => this.addMarker());
    $('mk-remove').addEventListener('click', () => this.removeMarker());
    $('mk-apply').addEventListener('click', () => this.apply());
    $('mk-revert').addEventListener('click', () => {
      this.specs = clone(this.saved);
      this.selected = Math.min(this.selected, Math.max(0, this.specs.length - 1));
      this.renderEditor();
      this.drawPreview();
    });
    this.canvas.addEventListener('click', (ev) => this.pick(ev));
  }

  current() {
    return this.specs[this.selected] ?? null;
  }

  /** The specs in use for masks: what the server has (the live page), or the edit (this page). */
  async load() {
    try {
      const answer = await api('GET', 'api/markers');
      this.adopt(answer);
    } catch (err) {
      if (err.status !== 0) toast(err.message, 'error');
    }
  }

  adopt(answer) {
    if (!answer || !Array.isArray(answer.markers)) return;
    const fresh = JSON.stringify(answer.markers) !== JSON.stringify(this.saved);
    const dirty = JSON.stringify(this.specs) !== JSON.stringify(this.saved);
    this.saved = clone(answer.markers);
    this.configured = Boolean(answer.configured);
    if (fresh && !dirty) {
      this.specs = clone(this.saved);
      this.selected = Math.min(this.selected, Math.max(0, this.specs.length - 1));
      this.renderEditor();
      this.onSpecs?.(this.saved);
    }
    this.renderNodes(answer.nodes || []);
    $('mk-status').textContent = this.configured ? 'list set here, pushed to every camera' : 'the cameras\u2019 own markers (not set here yet)';
  }

  show() {
    this.visible = true;
    this.load();
    clearInterval(this.pollTimer);
    this.pollTimer = setInterval(() => this.load(), 2000);
    this.drawPreview();
  }

  hide() {
    this.visible = false;
    clearInterval(this.pollTimer);
  }

  setNodes(nodes) {
    const names = nodes.map((n) => n.name);
    const select = $('mk-camera');
    const key = names.join('\n');
    if (select.dataset.key !== key) {
      select.dataset.key = key;
      select.replaceChildren(...names.map((n) => el('option', { value: n, textContent: n })));
      if (!names.includes(this.camera)) this.camera = names[0] ?? '';
      select.value = this.camera;
    }
  }

  /** A preview JPEG from the live socket; decoded only while this page shows that camera. */
  async preview(node, jpeg) {
    if (!this.visible || node !== this.camera || this.decoding) return;
    this.decoding = true;
    try {
      const bitmap = await createImageBitmap(new Blob([jpeg], { type: 'image/jpeg' }));
      if (this.canvas.width !== bitmap.width || this.canvas.height !== bitmap.height) {
        this.canvas.width = bitmap.width;
        this.canvas.height = bitmap.height;
      }
      this.ctx.drawImage(bitmap, 0, 0);
      bitmap.close();
      this.image = this.ctx.getImageData(0, 0, this.canvas.width, this.canvas.height);
      this.drawPreview();
    } catch {
      /* a JPEG that does not decode is skipped; the next one comes in half a second */
    } finally {
      this.decoding = false;
    }
  }

  /** Draws the preview with the edited specs' mask over it. */
  drawPreview() {
    if (!this.image) {
      this.ctx.fillStyle = '#1c1e21';
      this.ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
      this.ctx.fillStyle = '#9aa0a8';
      this.ctx.font = '14px system-ui, sans-serif';
      this.ctx.fillText(this.camera ? `waiting for ${this.camera}'s preview…` : 'no camera', 12, 24);
      return;
    }
    this.ctx.putImageData(this.image, 0, 0);
    if (!$('mk-show-mask').checked || !this.specs.length) return;
    const mask = new ImageData(this.image.width, this.image.height);
    const counts = paintMask(this.image, this.specs, MASK_COLOURS, mask);
    this.maskCounts = counts;
    const overlay = new OffscreenCanvas(mask.width, mask.height);
    overlay.getContext('2d').putImageData(mask, 0, 0);
    this.ctx.drawImage(overlay, 0, 0);
    const spec = this.current();
    if (spec) $('mk-pick').dataset.pixels = String(counts[this.selected] ?? 0);
  }

  pick(ev) {
    if (!this.image) return;
    const rect = this.canvas.getBoundingClientRect();
    const x = ((ev.clientX - rect.left) / rect.width) * this.canvas.width;
    const y = ((ev.clientY - rect.top) / rect.height) * this.canvas.height;
    const hsv = pickHsv(this.image, x, y);
    if (!this.current()) this.specs.push({ name: 'marker', radius_m: 0.02, ...rangeAround(hsv) });
    Object.assign(this.current(), rangeAround(hsv));
    const [r, g, b] = hsvToRgb(...hsv);
    const text = `picked H ${hsv[0]} S ${hsv[1]} V ${hsv[2]} at (${Math.round(x)}, ${Math.round(y)}) for ${this.current().name}`;
    $('mk-pick').replaceChildren(el('i', { className: 'swatch', style: `background: rgb(${r}, ${g}, ${b})` }), text);
    $('mk-pick').dataset.hsv = hsv.join(',');
    this.renderEditor();
    this.changed();
  }

  addMarker() {
    const name = window.prompt('Name of the new marker (letters, digits, - and _):', `marker${this.specs.length + 1}`);
    if (!name) return;
    if (this.specs.some((s) => s.name === name.trim())) {
      toast(`A marker named “${name.trim()}” exists already.`, 'warn');
      return;
    }
    this.specs.push({ name: name.trim(), hue: [100, 130], sat: [100, 255], val: [80, 255], radius_m: 0.02 });
    this.selected = this.specs.length - 1;
    this.renderEditor();
    this.changed();
  }

  removeMarker() {
    if (this.specs.length <= 1) {
      toast('The nodes need at least one marker.', 'warn');
      return;
    }
    this.specs.splice(this.selected, 1);
    this.selected = Math.max(0, this.selected - 1);
    this.renderEditor();
    this.changed();
  }

  changed() {
    const dirty = JSON.stringify(this.specs) !== JSON.stringify(this.saved);
    $('mk-apply').classList.toggle('is-dirty', dirty);
    $('mk-apply').textContent = dirty ? 'Send to cameras •' : 'Send to cameras';
    this.drawPreview();
  }

  renderEditor() {
    const select = $('mk-marker');
    select.replaceChildren(...this.specs.map((s, i) => el('option', { value: String(i), textContent: s.name })));
    select.value = String(this.selected);
    const spec = this.current();
    for (const { range, out, key, i } of this.inputs) {
      range.disabled = !spec;
      if (!spec) continue;
      range.value = String(spec[key][i]);
      out.textContent = String(spec[key][i]);
    }
    $('mk-radius').value = spec ? String(Math.round(spec.radius_m * 1000)) : '';
    this.changed();
  }

  renderNodes(nodes) {
    $('mk-nodes').replaceChildren(...nodes.map((n) => el('tr', { dataset: { node: n.name, applied: String(Boolean(n.applied)) } },
      el('td', { textContent: `${n.name}${n.connected ? '' : ' (offline)'}` }),
      el('td', { className: 'mono', textContent: Array.isArray(n.markers) ? n.markers.map((m) => m.name).join(', ') : 'not reported' }),
      el('td', { textContent: this.configured ? (n.applied ? 'yes' : 'pending…') : '—' }))));
  }

  async apply() {
    $('mk-error').hidden = true;
    try {
      const answer = await api('PUT', 'api/markers', this.specs);
      this.saved = clone(answer.markers);
      this.specs = clone(answer.markers);
      this.onSpecs?.(this.saved);
      this.adopt(answer);
      this.renderEditor();
      toast('Marker list sent to the cameras.', 'ok');
    } catch (err) {
      $('mk-error').textContent = err.message;
      $('mk-error').hidden = false;
    }
  }
}
