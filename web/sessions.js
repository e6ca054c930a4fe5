// Record controls (start/stop with name, operator, part, notes; the R shortcut) and the sessions list.

import { api } from './api.js';
import { $, el, fmtDuration, fmtTime, isTyping } from './util.js';
import { toast } from './toast.js';

const STICKY_KEY = 'boothcap.record.sticky';

/** Suggests the next take's name: "door pass 3" after "door pass 2"; otherwise the same name. */
export function nextName(name) {
  const m = /^(.*?)(\d+)(\D*)$/.exec(name);
  if (!m) return name;
  const n = String(Number(m[2]) + 1).padStart(m[2].length, '0');
  return `${m[1]}${n}${m[3]}`;
}

export class Recorder {
  /** onChange(session|null) runs whenever the recording state changes; onConflict after a 409 on start. */
  constructor({ onChange, onConflict }) {
    this.onChange = onChange;
    this.onConflict = onConflict;
    this.session = null; // the recording session, or null
    this.base = { samples: 0, elapsedS: 0, at: 0 }; // figures at the last session update
    this.liveSamples = 0; // live samples received since that update
    this.shownSamples = 0;
    this.changedAt = 0; // when a start/stop last answered; older session lists are ignored
    this.busy = false;
    this.form = $('record-form');
    this.name = $('rec-name');
    this.operator = $('rec-operator');
    this.part = $('rec-part');
    this.notes = $('rec-notes');
    this.button = $('rec-button');
    this.buttonLabel = $('rec-button-label');
    this.error = $('rec-error');
    this.pill = $('rec-pill');
    this.pillLabel = $('rec-label');
    this.pillElapsed = $('rec-elapsed');
    this.pillSamples = $('rec-samples');
    this.restoreSticky();
    this.form.addEventListener('submit', (ev) => {
      ev.preventDefault();
      this.toggle();
    });
    this.name.addEventListener('input', () => {
      this.name.classList.remove('invalid');
      this.error.hidden = true;
    });
    document.addEventListener('keydown', (ev) => {
      if (ev.key !== 'r' && ev.key !== 'R') return;
      if (ev.ctrlKey || ev.metaKey || ev.altKey || ev.repeat || isTyping(ev.target)) return;
      if (!document.getElementById('login').hidden) return;
      // The shortcut belongs to the live page, where the record controls are.
      if (document.body.dataset.route && document.body.dataset.route !== 'live') return;
      ev.preventDefault();
      this.toggle();
    });
    setInterval(() => this.tick(), 250);
    this.render();
  }

  restoreSticky() {
    try {
      const saved = JSON.parse(localStorage.getItem(STICKY_KEY) || '{}');
      if (typeof saved.operator === 'string') this.operator.value = saved.operator;
      if (typeof saved.part === 'string') this.part.value = saved.part;
      if (typeof saved.nextName === 'string') this.name.value = saved.nextName;
    } catch {
      /* storage may be unavailable; the fields just start empty */
    }
  }

  saveSticky(next) {
    try {
      localStorage.setItem(STICKY_KEY, JSON.stringify({ operator: this.operator.value, part: this.part.value, nextName: next }));
    } catch {
      /* ignore */
    }
  }

  /** Adopts the server's view of the current recording (from the live socket or a list refresh). */
  setSession(session) {
    const recording = session && session.status === 'recording' ? session : null;
    if (recording) {
      const fresh = !this.session || this.session.id !== recording.id;
      const elapsed = typeof recording.duration_s === 'number'
        ? recording.duration_s
        : (Date.now() - Date.parse(recording.started_at)) / 1000;
      if (fresh) this.shownSamples = 0;
      if (fresh || typeof recording.duration_s === 'number') {
        this.base.elapsedS = Number.isFinite(elapsed) ? Math.max(0, elapsed) : 0;
        this.base.at = performance.now();
      }
      // The server's count may lag the live stream (batched writes); the shown count never goes back.
      this.base.samples = typeof recording.samples === 'number' ? recording.samples : 0;
      this.liveSamples = 0;
    }
    const changed = (this.session?.id ?? null) !== (recording?.id ?? null);
    this.session = recording;
    if (changed) this.error.hidden = true;
    this.render();
    if (changed) this.onChange?.(recording);
  }

  /** Counts a fused sample from the live socket, so the sample count moves between server updates. */
  countSample() {
    if (this.session) this.liveSamples += 1;
  }

  async toggle() {
    if (this.busy) return;
    if (this.session) await this.stop();
    else await this.start();
  }

