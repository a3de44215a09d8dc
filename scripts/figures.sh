#!/usr/bin/env bash
# Re-makes every picture in the README and the guide from runs of the current code, into
# docs/src/figures/:
# - completion-vs-latency.png: thesis Table 2 as a plot, from the main job's trial sweep
#   (OUT/trials, default out/; the sweep is run here with the main job's arguments when it is not
#   there);
# - vr-ghost.png: the Cardboard page of a live session at 400 ms with the predictive display,
#   screenshotted in headless Chromium a few seconds into the scripted operator's task.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --quiet
out=${1:-out}
figs=docs/src/figures
mkdir -p "$figs"
bin=target/release/teletwin

if [ ! -f "$out/trials/completion_vs_latency.png" ]; then
    "$bin" trials --scene scenes/pick_place.toml --latency-ms 0,200,400,800 \
        --filter hold,lkf,sg-lkf,sg-ukf,adaptive --repeats 10 --out "$out/trials"
fi
cp "$out/trials/completion_vs_latency.png" "$figs/completion-vs-latency.png"

tmp=$(mktemp -d)
port=$((20000 + RANDOM % 20000))
"$bin" run --vr "127.0.0.1:$port" --display ghost --latency-ms 400 --duration 30 >"$tmp/run.log" 2>&1 &
run=$!
trap 'kill "$run" 2>/dev/null || true; rm -rf "$tmp"' EXIT
url=""
for _ in $(seq 1 100); do
    url=$(grep -o "Cardboard view on http[^ ]*" "$tmp/run.log" | sed 's/Cardboard view on //' || true)
    [ -n "$url" ] && break
    sleep 0.1
done
if [ -z "$url" ]; then
    cat "$tmp/run.log" >&2
    echo "figures: the session did not serve its page" >&2
    exit 1
fi
# Into the task: the arm on its way to the cube, the ghost ahead of the delayed video.
sleep 6
chromium --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=960,420 \
    --timeout=5000 --screenshot="$tmp/page.png" "$url" >/dev/null 2>&1
cp "$tmp/page.png" "$figs/vr-ghost.png"
kill "$run" 2>/dev/null || true
wait "$run" 2>/dev/null || true
ls -l "$figs"
