#!/usr/bin/env bash
# Builds the fuzz targets (cargo-fuzz and libFuzzer, on the stable toolchain) and runs each for a
# bounded time. Any crash, panic, timeout or memory blow-up fails the script (after the other
# targets have run) and prints the input libFuzzer saved.
#
#   bash fuzz/run.sh [SECONDS_PER_TARGET [TARGET...]]   # default: 30 s each, every target
#
# Needs cargo-fuzz (`cargo install --locked cargo-fuzz`) and a C++ compiler (libFuzzer is built
# from source by the libfuzzer-sys crate).
set -euo pipefail
cd "$(dirname "$0")"
seconds="${1:-30}"
shift || true
targets=("$@")
if ((${#targets[@]} == 0)); then
  mapfile -t targets < <(cargo fuzz list)
fi

# `--sanitizer none`: AddressSanitizer needs nightly's -Z flags and safe Rust gains little from
# it; the coverage instrumentation cargo-fuzz adds is stable rustc (-C passes, -C llvm-args).
# Debug assertions turn on overflow checks, so an arithmetic overflow is a crash too. 16 codegen
# units build in about half the time of cargo-fuzz's default 1, for a little speed per run.
flags=(--sanitizer none --debug-assertions --codegen-units 16)

echo "== cargo fuzz build (${#targets[@]} targets)"
start=$SECONDS
cargo fuzz build "${flags[@]}"
echo "built in $((SECONDS - start)) s"

failed=()
for t in "${targets[@]}"; do
  echo "== fuzz $t for ${seconds} s"
  # New inputs go to the first corpus folder (not committed); the committed seeds are read only.
  mkdir -p "work/$t" "artifacts/$t"
  if ! cargo fuzz run "${flags[@]}" "$t" "work/$t" "corpus/$t" -- \
      -max_total_time="$seconds" -rss_limit_mb=2048 -malloc_limit_mb=2048 -timeout=10 \
      -print_final_stats=1 -artifact_prefix="artifacts/$t/"; then
    failed+=("$t")
    echo "!! $t failed; its input: $(ls -t "artifacts/$t/"* 2>/dev/null | head -1 | sed "s|^|fuzz/|")" >&2
  fi
done

if ((${#failed[@]})); then
  echo "fuzz targets that failed: ${failed[*]} (reproduce: cd fuzz && cargo fuzz run --sanitizer none -a TARGET ARTIFACT)" >&2
  exit 1
fi
echo "== every fuzz target ran ${seconds} s without a crash"
