#!/usr/bin/env bash
# Browser test of the report: reconstructs strecha-quarter/fountain-P11, opens
# report.html in headless Chromium (Debian's chromium, driven by playwright-core),
# checks the 3D canvas, the image table and the console, saves a screenshot, and
# validates model.glb and the planar model's planes.glb (`parallax planes
# --lines`) with the Khronos glTF validator. Installs what it needs.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
data="$root/../shared/data/strecha-quarter/fountain-P11"
out="$root/target/browser-test"

if [ ! -x /usr/bin/chromium ]; then
  echo "installing Debian's chromium"
  sudo=""
  [ "$(id -u)" -ne 0 ] && sudo="sudo"
  $sudo apt-get install -y chromium >/dev/null 2>&1 || {
    $sudo apt-get update >/dev/null && $sudo apt-get install -y chromium >/dev/null
  }
fi
(cd "$here" && npm ci --no-audit --no-fund --loglevel=error)

(cd "$root" && cargo build --release -p parallax --quiet)
rm -rf "$out"
mkdir -p "$out"
"$root/target/release/parallax" reconstruct "$data/images" -o "$out/run" --seed 0 \
  --camera "PINHOLE:$(awk 'NR==1{fx=$1; cx=$3} NR==2{fy=$2; cy=$3} END{printf "%s,%s,%s,%s", fx, fy, cx+0.5, cy+0.5}' "$data/K.txt")"
"$root/target/release/parallax" report "$out/run" --gt "$data/gt"
"$root/target/release/parallax" planes "$out/run" --lines
n="$(ls "$data/images" | wc -l)"
node "$here/check_report.mjs" "$out/run" "$n" "$out/report-screenshot.png"
