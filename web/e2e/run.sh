#!/usr/bin/env bash
# End-to-end check of the commissioning page: a live `grindvis serve` with bearer tokens, an
# accepted, a refused and a failed Detect, then headless Chromium on the page (web/e2e/page.mjs)
# and on the offline copy `grindvis detect --export-dir` writes.
#
# Run from the repository root after `cargo build --release --bin grindvis --example write_scene`
# and `npm ci` in web/:
#
#     bash web/e2e/run.sh
#
# Screenshots land in $CARGO_TARGET_DIR/page-e2e (default target/page-e2e). Prints PASS last.
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$repo_root"
target_dir="${CARGO_TARGET_DIR:-target}"
bin="$target_dir/release/grindvis"
shots="$(cd "$target_dir" && pwd)/page-e2e"
tmp="$(mktemp -d -t grindvis-page.XXXXXX)"
server_pid=""

cleanup() {
    local rc=$?
    if [[ -n "$server_pid" ]] && kill -0 "$server_pid" 2>/dev/null; then
        kill -TERM "$server_pid" 2>/dev/null || true
        wait "$server_pid" 2>/dev/null || true
    fi
    if [[ $rc -ne 0 && -s "$tmp/server.log" ]]; then
        echo "---- server log (last 30 lines) ----" >&2
        tail -n 30 "$tmp/server.log" >&2
    fi
    rm -rf "$tmp"
    exit "$rc"
}
trap cleanup EXIT

[[ -x "$bin" ]] || { echo "$bin not found: build it first (see the header)" >&2; exit 1; }
[[ -d web/node_modules ]] || { echo "web/node_modules missing: run 'npm ci' in web/" >&2; exit 1; }

free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
grpc="127.0.0.1:$(free_port)"
http="127.0.0.1:$(free_port)"
admin="admin-$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')"
operator="operator-$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')"
cat > "$tmp/tokens.toml" <<TOKENS
[[token]]
name = "commissioning"
role = "admin"
token = "$admin"
[[token]]
name = "page"
role = "operator"
token = "$operator"
TOKENS
printf '%s' "$admin" > "$tmp/admin.token"

echo "== scenes: ~75k and ~1.6M scan points"
"$target_dir/release/examples/write_scene" "$tmp/scans" >/dev/null
"$target_dir/release/examples/write_scene" "$tmp/large" --spacing 0.085 >/dev/null

echo "== grindvis serve (gRPC $grpc, page http://$http/)"
"$bin" serve --listen "$grpc" --metrics-listen "$http" --data-dir "$tmp/data" --scan-dir "$tmp/scans" \
    --tokens-file "$tmp/tokens.toml" >"$tmp/server.log" 2>&1 &
server_pid=$!
for _ in $(seq 60); do
    python3 -c "import urllib.request,sys; urllib.request.urlopen('http://$http/metrics', timeout=1)" 2>/dev/null && break
    kill -0 "$server_pid" 2>/dev/null || { echo "the server exited" >&2; exit 1; }
    sleep 0.5
done

client() { "$bin" client --addr "http://$grpc" --token-file "$tmp/admin.token" "$@"; }
echo "== four Detects: two accepted (1.6M and 75k points), refused (the gate asks for fitness 0.999), failed (no such workpiece)"
client put-workpiece --id cast-part --sample "$tmp/scans/sample.ply" >/dev/null
client detect --workpiece cast-part --scan "$tmp/large/scan.ply" --output "$tmp/large.json"
client detect --workpiece cast-part --scan "$tmp/scans/scan.ply" --output "$tmp/accepted.json"
cat > "$tmp/refused.json" <<JSON
{"workpiece": "cast-part", "scan": {"path": "scan.ply"}, "params": {"minFitness": 0.999}}
JSON
if client detect --request "$tmp/refused.json" >/dev/null 2>"$tmp/refused.err"; then
    echo "the strict gate did not refuse" >&2; exit 1
fi
grep -q "fitness" "$tmp/refused.err" || { cat "$tmp/refused.err" >&2; exit 1; }
if client detect --workpiece absent --scan "$tmp/scans/scan.ply" >/dev/null 2>&1; then
    echo "a Detect of an absent workpiece succeeded" >&2; exit 1
fi

echo "== offline copy (grindvis detect --export-dir)"
"$bin" detect --sample "$tmp/scans/sample.ply" --scan "$tmp/scans/scan.ply" --export-dir "$tmp/export" --output /dev/null

echo "== headless Chromium"
(cd web && node e2e/page.mjs --url "http://$http" --token "$operator" --out "$shots" --offline "$tmp/export/view.html")
echo "screenshots in $shots"
