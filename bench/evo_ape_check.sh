#!/usr/bin/env bash
# Compares `boothcap compare --align se3 --json` with evo's `evo_ape tum REF EST -a` on two TUM
# files and prints both sets of statistics; fails when any differs by 1e-6 m or more.
# Usage: bench/evo_ape_check.sh REF EST   (needs evo: python3 -m pip install evo)
set -euo pipefail
ref=${1:?reference TUM file}
est=${2:?estimate TUM file}
boothcap=${BOOTHCAP:-target/release/boothcap}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$boothcap" compare "$ref" "$est" --align se3 --json >"$tmp/ours.json"
evo_ape tum "$ref" "$est" -a --no_warnings --save_results "$tmp/evo.zip" >/dev/null
python3 - "$tmp/ours.json" "$tmp/evo.zip" <<'PY'
import json, sys, zipfile
ours = json.load(open(sys.argv[1]))
evo = json.loads(zipfile.ZipFile(sys.argv[2]).read("stats.json"))
worst = 0.0
for a, b in [("rmse_m", "rmse"), ("mean_m", "mean"), ("median_m", "median"), ("std_m", "std"),
             ("min_m", "min"), ("max_m", "max"), ("sse_m2", "sse")]:
    d = abs(ours[a] - evo[b])
    worst = max(worst, d)
    print(f"{a:9} boothcap {ours[a]:.9f}  evo {evo[b]:.9f}  diff {d:.2e}")
sys.exit(0 if worst < 1e-6 else 1)
PY
