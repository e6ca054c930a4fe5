#!/usr/bin/env python3
# The soak (issue 16, item 9; not in CI): a release aggregator under an hour of load — repeated
# `boothcap loadtest` recordings (synthetic nodes with clouds, a /ws/live subscriber), a client
# that lists nodes and sessions, exports the last session as CSV and JSON, opens and drops
# /ws/live sockets and sends wrong tokens — while its resident memory and open file descriptors
# are sampled every 10 s from /proc. Prints one JSON summary; writes the samples as CSV.
#
#   cargo build --release --features loadtest
#   python3 bench/soak.py [--minutes 60] [--cycle-s 300] [--nodes 8] [--out soak.csv]
#
# "Flat" is judged after the first cycle (warm-up: caches, SQLite pages, the allocator's arenas):
# the summary gives the RSS and fd ranges from then on and the slope of a straight-line fit.

import argparse
import base64
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

BIN = os.environ.get("BOOTHCAP_BIN", os.path.join(os.path.dirname(__file__), "..", "target", "release", "boothcap"))
TOKEN = "soak-admin-token-0123456789"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def proc_figures(pid):
    rss_kb = 0
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss_kb = int(line.split()[1])
    fds = len(os.listdir(f"/proc/{pid}/fd"))
    return rss_kb / 1024.0, fds


def request(base, path, token=TOKEN, method="GET"):
    req = urllib.request.Request(base + path, method=method)
    req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=30) as r:
        return r.status, r.read()


def ws_open_close(port):
    # A bare WebSocket upgrade to /ws/live, read a little, then dropped (the handshake by hand:
    # no third-party client needed).
    key = base64.b64encode(os.urandom(16)).decode()
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(
            (
                f"GET /ws/live HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Authorization: Bearer {TOKEN}\r\n\r\n"
            ).encode()
        )
        s.recv(65536)
        time.sleep(1.0)
        s.recv(65536)


def client(base, port, stop, counts):
    k = 0
    while not stop.is_set():
        k += 1
        try:
            request(base, "/api/nodes")
            _, body = request(base, "/api/sessions")
            sessions = json.loads(body)
            stopped = [s for s in sessions if s.get("status") == "stopped"]
            if k % 15 == 0 and stopped:
                sid = stopped[0]["id"]
                for fmt in ("csv", "json"):
                    request(base, f"/api/sessions/{sid}/export?format={fmt}")
                    counts["exports"] += 1
            if k % 5 == 0:
                ws_open_close(port)
                counts["live_sockets"] += 1
            if k % 20 == 0:
                try:
                    request(base, "/api/sessions", token="wrong-token-for-the-soak")
                except urllib.error.HTTPError as e:
                    counts["wrong_tokens"] += 1 if e.code in (401, 429) else 0
        except Exception as e:  # noqa: BLE001 - counted and reported, the soak goes on
            counts["client_errors"] += 1
            counts["last_error"] = str(e)
        time.sleep(2.0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--cycle-s", type=float, default=300.0)
    ap.add_argument("--nodes", type=int, default=8)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--cloud-points", type=int, default=2000)
    ap.add_argument("--out", default="soak.csv")
    args = ap.parse_args()
    if not os.path.exists(BIN):
        sys.exit(f"{BIN} missing: cargo build --release --features loadtest")
    data = tempfile.mkdtemp(prefix="boothcap-soak-")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log = open(os.path.join(data, "aggregator.log"), "w")
    agg = subprocess.Popen(
        [BIN, "aggregator", "--listen", f"127.0.0.1:{port}", "--data-dir", data, "--token", TOKEN],
        stdout=log,
        stderr=log,
        env={k: v for k, v in os.environ.items() if not k.startswith("BOOTHCAP_")},
    )
    for _ in range(100):
        try:
            urllib.request.urlopen(base + "/healthz", timeout=1)
            break
        except Exception:  # noqa: BLE001
            time.sleep(0.1)
    stop = threading.Event()
    counts = {"exports": 0, "live_sockets": 0, "wrong_tokens": 0, "client_errors": 0, "cycles": 0}
    samples = []
    t0 = time.time()

    def sampler():
        while not stop.is_set():
            rss, fds = proc_figures(agg.pid)
            samples.append((time.time() - t0, rss, fds, counts["cycles"]))
            stop.wait(10.0)

    threads = [
        threading.Thread(target=sampler, daemon=True),
        threading.Thread(target=client, args=(base, port, stop, counts), daemon=True),
    ]
    for t in threads:
        t.start()
    deadline = t0 + args.minutes * 60.0
    loads = []
    try:
        while time.time() + 10 < deadline:
            seconds = min(args.cycle_s, deadline - time.time())
            out = subprocess.run(
                [BIN, "loadtest", "--nodes", str(args.nodes), "--rate", str(args.rate),
                 "--seconds", f"{seconds:.0f}", "--cloud-points", str(args.cloud_points),
                 "--target", base, "--token", TOKEN, "--json"],
                capture_output=True, text=True,
                env={k: v for k, v in os.environ.items() if not k.startswith("BOOTHCAP_")},
            )
            if out.returncode != 0:
                counts["loadtest_failures"] = counts.get("loadtest_failures", 0) + 1
                counts["last_error"] = out.stderr[-500:]
            else:
                loads.append(json.loads(out.stdout))
            counts["cycles"] += 1
            print(f"cycle {counts['cycles']}: {time.time() - t0:.0f} s, rss "
                  f"{samples[-1][1]:.0f} MB, fds {samples[-1][2]}", file=sys.stderr, flush=True)
    finally:
        stop.set()
        time.sleep(0.5)
        alive = agg.poll() is None
        agg.terminate()
        agg.wait(timeout=30)
    with open(args.out, "w") as f:
        f.write("t_s,rss_mb,fds,cycle\n")
        for t, rss, fds, c in samples:
            f.write(f"{t:.1f},{rss:.1f},{fds},{c}\n")
    warm = [s for s in samples if s[3] >= 1] or samples
    ts = [s[0] for s in warm]
    rss = [s[1] for s in warm]
    n = len(ts)
    mt, mr = sum(ts) / n, sum(rss) / n
    var = sum((t - mt) ** 2 for t in ts) or 1.0
    slope_mb_per_h = sum((t - mt) * (r - mr) for t, r in zip(ts, rss)) / var * 3600.0
    summary = {
        "minutes": round((time.time() - t0) / 60.0, 1),
        "aggregator_alive_at_end": alive,
        "cycles": counts["cycles"],
        "rss_mb_after_warmup": [round(min(rss), 1), round(max(rss), 1)],
        "rss_mb_first_sample": round(samples[0][1], 1),
        "rss_slope_mb_per_hour_after_warmup": round(slope_mb_per_h, 1),
        "fds_after_warmup": [min(s[2] for s in warm), max(s[2] for s in warm)],
        "marker_samples_sent": sum(l["marker_samples_sent"] for l in loads),
        "marker_samples_stored": sum(l["marker_samples_stored"] for l in loads),
        "live_latency_p99_ms_worst_cycle": max((l["latency_ms"].get("p99", 0) for l in loads), default=None),
        "reconnects": sum(l["reconnects"] for l in loads),
        "client": counts,
        "samples_csv": os.path.abspath(args.out),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
