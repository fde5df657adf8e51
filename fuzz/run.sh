#!/usr/bin/env bash
# Bounded fuzzing for CI: every cargo-fuzz target for FUZZ_SECONDS (default 20) each, seeded
# from the committed corpus and regressions (read only: new inputs go to a temporary
# directory), then the stable replay test. Without a nightly toolchain the libFuzzer part is
# skipped (said so) and only the replay test runs.
#
#   bash fuzz/run.sh                 # 7 targets x 20 s + replay test
#   FUZZ_SECONDS=180 bash fuzz/run.sh
#   FUZZ_TARGETS="ply pcd" bash fuzz/run.sh
#
# A crash, timeout or out-of-memory input is left in fuzz/artifacts/<target>/ (git-ignored):
# minimise it with `cargo +nightly fuzz tmin <target> <file>` and keep it under
# fuzz/regressions/<target>/ with a descriptive name.
set -euo pipefail
cd "$(dirname "$0")/.."

export CARGO_TERM_COLOR=never
seconds=${FUZZ_SECONDS:-20}
read -r -a targets <<<"${FUZZ_TARGETS:-ply pcd xyz e57 detect_request calibrate_request sample}"
start=$(date +%s)
failed=()
fuzz_summary=""

if cargo +nightly --version >/dev/null 2>&1; then
    if ! cargo fuzz --version >/dev/null 2>&1; then
        echo "== installing cargo-fuzz"
        cargo install cargo-fuzz --locked
    fi
    echo "== fuzz build ($(cargo +nightly --version))"
    cargo +nightly fuzz build
    work=$(mktemp -d)
    trap 'rm -rf "$work"' EXIT
    total_runs=0
    for t in "${targets[@]}"; do
        echo "== fuzz $t for ${seconds} s"
        mkdir -p "$work/$t"
        # First directory: where libFuzzer writes new inputs; the others are seeds, read only.
        seeds=("fuzz/corpus/$t")
        if [ -d "fuzz/regressions/$t" ]; then seeds+=("fuzz/regressions/$t"); fi
        if cargo +nightly fuzz run "$t" "$work/$t" "${seeds[@]}" -- \
            -max_total_time="$seconds" -seed=1 -rss_limit_mb=2048 -max_len=262144 \
            -timeout="${FUZZ_TIMEOUT:-60}" -print_final_stats=1 2>&1 | tee "$work/$t.log"; then
            status=ok
        else
            status=FAILED
            failed+=("$t")
        fi
        runs=$(sed -n 's/^Done \([0-9]*\) runs.*/\1/p' "$work/$t.log" | tail -n 1)
        runs=${runs:-0}
        total_runs=$((total_runs + runs))
        fuzz_summary+=" $t=$status/${runs}execs"
        if [ "$status" = FAILED ]; then
            echo "!! fuzz target $t failed; the input is in fuzz/artifacts/$t/" >&2
        fi
    done
    fuzz_summary="libFuzzer ${#targets[@]} targets x ${seconds} s, ${total_runs} execs:${fuzz_summary}"
else
    echo "== nightly toolchain not available (cargo +nightly --version failed): libFuzzer run skipped, replay test only"
    fuzz_summary="libFuzzer skipped (no nightly)"
fi

echo "== replay test (stable): corpus, regressions and seeded mutations"
if cargo test --release --test fuzz_regressions; then
    replay=ok
else
    replay=FAILED
    failed+=("replay-test")
fi

elapsed=$(($(date +%s) - start))
if [ ${#failed[@]} -eq 0 ]; then
    echo "FUZZ SUMMARY: ok; ${fuzz_summary}; replay test ${replay}; ${elapsed} s"
else
    echo "FUZZ SUMMARY: FAILED (${failed[*]}); ${fuzz_summary}; replay test ${replay}; ${elapsed} s"
    exit 1
fi