  async start() {
    const name = this.name.value.trim();
    if (!name) {
      this.name.classList.add('invalid');
      this.showError('Give the recording a name first.');
      this.name.focus();
      return;
    }
    this.name.classList.remove('invalid');
    const body = { name };
    for (const [key, input] of [['operator', this.operator], ['part', this.part], ['notes', this.notes]]) {
      const v = input.value.trim();
      if (v) body[key] = v;
    }
    this.busy = true;
    this.error.hidden = true;
    this.render();
    try {
      const session = await api('POST', 'api/sessions', body);
      this.changedAt = performance.now();
      this.setSession(session && session.status ? session : { ...session, status: 'recording' });
      this.saveSticky(nextName(name));
    } catch (err) {
      // 409 carries the server's reason (another session records); show it by the button and as a toast.
      this.showError(err.message);
      toast(err.message, 'error');
      if (err.status === 409) this.onConflict?.();
    } finally {
      this.busy = false;
      this.render();
    }
  }

  async stop() {
    const session = this.session;
    if (!session) return;
    this.busy = true;
    this.render();
    try {
      const stopped = await api('POST', `api/sessions/${encodeURIComponent(session.id)}/stop`);
      this.changedAt = performance.now();
      this.setSession(stopped && stopped.status ? stopped : null);
      if (this.name.value.trim() === (session.name ?? '').trim()) this.name.value = nextName(this.name.value.trim());
      this.saveSticky(this.name.value.trim());
      const samples = stopped && typeof stopped.samples === 'number' ? `, ${stopped.samples} samples` : '';
      toast(`Stopped “${session.name}”${samples}.`, 'ok');
    } catch (err) {
      this.showError(err.message);
      toast(err.message, 'error');
    } finally {
      this.busy = false;
      this.render();
    }
  }

  showError(message) {
    this.error.textContent = message;
    this.error.hidden = false;
  }

  elapsed() {
    return this.base.elapsedS + (performance.now() - this.base.at) / 1000;
  }

  tick() {
    if (this.session) this.renderPill();
  }

  render() {
    const rec = Boolean(this.session);
    this.button.classList.toggle('is-stop', rec);
    this.button.disabled = this.busy;
    this.button.dataset.state = rec ? 'recording' : 'idle';
    this.buttonLabel.textContent = this.busy ? (rec ? 'Stopping…' : 'Starting…') : rec ? 'Stop recording' : 'Start recording';
    for (const input of [this.name, this.operator, this.part, this.notes]) input.disabled = rec;
    this.renderPill();
  }

  renderPill() {
    const rec = this.session;
    this.pill.className = `pill ${rec ? 'pill-rec' : 'pill-idle'}`;
    this.pill.dataset.state = rec ? 'recording' : 'idle';
    this.pillLabel.textContent = rec ? `REC ${rec.name}` : 'Not recording';
    this.pillElapsed.hidden = !rec;
    this.pillSamples.hidden = !rec;
    if (rec) {
      this.pillElapsed.textContent = fmtDuration(this.elapsed());
      const n = Math.max(this.shownSamples, this.base.samples + this.liveSamples);
      this.shownSamples = n;
      this.pillSamples.textContent = `${n.toLocaleString()} samples`;
    }
  }
}

export class SessionsList {
  /** onList(sessions, requestedAt) receives every fresh list (the recorder adopts the recording one). */
  constructor({ onList }) {
    this.onList = onList;
    this.body = $('sessions-body');
    this.empty = $('sessions-empty');
    this.loading = null;
    this.again = false;
    this.timer = null;
    this.list = []; // the last list, newest first
    this.filter = { text: $('flt-text'), operator: $('flt-operator'), part: $('flt-part'), from: $('flt-from'), to: $('flt-to') };
    $('sessions-refresh').addEventListener('click', () => this.refresh());
    $('sessions-filter').addEventListener('submit', (ev) => ev.preventDefault());
    for (const input of Object.values(this.filter)) input.addEventListener('input', () => this.render(this.list));
  }

  /** The sessions that pass the search box and the operator, part and date filters. */
  filtered(list) {
    const text = this.filter.text.value.trim().toLowerCase();
    const operator = this.filter.operator.value;
    const part = this.filter.part.value;
    const from = this.filter.from.value ? new Date(`${this.filter.from.value}T00:00:00`).getTime() : -Infinity;
    const to = this.filter.to.value ? new Date(`${this.filter.to.value}T23:59:59.999`).getTime() : Infinity;
    return list.filter((s) => {
      if (operator && s.operator !== operator) return false;
      if (part && s.part !== part) return false;
      const t = Date.parse(s.started_at);
      if (Number.isFinite(t) && (t < from || t > to)) return false;
      if (!text) return true;
      return [s.name, s.operator, s.part, s.notes, String(s.id)].some((v) => typeof v === 'string' && v.toLowerCase().includes(text));
    });
  }

