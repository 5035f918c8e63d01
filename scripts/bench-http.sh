#!/usr/bin/env bash
# HTTP throughput from a separate client process: the release server on loopback with the
# bundled models, wrk posting a request for DURATION seconds, CPU use of the server sampled.
#   scripts/bench-http.sh [REQUEST_JSON] [CONNECTIONS] [DURATION]
set -euo pipefail
cd "$(dirname "$0")/.."
REQ=${1:-examples/request.json}; CONN=${2:-4}; DUR=${3:-10}
command -v wrk >/dev/null || apt-get install -y wrk
cargo build --release --quiet
PORT=18181
./target/release/scenecast serve --host 127.0.0.1 --port $PORT --max-concurrent 64 --deadline-ms 10000 2>/dev/null &
PID=$!
trap 'kill -TERM $PID 2>/dev/null; wait $PID 2>/dev/null || true' EXIT
until ./target/release/scenecast healthcheck 127.0.0.1:$PORT 2>/dev/null; do sleep 0.1; done
T0=$(awk '{print $14+$15}' /proc/$PID/stat)
REQUEST=$REQ wrk -t2 -c"$CONN" -d"${DUR}s" --latency -s benches/http/post.lua "http://127.0.0.1:$PORT/predict"
T1=$(awk '{print $14+$15}' /proc/$PID/stat)
echo "server CPU: $(( (T1 - T0) * 100 / $(getconf CLK_TCK) / DUR ))% of one core (200% = both cores)"
