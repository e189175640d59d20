#!/usr/bin/env bash
# Run every cargo-fuzz target in fuzz/fuzz_targets for FUZZ_SECONDS seconds each (make fuzz).
#
#   scripts/fuzz.sh [TARGET...]        environment: FUZZ_SECONDS (default 60), FUZZ_JOBS_LOG
#
# The toolchain is stable Rust; cargo-fuzz needs nightly flags (-Zsanitizer, -Cpasses), so
# RUSTC_BOOTSTRAP=1 is set. AddressSanitizer is tried first; if the toolchain refuses it, the
# targets are built with --sanitizer none (panics are still caught, memory errors in unsafe
# code are not). The committed seeds (fuzz/seeds/TARGET) are read, new inputs go to the
# untracked working corpus fuzz/corpus/TARGET, and crashes to fuzz/artifacts/TARGET.
# Exits non-zero on the first target that crashes, leaks, times out or fails to build.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
export RUSTC_BOOTSTRAP=1
SECONDS_EACH=${FUZZ_SECONDS:-60}
CARGO=${CARGO:-cargo}

if ! $CARGO fuzz --version >/dev/null 2>&1; then
  echo "installing cargo-fuzz from crates.io"
  $CARGO install cargo-fuzz
fi

if [ $# -gt 0 ]; then
  targets=("$@")
else
  mapfile -t targets < <(ls fuzz_targets | sed -n 's/\.rs$//p' | sort)
fi

sanitizer=()
if ! $CARGO fuzz build -O "${targets[0]}" >/dev/null 2>build-asan.log; then
  if grep -qi "sanitizer" build-asan.log; then
    echo "AddressSanitizer refused by this toolchain (see fuzz/build-asan.log); using --sanitizer none"
    sanitizer=(--sanitizer none)
  else
    cat build-asan.log >&2
    exit 1
  fi
fi
rm -f build-asan.log

for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "seeds/$t"
  extra=()
  case "$t" in
    # The mcap crate (binrw) reserves a length-prefixed string's declared u32 length before
    # reading it: up to 4 GiB of untouched virtual memory, then an error. Tolerate single
    # allocations up to that, so that libFuzzer's malloc limit (default: the 2 GiB RSS
    # limit) does not report it; real memory growth is still caught by -rss_limit_mb.
    mcap_reader) extra=(-malloc_limit_mb=4200) ;;
  esac
  echo "=== fuzz $t for ${SECONDS_EACH}s ${sanitizer[*]:-(address sanitizer)} ${extra[*]:-}"
  # -timeout: an input running longer than 120 s is reported as a hang (a bug).
  $CARGO fuzz run -O "${sanitizer[@]}" "$t" "corpus/$t" "seeds/$t" -- \
    -max_total_time="$SECONDS_EACH" -timeout=120 -print_final_stats=1 "${extra[@]}"
done
echo "=== all ${#targets[@]} fuzz targets ran ${SECONDS_EACH}s each without a crash"
