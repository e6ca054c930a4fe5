// Dashboard entry point: wires the live socket and REST API to the camera cards, 3D view, plots, recorder and sessions.

import { api, onLogin } from './api.js';
import { CameraCards } from './cameras.js';
import { LiveSocket, liveUrl, PROTOCOL_MAJOR } from './live.js';
import { TimePlots } from './plots.js';
import { Recorder, SessionsList } from './sessions.js';
import { toast } from './toast.js';
import { $ } from './util.js';
import { View3D } from './view3d.js';

const NODES_STALE_MS = 3500;
const CLOUD_MAX_AGE_MS = 15000;
const SAMPLE_STALE_MS = 1500;

// Trail and plot colours by fusion quality (the legend in index.html uses the same).
const Q_GOOD = [0.24, 0.86, 0.52];
const Q_FAIR = [0.96, 0.77, 0.26];
const Q_POOR = [1.0, 0.36, 0.36];
const Q_PRED = [0.71, 0.48, 1.0];

/** Colour of a fused sample: predicted (through occlusion), or by the number of views and the residual. */
export function qualityColour(sample) {
  if (sample.predicted) return Q_PRED;
  const views = Array.isArray(sample.views) ? sample.views.length : 0;
  const r = typeof sample.residual_m === 'number' && Number.isFinite(sample.residual_m) ? sample.residual_m : 0;
  if (views >= 2 && r <= 0.005) return Q_GOOD;
  if (views >= 1 && r <= 0.015) return Q_FAIR;
  return Q_POOR;
}

const state = {
  connected: false,
  everConnected: false,
  retryAt: 0,
  nodes: [],
  nodesAt: 0,
  t0Ns: null, // first sample's t_ns (as a float); plots use seconds relative to it
  lastT: -Infinity,
  lastSample: null,
  lastSampleAt: 0,
  probing: false,
};

const cards = new CameraCards($('camera-cards'), $('cameras-empty'), $('cameras-count'));
const view = new View3D($('view-canvas'), $('view-labels'), (message) => {
  const box = $('view-error');
  box.textContent = message;
  box.hidden = false;
});
const plots = new TimePlots({ x: $('plot-x'), y: $('plot-y'), z: $('plot-z'), speed: $('plot-speed') });
const recorder = new Recorder({
  onChange: () => sessions.refreshSoon(),
  // Another client started recording: the list shows which session, and the button offers Stop.
  onConflict: () => sessions.refreshSoon(300),
});
const sessions = new SessionsList({
  onList: (list, requestedAt) => {
    // A list asked for before the last start/stop answered may be out of date; the newer state wins.
    if (recorder.busy || requestedAt < recorder.changedAt) return;
    recorder.setSession(list.find((s) => s.status === 'recording') ?? null);
  },
});

const live = new LiveSocket({
  url: liveUrl(),
  onStatus: setConnection,
  onText: onLiveText,
  onBinary: (msg) => {
    if (msg.kind === 'preview') cards.preview(msg.node, msg.jpeg);
    else if (msg.kind === 'cloud') view.setCloud(msg.node, msg.count, msg.points);
  },
});

function onLiveText(msg) {
  switch (msg && msg.type) {
    case 'hello':
      if (typeof msg.protocol === 'string' && msg.protocol.split('.')[0] !== PROTOCOL_MAJOR) {
        toast(`The aggregator speaks live protocol ${msg.protocol}; this page expects ${PROTOCOL_MAJOR}.x. Reload the page.`, 'warn');
      }
      break;
    case 'nodes':
      if (Array.isArray(msg.nodes)) setNodes(msg.nodes);
      break;
    case 'sample':
      onSample(msg);
      break;
    case 'session':
      recorder.setSession(msg.session ?? null);
      sessions.refreshSoon();
      break;
    case 'error':
      if (typeof msg.error === 'string') toast(msg.error, 'error');
      break;
    default:
      break; // Unknown message types are for newer dashboards; ignore them.
  }
}

function setNodes(nodes) {
  state.nodes = nodes;
  state.nodesAt = performance.now();
  cards.setStale(false);
  cards.update(nodes);
  view.setNodes(nodes);
}

function onSample(s) {
  const { x_m: x, y_m: y, z_m: z } = s;
  if (![x, y, z].every((v) => typeof v === 'number' && Number.isFinite(v))) return;
  const tNs = typeof s.t_ns === 'number' ? s.t_ns : Number(s.t_ns);
  if (!Number.isFinite(tNs)) return;
  if (state.t0Ns === null) state.t0Ns = tNs;
  let t = (tNs - state.t0Ns) / 1e9;
  if (t < state.lastT - 2) {
    // The aggregator's clock went back (a restart): start the window afresh.
    state.t0Ns = tNs;
    state.lastT = -Infinity;
    t = 0;
    view.clearTrails();
    plots.clear();
  }
  if (t > state.lastT) state.lastT = t;
  const target = typeof s.target === 'string' ? s.target : 'marker';
  const speed = typeof s.speed_mps === 'number' ? s.speed_mps : null;
  view.addSample(target, t, [x, y, z], qualityColour(s));
  plots.push(target, { t, x, y, z, speed, predicted: Boolean(s.predicted) });
  recorder.countSample();
  state.lastSample = s;
  state.lastSampleAt = performance.now();
}

