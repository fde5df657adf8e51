#!/usr/bin/env bash
# End-to-end check of `grindvis serve` with the Python client (examples/python/client.py).
#
# Run from the repository root after `cargo build --release --bin grindvis --example write_scene`:
#
#     bash examples/python/run.sh
#
# Creates (or reuses) a venv in target/py-venv, writes a synthetic scene into a temp dir,
# serves it on a free local port, runs the client, then stops the server with SIGTERM and
# requires a clean exit (status 0). Prints PASS or FAIL last; exits non-zero on failure.
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$repo_root"

target_dir="${CARGO_TARGET_DIR:-target}"
server_bin="$target_dir/release/grindvis"
venv="$target_dir/py-venv"
tmp="$(mktemp -d -t grindvis-pycheck.XXXXXX)"
scan_dir="$tmp/scans"
server_log="$tmp/server.log"
server_pid=""
passed=0

cleanup() {
    local rc=$?
    if [[ -n "$server_pid" ]] && kill -0 "$server_pid" 2>/dev/null; then
        kill -TERM "$server_pid" 2>/dev/null || true
        for _ in $(seq 50); do kill -0 "$server_pid" 2>/dev/null || break; sleep 0.1; done
        kill -KILL "$server_pid" 2>/dev/null || true
        wait "$server_pid" 2>/dev/null || true
    fi
    if [[ $passed -ne 1 ]]; then
        if [[ -s "$server_log" ]]; then
            echo "---- server log (last 40 lines) ----" >&2
            tail -n 40 "$server_log" >&2
            echo "------------------------------------" >&2
        fi
        echo "FAIL: python client check (exit $rc)" >&2
        [[ $rc -eq 0 ]] && rc=1
    fi
    rm -rf "$tmp"
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

if [[ ! -x "$server_bin" ]]; then
    echo "$server_bin not found: run 'cargo build --release --bin grindvis --example write_scene' first" >&2
    exit 1
fi

echo "== python venv: $venv"
if [[ ! -x "$venv/bin/python" ]]; then
    python3 -m venv "$venv"
fi
py="$venv/bin/python"
"$py" -m pip install --quiet --disable-pip-version-check -r examples/python/requirements.txt

echo "== synthetic scene: $scan_dir"
cargo run --quiet --release --example write_scene -- "$scan_dir"

port="$("$py" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()')"
addr="127.0.0.1:$port"

echo "== starting $server_bin serve on $addr (log: $server_log)"
"$server_bin" serve --listen "$addr" --data-dir "$tmp/data" --scan-dir "$scan_dir" --metrics-listen '' \
    >"$server_log" 2>&1 &
server_pid=$!

# Wait until grpc.health.v1.Health/Check answers SERVING (up to ~30 s).
health_probe='
import sys, grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
with grpc.insecure_channel(sys.argv[1]) as ch:
    try:
        r = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""), timeout=1)
    except grpc.RpcError:
        sys.exit(1)
sys.exit(0 if r.status == health_pb2.HealthCheckResponse.SERVING else 1)
'
ready=0
for _ in $(seq 30); do
    if ! kill -0 "$server_pid" 2>/dev/null; then
        echo "the server exited before it became healthy" >&2
        exit 1
    fi
    if "$py" -c "$health_probe" "$addr"; then ready=1; break; fi
    sleep 1
done
if [[ $ready -ne 1 ]]; then
    echo "the server did not report SERVING within 30 s" >&2
    exit 1
fi
echo "server is SERVING"

"$py" examples/python/client.py \
    --addr "$addr" \
    --proto-dir proto \
    --scene "$scan_dir" \
    --calibrate-request deploy/examples/calibrate-request.json \
    --transform-request deploy/examples/transform-request.json

echo
echo "== stopping the server (SIGTERM)"
kill -TERM "$server_pid"
server_rc=""
for _ in $(seq 300); do
    if ! kill -0 "$server_pid" 2>/dev/null; then
        server_rc=0
        wait "$server_pid" || server_rc=$?
        break
    fi
    sleep 0.1
done
if [[ -z "$server_rc" ]]; then
    echo "the server did not exit within 30 s of SIGTERM" >&2
    exit 1
fi
server_pid=""
if [[ $server_rc -ne 0 ]]; then
    echo "the server exited with status $server_rc after SIGTERM (expected 0)" >&2
    exit 1
fi
echo "server exited with status 0"

passed=1
echo
echo "PASS: python client check"