  /** Fills a filter's choices with the values in the list, keeping the current choice. */
  fillChoices(select, values) {
    const current = select.value;
    const unique = [...new Set(values.filter(Boolean))].sort((a, b) => a.localeCompare(b));
    select.replaceChildren(el('option', { value: '', textContent: 'all' }), ...unique.map((v) => el('option', { value: v, textContent: v })));
    select.value = unique.includes(current) ? current : '';
  }

  /** Refreshes soon, coalescing bursts of session events into one request. */
  refreshSoon(delayMs = 150) {
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.refresh(), delayMs);
  }

  async refresh() {
    if (this.loading) {
      this.again = true;
      return this.loading;
    }
    this.loading = (async () => {
      const requestedAt = performance.now();
      try {
        const list = await api('GET', 'api/sessions');
        if (!Array.isArray(list)) throw new Error('GET api/sessions did not answer a list');
        list.sort((a, b) => (Date.parse(b.started_at) || 0) - (Date.parse(a.started_at) || 0) || (b.id > a.id ? 1 : -1));
        this.render(list);
        this.onList?.(list, requestedAt);
      } catch (err) {
        if (err.status !== 0) toast(err.message, 'error');
      } finally {
        this.loading = null;
        if (this.again) {
          this.again = false;
          this.refresh();
        }
      }
    })();
    return this.loading;
  }

  render(list) {
    this.list = list;
    this.fillChoices(this.filter.operator, list.map((s) => s.operator));
    this.fillChoices(this.filter.part, list.map((s) => s.part));
    const shown = this.filtered(list);
    this.empty.hidden = shown.length > 0;
    this.empty.textContent = list.length ? 'No session matches the filters.' : 'No sessions yet. Start a recording on the Live page.';
    $('sessions-count').textContent = list.length ? (shown.length === list.length ? `${list.length}` : `${shown.length} of ${list.length}`) : '';
    const rows = shown.map((s) => this.row(s));
    this.body.replaceChildren(...rows);
  }

  row(s) {
    const id = encodeURIComponent(s.id);
    const meta = [s.operator, s.part].filter(Boolean).join(' · ');
    const status = String(s.status ?? 'unknown');
    const duration = typeof s.duration_s === 'number'
      ? s.duration_s
      : s.stopped_at ? (Date.parse(s.stopped_at) - Date.parse(s.started_at)) / 1000 : null;
    const actions = el('div', { className: 'actions' },
      el('a', { className: 'btn btn-small', href: `api/sessions/${id}/path.csv`, download: `session-${s.id}.csv`, textContent: 'CSV' }));
    if (status !== 'recording') {
      actions.append(el('button', {
        type: 'button',
        className: 'btn btn-small btn-danger',
        textContent: 'Delete',
        'aria-label': `Delete session ${s.name}`,
        onclick: () => this.remove(s),
      }));
    }
    return el('tr', { dataset: { id: String(s.id), status } },
      el('td', {},
        el('a', { className: 'sess-name', href: `#/sessions/${id}`, textContent: s.name ?? `#${s.id}` }),
        meta ? el('div', { className: 'sess-meta', textContent: meta }) : null,
        s.notes ? el('div', { className: 'sess-meta', textContent: s.notes, title: s.notes }) : null),
      el('td', {}, el('span', { className: `status status-${status}`, textContent: status })),
      el('td', { 'data-label': 'Started', textContent: fmtTime(s.started_at), title: s.started_at ?? '' }),
      el('td', { 'data-label': 'Duration', textContent: status === 'recording' ? 'recording' : fmtDuration(duration), title: s.stopped_at ? `stopped ${s.stopped_at}` : '' }),
      el('td', { className: 'num', 'data-label': 'Samples', textContent: typeof s.samples === 'number' ? s.samples.toLocaleString() : '—' }),
      el('td', { className: 'cell-actions' }, actions));
  }

  /** Deletes a session after the user confirms; true when it was deleted. */
  async remove(s) {
    if (!window.confirm(`Delete session “${s.name}” and its data? This cannot be undone.`)) return false;
    let ok = false;
    try {
      await api('DELETE', `api/sessions/${encodeURIComponent(s.id)}`);
      toast(`Deleted “${s.name}”.`, 'ok');
      ok = true;
    } catch (err) {
      toast(err.message, 'error');
    }
    this.refresh();
    return ok;
  }
}
