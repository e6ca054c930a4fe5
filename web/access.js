// The access page (admins): named tokens with their roles and last use, created (the secret shown once) and revoked here; and the audit log. The top bar shows who is signed in.

import { api, onLogin } from './api.js';
import { toast } from './toast.js';
import { $, el, fmtTime } from './util.js';

const nsToIso = (ns) => (typeof ns === 'number' ? new Date(ns / 1e6).toISOString() : null);

/** Shows the caller's token name and role in the top bar, and the Access link to admins. */
export async function showWho() {
  let who = null;
  try {
    who = await api('GET', 'api/whoami');
  } catch {
    return null;
  }
  const box = $('who');
  box.hidden = !who.tokens_required;
  $('who-name').textContent = `${who.name} · ${who.role}`;
  $('nav-access').hidden = who.role !== 'admin';
  return who;
}

export class AccessPage {
  constructor() {
    $('tok-role').addEventListener('change', () => {
      $('tok-nodes-field').hidden = $('tok-role').value !== 'node';
    });
    $('tok-form').addEventListener('submit', (e) => {
      e.preventDefault();
      this.create();
    });
    $('audit-more').addEventListener('click', () => this.loadAudit(true));
    $('who-logout').addEventListener('click', async () => {
      await api('POST', 'api/logout').catch(() => null);
      window.location.reload();
    });
    onLogin(() => showWho());
    this.oldestAudit = null;
  }

  async show() {
    const who = await showWho();
    $('tok-open-note').hidden = !who || who.tokens_required;
    await Promise.all([this.loadTokens(), this.loadAudit(false)]);
  }

  async loadTokens() {
    const body = $('tok-rows');
    let tokens;
    try {
      tokens = await api('GET', 'api/tokens');
    } catch (err) {
      body.replaceChildren(el('tr', {}, el('td', { colSpan: 6, className: 'muted', textContent: err.message })));
      return;
    }
    body.replaceChildren(...tokens.map((t) => el('tr', { className: t.revoked_ns ? 'muted' : '' },
      el('td', { className: 'mono', textContent: t.name }),
      el('td', { textContent: t.role }),
      el('td', { className: 'mono', textContent: (t.nodes || []).join(', ') || '—' }),
      el('td', { textContent: fmtTime(nsToIso(t.created_ns)) }),
      el('td', { textContent: t.last_used_ns ? fmtTime(nsToIso(t.last_used_ns)) : 'never' }),
      el('td', {}, t.revoked_ns
        ? `revoked ${fmtTime(nsToIso(t.revoked_ns))}`
        : el('button', {
          type: 'button',
          className: 'btn btn-small btn-danger',
          textContent: 'Revoke',
          'aria-label': `revoke ${t.name}`,
          onclick: () => this.revoke(t.name),
        })),
    )));
    if (!tokens.length) body.replaceChildren(el('tr', {}, el('td', { colSpan: 6, className: 'muted', textContent: 'No named tokens yet.' })));
  }

  async create() {
    const error = $('tok-error');
    error.hidden = true;
    const role = $('tok-role').value;
    const nodes = role === 'node'
      ? $('tok-nodes').value.split(',').map((s) => s.trim()).filter(Boolean)
      : [];
    try {
      const t = await api('POST', 'api/tokens', { name: $('tok-name').value.trim(), role, nodes });
      $('tok-secret').textContent = t.secret;
      $('tok-secret-box').hidden = false;
      $('tok-name').value = '';
      $('tok-open-note').hidden = true;
      await this.loadTokens();
    } catch (err) {
      error.textContent = err.message;
      error.hidden = false;
    }
  }

  async revoke(name) {
    try {
      await api('DELETE', `api/tokens/${encodeURIComponent(name)}`);
      toast(`Token ${name} revoked`);
      await Promise.all([this.loadTokens(), this.loadAudit(false)]);
    } catch (err) {
      toast(err.message, 'error');
    }
  }

  async loadAudit(more) {
    const body = $('audit-rows');
    const before = more && this.oldestAudit ? `&before=${this.oldestAudit}` : '';
    let rows;
    try {
      rows = await api('GET', `api/audit?limit=100${before}`);
    } catch (err) {
      body.replaceChildren(el('tr', {}, el('td', { colSpan: 5, className: 'muted', textContent: err.message })));
      return;
    }
    const trs = rows.map((r) => el('tr', { className: r.status >= 400 ? 'audit-refused' : '' },
      el('td', { textContent: fmtTime(nsToIso(r.t_ns)) }),
      el('td', { className: 'mono', textContent: `${r.actor} (${r.role})` }),
      el('td', { className: 'mono', textContent: r.action }),
      el('td', { className: 'mono', textContent: String(r.status) }),
      el('td', { className: 'mono', textContent: r.peer }),
    ));
    if (more) body.append(...trs);
    else body.replaceChildren(...trs);
    if (rows.length) this.oldestAudit = rows[rows.length - 1].id;
    $('audit-more').hidden = rows.length < 100;
  }
}