function setConnection(st) {
  const pill = $('conn-pill');
  const banner = $('offline-banner');
  if (st.state === 'open') {
    state.connected = true;
    state.everConnected = true;
    pill.textContent = 'Live';
    pill.className = 'pill pill-ok';
    pill.dataset.state = 'open';
    banner.hidden = true;
    // Catch up on what happened while the socket was down.
    refreshNodes();
    sessions.refresh();
    return;
  }
  state.connected = false;
  if (st.state === 'connecting') {
    if (!state.everConnected && st.attempt === 0) {
      pill.textContent = 'Connecting…';
      pill.className = 'pill pill-warn';
      pill.dataset.state = 'connecting';
    }
    return;
  }
  // Waiting to retry: the aggregator is unreachable (or refused us).
  state.retryAt = st.retryAt;
  pill.textContent = 'Offline';
  pill.className = 'pill pill-bad';
  pill.dataset.state = 'offline';
  banner.hidden = false;
  updateBanner();
  cards.setStale(true);
  // A refused upgrade looks like any failure; one REST call tells whether we need to sign in.
  if (st.attempt % 3 === 1) probe();
}

function updateBanner() {
  if (state.connected) return;
  const s = Math.max(0, Math.ceil((state.retryAt - performance.now()) / 1000));
  $('offline-text').textContent = !$('login').hidden
    ? 'Sign in to connect to the aggregator.'
    : s > 0
    ? `Aggregator unreachable — reconnecting in ${s} s.`
    : 'Aggregator unreachable — reconnecting…';
}

async function probe() {
  if (state.probing) return;
  state.probing = true;
  try {
    await refreshNodes();
  } finally {
    state.probing = false;
  }
}

async function refreshNodes() {
  try {
    const nodes = await api('GET', 'api/nodes');
    if (Array.isArray(nodes)) setNodes(nodes);
  } catch (err) {
    if (err.status !== 0) toast(err.message, 'error');
  }
}

function updatePlotsStatus() {
  const node = $('plots-status');
  const s = state.lastSample;
  if (!s) {
    node.textContent = state.connected ? 'waiting for samples…' : '';
    return;
  }
  const age = performance.now() - state.lastSampleAt;
  if (age > SAMPLE_STALE_MS) {
    node.textContent = `no samples for ${Math.round(age / 1000)} s`;
    return;
  }
  const views = Array.isArray(s.views) ? s.views.join(', ') : '';
  const residual = typeof s.residual_m === 'number' ? ` · ${(s.residual_m * 1000).toFixed(1)} mm` : '';
  node.textContent = `${s.target ?? ''}${s.predicted ? ' · predicted' : ''}${views ? ` · ${views}` : ''}${residual}`;
}

// Toolbar of the 3D view.
$('view-reset').addEventListener('click', () => view.resetView());
$('view-clouds').addEventListener('click', (ev) => {
  const on = ev.currentTarget.getAttribute('aria-pressed') !== 'true';
  ev.currentTarget.setAttribute('aria-pressed', String(on));
  view.setCloudsVisible(on);
});
$('view-colour').addEventListener('click', (ev) => {
  const byCamera = ev.currentTarget.textContent === 'RGB';
  ev.currentTarget.textContent = byCamera ? 'Per camera' : 'RGB';
  view.setCloudColourByCamera(byCamera);
});
$('offline-retry').addEventListener('click', () => live.retryNow());
window.addEventListener('online', () => live.retryNow());
document.addEventListener('visibilitychange', () => {
  if (document.visibilityState === 'visible' && !state.connected) live.retryNow();
});
onLogin(() => {
  live.retryNow();
  refreshNodes();
  sessions.refresh();
});

window.addEventListener('unhandledrejection', (ev) => {
  const message = ev.reason && ev.reason.message ? ev.reason.message : String(ev.reason);
  toast(message, 'error');
});

// Slow housekeeping: stale figures, the reconnect countdown, old clouds, and the recording's figures.
let ticks = 0;
setInterval(() => {
  ticks += 1;
  if (state.connected && state.nodesAt && performance.now() - state.nodesAt > NODES_STALE_MS) cards.setStale(true);
  if (!state.connected) updateBanner();
  view.dropStaleClouds(CLOUD_MAX_AGE_MS);
  if (recorder.session && state.connected && ticks % 5 === 0) sessions.refresh();
}, 1000);
setInterval(updatePlotsStatus, 250);

// For tests and debugging in the console: the page's parts and the 3D view's render times.
window.boothcap = { state, view, plots, cards, recorder, sessions, live, stats: view.stats };

live.start();
refreshNodes();
sessions.refresh();
