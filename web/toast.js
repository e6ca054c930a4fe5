// Non-blocking toast messages for server errors and notices; identical messages collapse into one.

const TIMEOUT_MS = { error: 8000, warn: 6000, ok: 3500, info: 4500 };
const live = new Map(); // message text -> { node, count, timer }

/** Shows a toast; kind is 'error', 'warn', 'ok' or 'info'. Clicking dismisses it. */
export function toast(message, kind = 'info') {
  const box = document.getElementById('toasts');
  if (!box) return;
  const key = `${kind}:${message}`;
  const existing = live.get(key);
  if (existing) {
    existing.count += 1;
    existing.countNode.textContent = `×${existing.count}`;
    clearTimeout(existing.timer);
    existing.timer = setTimeout(() => dismiss(key), TIMEOUT_MS[kind] ?? 5000);
    return;
  }
  const node = document.createElement('div');
  node.className = `toast toast-${kind}`;
  node.setAttribute('role', kind === 'error' ? 'alert' : 'status');
  node.dataset.kind = kind;
  const text = document.createElement('span');
  text.textContent = message;
  const countNode = document.createElement('span');
  countNode.className = 'count';
  node.append(text, countNode);
  node.addEventListener('click', () => dismiss(key));
  box.append(node);
  // Keep the stack short: the oldest goes first.
  while (box.children.length > 5) {
    const first = box.firstElementChild;
    for (const [k, v] of live) if (v.node === first) dismiss(k);
    if (box.firstElementChild === first) first.remove();
  }
  const entry = { node, count: 1, countNode, timer: setTimeout(() => dismiss(key), TIMEOUT_MS[kind] ?? 5000) };
  live.set(key, entry);
}

function dismiss(key) {
  const entry = live.get(key);
  if (!entry) return;
  clearTimeout(entry.timer);
  entry.node.remove();
  live.delete(key);
}
