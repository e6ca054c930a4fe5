// The calibration page: the guided wand run with live progress, robot-frame points, the floor fit, tools with pivot (TCP) and aim (spray axis) calibration, and the history with apply and ICP refinement.

import { api } from './api.js';
import { toast } from './toast.js';
import { $, el, fmt, fmtTime } from './util.js';

const POLL_MS = 500;

const mm = (m) => (typeof m === 'number' && Number.isFinite(m) ? (m * 1000).toFixed(1) : '—');
const xyzMm = (v) => (Array.isArray(v) ? v.map((x) => (x * 1000).toFixed(1)).join(', ') : '—');

export class CalibrationPage {
  constructor({ getNodes, getMarkers }) {
    this.getNodes = getNodes;
    this.getMarkers = getMarkers;
    this.visible = false;
    this.timer = null;
    this.run = null;
    this.result = null; // the record the last stop returned (stored, not yet active)
    this.available = null; // whether this aggregator has the calibration API
    this.points = []; // the robot points as the server last listed them
    this.residuals = null; // each point's residual from the last solve (refused or applied), m
    $('cal-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      this.start();
    });
    $('cal-stop').addEventListener('click', () => this.stop());
    $('cal-cancel').addEventListener('click', () => this.cancel());
    $('cal-apply-result').addEventListener('click', () => this.result && this.applyRecord(this.result.id));
    $('hist-refresh').addEventListener('click', () => this.loadHistory());
    $('rob-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      this.addPoint();
    });
    $('rob-solve').addEventListener('click', () => this.solveRobot(false));
    $('rob-force').addEventListener('click', () => this.solveRobot(true));
    $('floor-fit').addEventListener('click', () => this.fitFloor());
    $('rob-clear').addEventListener('click', () => this.clearPoints());
    $('tool-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      this.defineTool();
    });
  }

  show() {
    this.visible = true;
    this.fillChoices();
    this.refreshAll();
  }

  hide() {
    this.visible = false;
    clearTimeout(this.timer);
  }

  async refreshAll() {
    await this.poll();
    if (this.available === false) return;
    this.loadHistory();
    this.loadPoints();
    this.loadTools();
  }

  fillChoices() {
    const markers = this.getMarkers().map((m) => m.name);
    const nodes = this.getNodes().map((n) => n.name);
    for (const [id, values, first] of [['cal-marker', markers, null], ['cal-reference', nodes, 'first camera']]) {
      const select = $(id);
      const key = values.join('\n');
      if (select.dataset.key === key) continue;
      select.dataset.key = key;
      const current = select.value;
      const opts = values.map((v) => el('option', { value: v, textContent: v }));
      if (first) opts.unshift(el('option', { value: '', textContent: first }));
      select.replaceChildren(...opts);
      if (values.includes(current)) select.value = current;
    }
  }

  showError(id, message) {
    const node = $(id);
    node.textContent = message ?? '';
    node.hidden = !message;
  }

  /** Reads the wand run and schedules the next read while it collects (or while the page shows). */
  async poll() {
    clearTimeout(this.timer);
    try {
      this.run = await api('GET', 'api/calibrations/wand');
      this.available = true;
    } catch (err) {
      if (err.status === 404 || err.status === 405) {
        this.available = false;
        this.showError('cal-error', 'This aggregator has no calibration API (GET /api/calibrations/wand answered 404).');
        this.renderRun({ state: 'unavailable', cameras: [] });
        return;
      }
      this.showError('cal-error', err.message);
    }
    if (this.run) this.renderRun(this.run);
    if (this.visible) this.timer = setTimeout(() => this.poll(), this.run?.state === 'collecting' ? POLL_MS : 2000);
  }

  renderRun(run) {
    const state = String(run.state ?? 'idle');
    const pill = $('cal-state');
    pill.textContent = state;
    pill.dataset.state = state;
    pill.className = `pill ${state === 'collecting' ? 'pill-rec' : state === 'failed' ? 'pill-bad' : state === 'done' ? 'pill-ok' : 'pill-idle'}`;
    const collecting = state === 'collecting';
    $('cal-start').disabled = collecting || this.available === false;
    $('cal-stop').disabled = !collecting;
    $('cal-cancel').disabled = !collecting;
    $('cal-elapsed').textContent = collecting && typeof run.elapsed_s === 'number' ? `${run.elapsed_s.toFixed(1)} s` : '';
    if (state === 'failed' && run.error) this.showError('cal-error', run.error);
    const residuals = new Map();
    const record = run.result ?? this.result;
    for (const c of record?.cameras ?? []) residuals.set(c.name, c.rms_residual_m);
    const cams = Array.isArray(run.cameras) && run.cameras.length ? run.cameras : record?.cameras ?? [];
    $('cal-cameras').replaceChildren(...cams.map((c) => {
      const cov = typeof c.coverage === 'number' ? Math.max(0, Math.min(1, c.coverage)) : 0;
      return el('tr', { dataset: { camera: c.name } },
        el('td', { textContent: c.name }),
        el('td', { className: 'num', textContent: typeof c.observations === 'number' ? c.observations.toLocaleString() : '—' }),
        el('td', {}, el('div', { className: `bar${cov >= 0.6 ? ' bar-ok' : ''}`, title: `${(cov * 100).toFixed(0)} % of the shared volume` },
          el('i', { style: `width:${(cov * 100).toFixed(1)}%` }), el('span', { textContent: `${(cov * 100).toFixed(0)} %` }))),
        el('td', { className: 'num', textContent: mm(residuals.get(c.name)) }));
    }));
  }

  async start() {
    this.showError('cal-error', null);
    $('cal-result').hidden = true;
    this.result = null;
    const body = {};
    if ($('cal-marker').value) body.marker = $('cal-marker').value;
    if ($('cal-reference').value) body.reference = $('cal-reference').value;
    try {
      this.run = await api('POST', 'api/calibrations/wand/start', body);
      this.renderRun(this.run);
    } catch (err) {
      this.showError('cal-error', err.message);
    }
    this.poll();
  }

  async stop() {
    $('cal-stop').disabled = true;
    $('cal-stop').textContent = 'Solving…';
    try {
      const record = await api('POST', 'api/calibrations/wand/stop');
      this.result = record;
      const worst = Math.max(...(record.cameras ?? []).map((c) => c.rms_residual_m ?? 0));
      $('cal-result-text').textContent = `Calibration #${record.id} solved: ${record.cameras?.length ?? 0} cameras, worst RMS residual ${mm(worst)} mm. It is stored; apply it to use it.`;
      $('cal-result').hidden = false;
      $('cal-result').dataset.id = String(record.id);
      this.showError('cal-error', null);
      this.loadHistory();
    } catch (err) {
      this.showError('cal-error', err.message);
    } finally {
      $('cal-stop').textContent = 'Stop and solve';
      this.poll();
    }
  }

  async cancel() {
    try {
      await api('POST', 'api/calibrations/wand/cancel');
    } catch (err) {
      this.showError('cal-error', err.message);
    }
    this.poll();
  }

  async applyRecord(id) {
    try {
      await api('POST', `api/calibrations/${encodeURIComponent(id)}/apply`);
      toast(`Calibration #${id} is now in use.`, 'ok');
      if (this.result?.id === id) $('cal-result').hidden = true;
    } catch (err) {
      toast(err.message, 'error');
    }
    this.loadHistory();
  }

  async loadHistory() {
    let list;
    try {
      list = await api('GET', 'api/calibrations');
    } catch (err) {
      if (err.status !== 404) toast(err.message, 'error');
      return;
    }
    if (!Array.isArray(list)) return;
    $('hist-empty').hidden = list.length > 0;
    $('hist-body').replaceChildren(...list.map((r) => el('tr', { dataset: { id: String(r.id), active: String(Boolean(r.active)) } },
      el('td', { textContent: `#${r.id}` }),
      el('td', { textContent: r.kind ?? '—' }),
      el('td', { textContent: fmtTime(r.created_at) }),
      el('td', { textContent: (r.cameras ?? []).map((c) => `${c.name} ${mm(c.rms_residual_m)}`).join(', ') || '—' }),
      el('td', { textContent: mm(r.robot_rms_m) }),
      el('td', {},
        r.active
          ? el('span', { className: 'status status-recording', textContent: 'active' })
          : el('button', { type: 'button', className: 'btn btn-small', textContent: 'Apply', onclick: () => this.applyRecord(r.id) }),
        ' ',
        el('button', { type: 'button', className: 'btn btn-small', textContent: 'Refine (ICP)', title: 'Refine these poses by ICP between the cameras\' clouds', onclick: () => this.refine(r.id) })))));
  }

  async fitFloor() {
    this.showError('floor-error', null);
    $('floor-fit').disabled = true;
    try {
      const answer = await api('POST', 'api/calibrations/floor', {});
      const f = answer.fit ?? {};
      $('floor-result').textContent = `Floor found in ${f.cameras?.length ?? 0} cameras' clouds: ${f.inliers} of ${f.points} points, RMS ${mm(f.rms_residual_m)} mm; corrected ${fmt(f.tilt_corrected_deg, 2)}° of tilt and ${mm(f.height_corrected_m)} mm of height. Calibration #${answer.calibration?.id} is now in use.`;
      this.loadHistory();
    } catch (err) {
      this.showError('floor-error', err.message);
    } finally {
      $('floor-fit').disabled = false;
    }
  }

  async refine(id) {
    $('refine-result').textContent = `Refining calibration #${id}…`;
    try {
      const answer = await api('POST', `api/calibrations/${encodeURIComponent(id)}/refine`, {});
      const lines = (answer.cameras ?? []).map((c) => (c.accepted
        ? `${c.name}: corrected ${fmt(c.rotation_deg, 3)}°, ${mm(c.translation_m)} mm (RMS ${mm(c.rmse_before_m)} → ${mm(c.rmse_m)} mm)`
        : `${c.name}: kept (${c.refused ?? 'refused'})`));
      const verdict = answer.calibration
        ? `Stored as calibration #${answer.calibration.id}; apply it from the history to use it.`
        : 'Every camera kept its pose: nothing to store.';
      $('refine-result').textContent = `ICP against ${answer.reference}: ${lines.join('; ')}. ${verdict}`;
      this.loadHistory();
    } catch (err) {
      $('refine-result').textContent = '';
      toast(err.message, 'error');
    }
  }

  async loadPoints() {
    try {
      const answer = await api('GET', 'api/calibrations/robot/points');
      this.renderPoints(answer?.points ?? []);
    } catch (err) {
      if (err.status !== 404) this.showError('rob-error', err.message);
    }
  }

  renderPoints(points) {
    if (points.length !== this.points.length) this.residuals = null;
    this.points = points;
    const residuals = this.residuals?.length === points.length ? this.residuals : null;
    const worst = residuals ? Math.max(...residuals) : null;
    $('rob-points').replaceChildren(...points.map((p, i) => el('tr', {},
      el('td', { textContent: String(i + 1) }),
      el('td', { className: 'mono', textContent: (p.booth_m ?? []).map((v) => fmt(v, 3)).join(', ') }),
      el('td', { className: 'mono', textContent: (p.robot_m ?? []).map((v) => fmt(v, 3)).join(', ') }),
      el('td', {
        className: residuals && residuals[i] === worst ? 'mono residual worst' : 'mono residual',
        textContent: residuals ? mm(residuals[i]) : '—',
      }))));
    $('rob-solve').disabled = points.length < 3;
    if (!residuals) $('rob-force').hidden = true;
  }

  async addPoint() {
    this.showError('rob-error', null);
    const robot = ['rob-x', 'rob-y', 'rob-z'].map((id) => Number($(id).value) / 1000);
    if (robot.some((v) => !Number.isFinite(v)) || ['rob-x', 'rob-y', 'rob-z'].some((id) => $(id).value === '')) {
      this.showError('rob-error', 'Type the robot coordinates x, y and z in mm.');
      return;
    }
    const body = { robot_m: robot };
    if ($('cal-marker').value) body.marker = $('cal-marker').value;
    try {
      const answer = await api('POST', 'api/calibrations/robot/points', body);
      this.renderPoints(answer?.points ?? []);
    } catch (err) {
      this.showError('rob-error', err.message);
    }
  }

  async clearPoints() {
    if (!window.confirm('Clear every robot point?')) return;
    try {
      await api('DELETE', 'api/calibrations/robot/points');
    } catch (err) {
      this.showError('rob-error', err.message);
    }
    this.loadPoints();
  }

  /** Solves the robot frame; a fit the server refuses (422, RMS over its limit) shows each point's residual and offers to apply it anyway. */
  async solveRobot(force) {
    this.showError('rob-error', null);
    $('rob-force').hidden = true;
    try {
      const record = await api('POST', 'api/calibrations/robot/solve', force ? { force: true } : undefined);
      this.residuals = Array.isArray(record.residuals_m) ? record.residuals_m : null;
      this.renderPoints(this.points);
      $('rob-result').textContent = `Robot frame solved and applied${force ? ' (forced)' : ''} (calibration #${record.id}): RMS ${mm(record.robot_rms_m)} mm.`;
      this.loadHistory();
    } catch (err) {
      const residuals = err.body?.residuals_m;
      if (err.status === 422 && Array.isArray(residuals)) {
        this.residuals = residuals;
        this.renderPoints(this.points);
        $('rob-result').textContent = '';
        $('rob-force').hidden = false;
      }
      this.showError('rob-error', err.message);
    }
  }

  async loadTools() {
    let tools;
    try {
      tools = await api('GET', 'api/tools');
    } catch (err) {
      if (err.status === 404) $('tool-status').textContent = 'This aggregator has no tools API yet.';
      return;
    }
    if (!Array.isArray(tools)) return;
    $('tool-list').replaceChildren(...tools.map((t) => {
      const running = (kind) => this.running?.name === t.name && this.running?.kind === kind;
      const pivot = el('button', { type: 'button', className: 'btn btn-small', textContent: running('pivot') ? 'Stop pivot' : 'Pivot…' });
      pivot.addEventListener('click', () => this.toolRun(t.name, 'pivot'));
      const aim = el('button', { type: 'button', className: 'btn btn-small', dataset: { aim: t.name }, textContent: running('aim') ? 'Stop aim' : 'Aim…' });
      aim.addEventListener('click', () => this.toolRun(t.name, 'aim'));
      const del = el('button', { type: 'button', className: 'btn btn-small btn-danger', textContent: 'Delete' });
      del.addEventListener('click', () => this.deleteTool(t.name));
      const axis = el('button', { type: 'button', className: 'btn btn-small', textContent: 'Spray axis…' });
      axis.addEventListener('click', () => this.editSprayAxis(t));
      const spray = (t.spray_axis_tool ?? [0, 0, 1]).map((v) => v.toFixed(3)).join(', ');
      return el('tr', { dataset: { tool: t.name } },
        el('td', { textContent: t.name }),
        el('td', { textContent: (t.markers ?? []).map((m) => m.marker).join(', ') }),
        el('td', { className: 'mono', textContent: xyzMm(t.tcp_tool_m) }),
        el('td', { className: 'mono', dataset: { spray: spray }, textContent: spray }),
        el('td', { textContent: mm(t.pivot_rms_m) }),
        el('td', {}, el('div', { className: 'actions' }, pivot, aim, axis, del)));
    }));
  }

  async defineTool() {
    this.showError('tool-error', null);
    const name = $('tool-name').value.trim();
    const markers = $('tool-markers').value.split(/[\s,]+/).filter(Boolean);
    if (!name || markers.length < 3) {
      this.showError('tool-error', 'Give the tool a name and three or more markers.');
      return;
    }
    try {
      await api('POST', `api/tools/${encodeURIComponent(name)}/define`, { markers });
      toast(`Tool “${name}” defined from the markers' current positions.`, 'ok');
    } catch (err) {
      this.showError('tool-error', err.message);
    }
    this.loadTools();
  }

  // A pivot run (the TCP: keep the tip still and turn the gun) or an aim run (the spray axis:
  // keep the gun aimed at one point and move it), started and stopped by the same button.
  async toolRun(name, kind) {
    this.showError('tool-error', null);
    const path = `api/tools/${encodeURIComponent(name)}/${kind}`;
    try {
      if (this.running?.name === name && this.running?.kind === kind) {
        const answer = await api('POST', `${path}/stop`);
        this.running = null;
        $('tool-status').textContent = kind === 'pivot'
          ? `Pivot of “${name}”: TCP ${xyzMm(answer.tool?.tcp_tool_m)} mm in the tool frame, RMS ${mm(answer.rms_m)} mm over ${answer.poses} poses.`
          : `Aim of “${name}”: spray axis ${(answer.spray_axis_tool ?? []).map((v) => v.toFixed(3)).join(', ')} in the tool frame, aimed at ${xyzMm(answer.target_booth_m)} mm from ${mm(answer.stand_off_m?.[0])}–${mm(answer.stand_off_m?.[1])} mm, RMS ${mm(answer.rms_m)} mm over ${answer.poses} poses.`;
      } else {
        await api('POST', `${path}/start`);
        this.running = { name, kind };
        $('tool-status').textContent = kind === 'pivot'
          ? `Pivoting “${name}”: keep its tip still and turn it, then press Stop pivot.`
          : `Aiming “${name}”: keep its spray axis on one point (a dot on the panel) from different sides and distances, then press Stop aim.`;
      }
    } catch (err) {
      this.running = null;
      this.showError('tool-error', err.message);
    }
    this.loadTools();
  }

  // The TCP frame's z (the spray axis) in the tool frame: entered as x, y, z, "tcp" for the
  // direction from the markers' centroid (the tool frame's origin) to the TCP, or "A>B" for the
  // direction from marker A to marker B (the gun's marker geometry).
  async editSprayAxis(t) {
    this.showError('tool-error', null);
    const now = (t.spray_axis_tool ?? [0, 0, 1]).map((v) => v.toFixed(3)).join(', ');
    const text = window.prompt(`Spray axis of “${t.name}” in its tool frame (x, y, z), "tcp" for the direction from the markers to the TCP, or "A>B" from marker A to marker B:`, now);
    if (text === null) return;
    const pair = text.match(/^\s*([\w.-]+)\s*>\s*([\w.-]+)\s*$/);
    const axis = {};
    if (pair) {
      axis.spray_axis_markers = [pair[1], pair[2]];
    } else {
      const spray = text.trim() === 'tcp' ? t.tcp_tool_m : text.split(/[\s,]+/).filter(Boolean).map(Number);
      if (!Array.isArray(spray) || spray.length !== 3 || spray.some((v) => !Number.isFinite(v))) {
        this.showError('tool-error', 'The spray axis is three numbers x, y, z, "tcp", or two marker names "A>B".');
        return;
      }
      axis.spray_axis_tool = spray;
    }
    try {
      await api('PUT', `api/tools/${encodeURIComponent(t.name)}`, {
        markers: t.markers, tcp_tool_m: t.tcp_tool_m, ...axis,
      });
      toast(`Spray axis of “${t.name}” set.`, 'ok');
    } catch (err) {
      this.showError('tool-error', err.message);
    }
    this.loadTools();
  }

  async deleteTool(name) {
    if (!window.confirm(`Delete tool “${name}”?`)) return;
    try {
      await api('DELETE', `api/tools/${encodeURIComponent(name)}`);
    } catch (err) {
      this.showError('tool-error', err.message);
    }
    this.loadTools();
  }
}
