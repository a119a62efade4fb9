#!/usr/bin/env bash
# Large bundle adjustment problems: Parallax's reduced-camera-system solvers (dense
# Cholesky, sparse Cholesky, PCG) against Ceres' DENSE_SCHUR / SPARSE_SCHUR /
# ITERATIVE_SCHUR on synthetic BAL problems of a camera path along a long wall
# (bench/synthetic_bal.py: banded camera graph, as in sequences), same threads.
# Usage: bash bench/bundle_large.sh [THREADS] [CAMERAS...]   (needs libceres-dev g++ and bench/.venv)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
threads="${1:-2}"
shift || true
sizes=("${@:-200 600}")
out="$root/bench/out"
mkdir -p "$out"
if [ ! -x "$out/ceres_bal" ] || [ "$root/bench/ceres_bal/ceres_bal.cc" -nt "$out/ceres_bal" ]; then
  g++ -O3 -DNDEBUG -std=c++17 -I/usr/include/eigen3 "$root/bench/ceres_bal/ceres_bal.cc" -o "$out/ceres_bal" -lceres -lglog -lgflags -lpthread
fi
(cd "$root" && cargo build --release -q -p parallax)
echo "# $threads thread(s); one run each"
echo "| cameras | points | observations | system | solver | time s | final cost | RMSE px | iterations |"
echo "|---|---|---|---|---|---|---|---|---|"
for n in ${sizes[*]}; do
  p="$out/synthetic-$n.txt"
  [ -f "$p" ] || "$root/bench/.venv/bin/python" "$root/bench/synthetic_bal.py" "$p" --cameras "$n" > /dev/null
  read -r nc np no < "$p"
  for s in dense sparse pcg; do
    "$root/target/release/parallax" bundle-adjust --bal "$p" --threads "$threads" --linear-solver "$s" --json "$out/large.json" > /dev/null
    python3 -c "import json; j=json.load(open('$out/large.json')); print(f\"| $nc | $np | $no | Parallax | {j['linear_solver']} | {j['time_s']:.2f} | {j['final_cost']:.6e} | {j['final_rmse_px']:.4f} | {j['iterations']} |\")"
  done
  for s in dense_schur sparse_schur iterative_schur; do
    "$out/ceres_bal" "$p" --threads "$threads" --solver "$s" 2> /dev/null > "$out/large_ceres.json"
    python3 -c "import json; j=json.load(open('$out/large_ceres.json')); print(f\"| $nc | $np | $no | Ceres | $s | {j['time_s']:.2f} | {j['final_cost']:.6e} | {j['final_rmse_px']:.4f} | {j['iterations']} |\")"
  done
done
