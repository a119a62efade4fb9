#!/usr/bin/env bash
# Bundle adjustment on the BAL problems: Parallax vs a small Ceres adjuster
# (bench/ceres_bal, built here against Debian's libceres-dev), same thread count.
# Usage: bash bench/bundle_vs_ceres.sh [THREADS]   (needs: apt-get install libceres-dev g++)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
threads="${1:-1}"
bal="$root/../shared/data/bal"
out="$root/bench/out"
mkdir -p "$out"
if [ ! -x "$out/ceres_bal" ] || [ "$root/bench/ceres_bal/ceres_bal.cc" -nt "$out/ceres_bal" ]; then
  g++ -O3 -DNDEBUG -std=c++17 -I/usr/include/eigen3 "$root/bench/ceres_bal/ceres_bal.cc" -o "$out/ceres_bal" -lceres -lglog -lgflags -lpthread
fi
(cd "$root" && cargo build --release -q -p parallax)
echo "# $threads thread(s), best of 3 runs each; Ceres: DENSE_SCHUR, autodiff, 50 iterations max (its RMSE column with a loss is sqrt(2 cost / n), the robust cost)"
echo "| problem | loss | Parallax time s | Ceres time s | ratio | Parallax final cost | Ceres final cost | Parallax RMSE px | Ceres RMSE px | Parallax iterations | Ceres iterations |"
echo "|---|---|---|---|---|---|---|---|---|---|---|"
for p in problem-49-7776-pre.txt problem-21-11315-pre.txt; do
  for loss in none huber:1.0; do
    if [ "$loss" = none ]; then larg=(); carg=(); else larg=(--loss "$loss"); carg=(--huber 1.0); fi
    # Best of 3 alternating runs of each (this VM's speed varies between runs).
    for rep in 1 2 3; do
      "$root/target/release/parallax" bundle-adjust --bal "$bal/$p" --threads "$threads" "${larg[@]}" --json "$out/parallax.$rep.json" > /dev/null
      "$out/ceres_bal" "$bal/$p" --threads "$threads" "${carg[@]}" 2> /dev/null > "$out/ceres.$rep.json"
    done
    python3 - "$p" "$loss" "$out" <<'PY'
import json, sys
p, loss, out = sys.argv[1], sys.argv[2], sys.argv[3]
a = min((json.load(open(f"{out}/parallax.{r}.json")) for r in (1, 2, 3)), key=lambda j: j["time_s"])
b = min((json.load(open(f"{out}/ceres.{r}.json")) for r in (1, 2, 3)), key=lambda j: j["time_s"])
print(f"| {p} | {loss} | {a['time_s']:.3f} | {b['time_s']:.3f} | {a['time_s']/b['time_s']:.2f} | {a['final_cost']:.6e} | {b['final_cost']:.6e} | "
      f"{a['final_rmse_px']:.4f} | {b['final_rmse_px']:.4f} | {a['iterations']} | {b['iterations']} |")
PY
  done
done
