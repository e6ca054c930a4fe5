// Dashboard entry point: wires the live socket and REST API to the camera cards, 3D view, plots, recorder and sessions.

import { AccessPage, showWho } from './access.js';
import { api, onLogin } from './api.js';
import { CalibrationPage } from './calibration.js';
import { CameraCards } from './cameras.js';
import * as hsv from './hsv.js';
import { MarkersPage } from './markers.js';
import { SessionPage } from './sessionpage.js';
import { LiveSocket, liveUrl, PROTOCOL_MAJOR } from './live.js';
import { TimePlots } from './plots.js';
import { Recorder, SessionsList } from './sessions.js';
import { toast } from './toast.js';
import { $, isTyping } from './util.js';
import { View3D } from './view3d.js';

const NODES_STALE_MS = 3500;
const CLOUD_MAX_AGE_MS = 15000;
const SAMPLE_STALE_MS = 1500;
/** The trigger marker lit within this long means "spraying" (its LED is tracked like a marker). */
const TRIGGER_FRESH_MS = 400;
const TRIGGER_TARGET = 'trigger';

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
  page: 'live',
  triggerSeenAt: 0,
  sprayServer: false, // the aggregator's debounced trigger state (`spray` on /ws/live)
  sprayManual: null, // { sessionId, on } after the button marked spray on/off in this recording
  sprayBusy: false,
  robot: null, // the default cell's robot name once drawn in the live view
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
const markersPage = new MarkersPage({ onSpecs: (specs) => cards.setSpecs(specs) });
const accessPage = new AccessPage();
const calibrationPage = new CalibrationPage({ getNodes: () => state.nodes, getMarkers: () => markersPage.saved });
const sessions = new SessionsList({
  onList: (list, requestedAt) => {
    // A list asked for before the last start/stop answered may be out of date; the newer state wins.
    if (recorder.busy || requestedAt < recorder.changedAt) return;
    recorder.setSession(list.find((s) => s.status === 'recording') ?? null);
  },
});
const sessionPage = new SessionPage({ sessions, getNodes: () => state.nodes });

const live = new LiveSocket({
  url: liveUrl(),
  onStatus: setConnection,
  onText: onLiveText,
  onBinary: (msg) => {
    if (msg.kind === 'preview') {
      cards.preview(msg.node, msg.jpeg);
      markersPage.preview(msg.node, msg.jpeg);
    }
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
    case 'spray':
      state.sprayServer = msg.on === true;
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
  markersPage.setNodes(nodes);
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
  if (target === TRIGGER_TARGET) {
    // The gun's LED: seen means spraying. It is not a path, so it stays out of the trail and plots.
    if (!s.predicted) state.triggerSeenAt = performance.now();
    return;
  }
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
  state.sprayServer = false; // unknown until the aggregator says again on connect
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

/** The booth's robot cell (the demo has one): drawn in the live view at zero joints, from the server's forward kinematics. */
async function loadRobot() {
  try {
    const robots = await api('GET', 'api/robots');
    const cell = robots && robots.default_cell;
    view.setRobot(cell && Array.isArray(cell.home_links_m) ? cell.home_links_m : null);
    state.robot = cell ? cell.robot : null;
  } catch (err) {
    // An aggregator without the robot check (404) or unreachable for now: no robot drawn.
    if (err.status !== 404 && err.status !== 0) toast(err.message, 'error');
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

// Pages by the location hash: #/live, #/sessions, #/sessions/ID, #/markers, #/calibration, #/access.
function route() {
  const parts = (window.location.hash || '#/live').replace(/^#\/?/, '').split('/');
  let page = parts[0] || 'live';
  if (page === 'sessions' && parts[1]) page = 'session';
  if (!['live', 'sessions', 'session', 'markers', 'calibration', 'access'].includes(page)) page = 'live';
  const previous = state.page;
  state.page = page;
  for (const node of document.querySelectorAll('[data-page]')) node.hidden = node.dataset.page !== page;
  for (const a of document.querySelectorAll('[data-nav]')) {
    const on = a.dataset.nav === page || (page === 'session' && a.dataset.nav === 'sessions');
    if (on) a.setAttribute('aria-current', 'page');
    else a.removeAttribute('aria-current');
  }
  document.body.dataset.route = page;
  if (previous === 'markers' && page !== 'markers') markersPage.hide();
  if (previous === 'calibration' && page !== 'calibration') calibrationPage.hide();
  if (page === 'sessions') sessions.refresh();
  if (page === 'session') {
    sessions.refresh();
    sessionPage.show(decodeURIComponent(parts[1]));
  }
  if (page === 'markers') markersPage.show();
  if (page === 'calibration') calibrationPage.show();
  if (page === 'access') accessPage.show();
  if (page === 'live') view.requestRender();
}
window.addEventListener('hashchange', route);

// Spray: the trigger marker's LED when the gun has one (seen in the last samples, or the
// aggregator's debounced state, which holds through a brief occlusion), or marked by hand while
// recording.
function sprayOn() {
  const bySensor = state.sprayServer || performance.now() - state.triggerSeenAt < TRIGGER_FRESH_MS;
  const manual = state.sprayManual && recorder.session && state.sprayManual.sessionId === recorder.session.id
    ? state.sprayManual.on
    : null;
  return { on: bySensor || manual === true, bySensor, manual };
}

function renderSpray() {
  const { on, bySensor, manual } = sprayOn();
  const pill = $('spray-state');
  const text = on ? (bySensor ? 'Spraying (trigger)' : 'Spraying (marked)') : 'Not spraying';
  if (pill.textContent !== text) pill.textContent = text;
  pill.dataset.state = on ? 'on' : 'off';
  pill.className = `pill ${on ? 'pill-spray' : 'pill-idle'}`;
  const button = $('spray-button');
  button.disabled = !recorder.session || state.sprayBusy;
  button.dataset.next = manual === true ? 'spray_off' : 'spray_on';
  $('spray-button-label').textContent = manual === true ? 'Mark spray off' : 'Mark spray on';
}

async function toggleSpray() {
  const session = recorder.session;
  if (!session || state.sprayBusy) return;
  const kind = $('spray-button').dataset.next === 'spray_off' ? 'spray_off' : 'spray_on';
  state.sprayBusy = true;
  renderSpray();
  try {
    await api('POST', `api/sessions/${encodeURIComponent(session.id)}/events`, { kind });
    state.sprayManual = { sessionId: session.id, on: kind === 'spray_on' };
  } catch (err) {
    toast(err.message, 'error');
  } finally {
    state.sprayBusy = false;
    renderSpray();
  }
}
$('spray-button').addEventListener('click', toggleSpray);
document.addEventListener('keydown', (ev) => {
  if (ev.key !== 's' && ev.key !== 'S') return;
  if (ev.ctrlKey || ev.metaKey || ev.altKey || ev.repeat || isTyping(ev.target)) return;
  if (!$('login').hidden || state.page !== 'live') return;
  ev.preventDefault();
  toggleSpray();
});
setInterval(renderSpray, 200);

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
  loadRobot();
  sessions.refresh();
  markersPage.load();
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
window.boothcap = { state, view, plots, cards, recorder, sessions, live, stats: view.stats, sessionPage, markersPage, calibrationPage, accessPage, hsv };

live.start();
refreshNodes();
loadRobot();
sessions.refresh();
markersPage.load();
showWho();
route();
