// The /ws/live client: connects, reconnects with capped exponential backoff, and decodes text and binary messages.

export const PROTOCOL_MAJOR = '1';
const KIND_PREVIEW = 1;
const KIND_CLOUD = 2;
const decoder = new TextDecoder();

/** URL of the live socket, relative to the page, with ws:// or wss:// to match its protocol. */
export function liveUrl(path = 'ws/live') {
  const url = new URL(path, window.location.href);
  url.protocol = url.protocol === 'https:' ? 'wss:' : 'ws:';
  return url.href;
}

/**
 * Decodes a binary live message: byte 0 kind, byte 1 name length N, N bytes UTF-8 node name, payload.
 * Returns {kind:'preview', node, jpeg: Uint8Array} or {kind:'cloud', node, count, points: Uint8Array}
 * where points holds count * 16 bytes (f32 LE x, y, z; u8 r, g, b, pad), or null when malformed.
 */
export function decodeBinary(buffer) {
  const bytes = new Uint8Array(buffer);
  if (bytes.length < 2) return null;
  const kind = bytes[0];
  const n = bytes[1];
  const start = 2 + n;
  if (bytes.length < start) return null;
  const node = decoder.decode(bytes.subarray(2, start));
  if (kind === KIND_PREVIEW) {
    return { kind: 'preview', node, jpeg: bytes.subarray(start) };
  }
  if (kind === KIND_CLOUD) {
    if (bytes.length < start + 4) return null;
    const count = new DataView(buffer, start, 4).getUint32(0, true);
    const need = start + 4 + count * 16;
    if (bytes.length < need) return null;
    return { kind: 'cloud', node, count, points: new Uint8Array(buffer, start + 4, count * 16) };
  }
  return null;
}

/**
 * A self-reconnecting WebSocket. Handlers: onStatus({state, attempt, retryInMs}), onText(obj), onBinary(msg).
 * States: 'connecting', 'open', 'waiting' (down, retrying after retryInMs).
 */
export class LiveSocket {
  constructor({ url, onStatus, onText, onBinary, minDelayMs = 500, maxDelayMs = 10000 }) {
    this.url = url;
    this.onStatus = onStatus;
    this.onText = onText;
    this.onBinary = onBinary;
    this.minDelayMs = minDelayMs;
    this.maxDelayMs = maxDelayMs;
    this.attempt = 0;
    this.ws = null;
    this.timer = null;
    this.openedAt = 0;
    this.stopped = false;
  }

  start() {
    this.stopped = false;
    this.connect();
  }

  /** Drops any pending wait and connects at once (the Retry button, coming online, after a login). */
  retryNow() {
    if (this.stopped) return;
    if (this.ws && this.ws.readyState === WebSocket.OPEN) return;
    clearTimeout(this.timer);
    this.timer = null;
    this.attempt = 0;
    this.connect();
  }

  connect() {
    if (this.ws) {
      this.ws.onopen = this.ws.onclose = this.ws.onerror = this.ws.onmessage = null;
      try { this.ws.close(); } catch { /* already closed */ }
      this.ws = null;
    }
    this.onStatus?.({ state: 'connecting', attempt: this.attempt });
    let ws;
    try {
      ws = new WebSocket(this.url);
    } catch (err) {
      this.scheduleRetry(null);
      return;
    }
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    ws.onopen = () => {
      this.openedAt = performance.now();
      this.onStatus?.({ state: 'open', attempt: this.attempt });
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data === 'string') {
        let msg;
        try {
          msg = JSON.parse(ev.data);
        } catch {
          return; // A malformed text frame is ignored; the next one may be fine.
        }
        if (msg && msg.type === 'hello') this.attempt = 0;
        this.onText?.(msg);
      } else {
        const msg = decodeBinary(ev.data);
        if (msg) this.onBinary?.(msg);
      }
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      // A socket that stayed up for a while was healthy: start the backoff from the beginning.
      if (this.openedAt && performance.now() - this.openedAt > 5000) this.attempt = 0;
      this.openedAt = 0;
      this.scheduleRetry(ev);
    };
    ws.onerror = () => { /* onclose follows and handles the retry */ };
  }

  scheduleRetry(closeEvent) {
    if (this.stopped) return;
    const base = Math.min(this.maxDelayMs, this.minDelayMs * 2 ** this.attempt);
    const delay = Math.round(base * (0.8 + Math.random() * 0.4));
    this.attempt += 1;
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.connect(), delay);
    this.onStatus?.({ state: 'waiting', attempt: this.attempt, retryInMs: delay, retryAt: performance.now() + delay, code: closeEvent?.code, reason: closeEvent?.reason });
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close();
  }
}
