#!/usr/bin/env bash
# Take docs/images/tensorboard.png: run configs/gridworld_maxent.yaml, serve its events with a
# local tensorboard, and screenshot the page with headless Chromium (Debian's `chromium`).
#   bash docs/scripts/screenshot_tensorboard.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
run=$(mktemp -d)/gridworld_maxent
.venv/bin/python train.py configs/gridworld_maxent.yaml --run-dir "$run" > /dev/null
port=6123
.venv/bin/tensorboard --logdir "$run/tensorboard" --host 127.0.0.1 --port "$port" > /dev/null 2>&1 &
server=$!
trap 'kill $server' EXIT
for _ in $(seq 60); do
    curl -sf "http://127.0.0.1:$port/" > /dev/null && break
    sleep 0.5
done
shoot() {  # shoot <url fragment> <output>
    chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
        --disable-background-networking --disable-component-update --disable-sync \
        --user-data-dir="$(mktemp -d)" --hide-scrollbars --window-size=1400,1000 \
        --virtual-time-budget=20000 --screenshot="$2" \
        "http://127.0.0.1:$port/?darkMode=false#$1" 2> /dev/null
    echo "wrote $2"
}
shoot "scalars&tagFilter=irl%7Ctrain" docs/images/tensorboard.png
shoot "images&tagFilter=learned_reward%7Ctrajectories" docs/images/tensorboard_images.png
