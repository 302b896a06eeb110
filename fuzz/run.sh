#!/usr/bin/env bash
# Runs the fuzz targets named after SECONDS (default: all) for SECONDS (default 600) each, JOBS (default 2, the machine's cores)
# at a time, on stable Rust (RUSTC_BOOTSTRAP=1, no sanitizer runtime), from seeds gathered by
# gather-seeds.sh into CORPUS (default fuzz/corpus). Every input must finish in 1 s
# (-timeout=1) within 2 GiB of RSS and no single allocation over 512 MiB, so a header that
# claims a 10^12-element array must fail before allocating. Logs go to CORPUS/../logs/.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
seconds="${1:-600}"
jobs="${JOBS:-2}"
corpus="${CORPUS:-$here/corpus}"
logs="$(dirname "$corpus")/logs"
mkdir -p "$logs"
[ -d "$corpus/npy" ] || "$here/gather-seeds.sh" "$corpus"
cd "$here"
export RUSTC_BOOTSTRAP=1
cargo fuzz build -s none
run() {
  cargo fuzz run -s none "$1" "$corpus/$1" -- -max_total_time="$seconds" -timeout=1 \
    -rss_limit_mb=2048 -malloc_limit_mb=512 -max_len=1048576 -print_final_stats=1 \
    > "$logs/$1.log" 2>&1 && echo "$1: ok" || echo "$1: FAILED (see $logs/$1.log)"
}
targets=(npy ground_truth precomputed manifest model record)
[ $# -gt 1 ] && targets=("${@:2}")
for ((i = 0; i < ${#targets[@]}; i += jobs)); do
  for ((j = i; j < i + jobs && j < ${#targets[@]}; j++)); do
    run "${targets[j]}" &
  done
  wait
done
for t in "${targets[@]}"; do
  echo "== $t"; grep -E "^stat::|^#[0-9]+ *DONE|Done [0-9]+ runs" "$logs/$t.log" | tail -8
done
