#!/usr/bin/env python3
"""The realism ablation of issue 14: each simulated error's effect on `dynamic` and `booth`.

Runs `boothcap eval --json` with every realism factor on (those on by default), with each
factor off alone (`--realism-off F`), each factor that is off by default on alone
(`--realism-on F`), with the estimated latencies left out of the observations (`--no-latency`:
"latency unestimated"), without the wand's lens estimation (`--no-lens`: "optics unestimated")
and on the ideal simulator (`--ideal`), and prints a Markdown table of
the figures a reader compares: `dynamic` RMSE at 0.25 and 1.0 m/s, the worst latency and clock
errors and the wand calibration's worst work-volume error, `booth` RMSE and the gun's orientation. Progress goes to stderr.

Usage: python3 bench/ablation.py [--boothcap target/release/boothcap] [--seconds 6]
"""

import argparse
import json
import subprocess
import sys
import time

def configurations(factors):
    """`factors` maps each factor to whether it is on by default."""
    yield "all on", []
    for f, on in factors:
        if on:
            yield f"{f} off", ["--realism-off", f]
    for f, on in factors:
        if not on:
            yield f"{f} on", ["--realism-on", f]
    yield "latency unestimated", ["--no-latency"]
    yield "optics unestimated", ["--no-lens"]
    yield "ideal (all off)", ["--ideal"]


def evaluate(binary, scenario, seconds, extra):
    cmd = [binary, "eval", "--scenario", scenario, "--seconds", str(seconds), "--json", *extra]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "failed"}
    return json.loads(out.stdout)


def mm(v):
    return "—" if v is None else f"{v * 1e3:.2f}"


def speed_rmse(report, speed):
    for row in report.get("by_speed", []):
        if abs(row["speed_mps"] - speed) < 1e-9:
            return row["rmse_m"]
    return None


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--boothcap", default="target/release/boothcap")
    p.add_argument("--seconds", type=float, default=6.0, help="simulated seconds per phase")
    args = p.parse_args()
    # The factors are the simulator's own: the "realism" map of an all-on run names them.
    print("[0] listing the realism factors", file=sys.stderr)
    probe = evaluate(args.boothcap, "dynamic", 0.5, [])
    if "error" in probe:
        sys.exit(f"boothcap eval failed: {probe['error']}")
    configs = list(configurations(sorted(probe["realism"].items())))
    rows = []
    started = time.time()
    for k, (label, extra) in enumerate(configs):
        print(f"[{k + 1}/{len(configs)}] {label} ({time.time() - started:.0f} s)", file=sys.stderr)
        dyn = evaluate(args.boothcap, "dynamic", args.seconds, extra)
        booth = evaluate(args.boothcap, "booth", args.seconds, extra)
        rows.append((label, dyn, booth))
    print(f"| {args.seconds:g} s per phase, 3 cameras | dynamic 0.25 m/s | dynamic 1.0 m/s "
          "| latency error | clock error | wand work volume | booth RMSE | booth gun orientation |")
    print("|---|---|---|---|---|---|---|---|")
    for label, dyn, booth in rows:
        cells = [label]
        if "error" in dyn:
            cells += [f"failed: {dyn['error']}"] + [""] * 4
        else:
            cells += [
                f"{mm(speed_rmse(dyn, 0.25))} mm",
                f"{mm(speed_rmse(dyn, 1.0))} mm",
                f"{dyn['timing']['latency_error_ms']:.2f} ms",
                f"{dyn['timing']['clock_offset_error_ms']:.2f} ms",
                f"{mm((dyn.get('calibration') or {}).get('work_volume_error_m'))} mm",
            ]
        if "error" in booth:
            cells += [f"failed: {booth['error']}", ""]
        else:
            rb = booth.get("rigid_body") or {}
            cells += [
                f"{mm(booth['rmse_m'])} mm",
                f"{rb.get('orientation_rms_deg', float('nan')):.2f}°",
            ]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
