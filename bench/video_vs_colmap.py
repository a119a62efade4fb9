#!/usr/bin/env python3
"""Video frames, three ways, on the same folder, intrinsics and thread count, scored by
../shared/tools/eval_sfm.py:

- Parallax with SIFT (`parallax reconstruct`, its default pairs);
- Parallax with tracked corners (`parallax reconstruct --video`), and the same
  without keyframes (`--video-keyframe-overlap 0`: tracks alone, no SIFT);
- COLMAP (pycolmap, CPU) with its video matcher: extract_features + match_sequential
  (COLMAP's defaults: overlap 10, quadratic overlap) + incremental_mapping.

The dataset is a folder with images/, gt/ (Strecha .camera files) and K.txt, as
`parallax demo --views N` writes (views close enough to be frames from 60 on), or the
KITTI folder of ../shared/data (kitti-00-first5), laid out that way in a temporary
folder. Prints wall times per stage, registration, the mean camera-centre and
rotation errors, the mean reprojection error and the number of points.

Usage: bench/.venv/bin/python bench/video_vs_colmap.py DATASET [--threads 2] [--uncalibrated]
"""
import argparse, json, os, subprocess, sys, tempfile, time
import numpy as np
import pycolmap

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reconstruct_vs_colmap import BIN, evaluate, run_colmap  # noqa: E402


def kitti_layout(src, dst):
    """KITTI odometry frames as a Strecha-style set: images/ (links), K.txt, gt/."""
    w, h, fx, fy, cx, cy = [float(v) for v in open(os.path.join(src, "calib_00_P0.txt")).read().split("\n")[2].split()]
    os.makedirs(os.path.join(dst, "gt"))
    os.symlink(os.path.join(src, "image_0"), os.path.join(dst, "images"))
    # Strecha's K has pixel centres at integers, as KITTI's does.
    with open(os.path.join(dst, "K.txt"), "w") as f:
        f.write(f"{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n")
    names = sorted(os.listdir(os.path.join(src, "image_0")))
    for name, line in zip(names, open(os.path.join(src, "poses_00_first5.txt"))):
        P = np.array([float(v) for v in line.split()]).reshape(3, 4)
        with open(os.path.join(dst, "gt", name + ".camera"), "w") as f:
            f.write(f"{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n0 0 0\n")
            for r in P[:, :3]:
                f.write(" ".join(f"{v:.12g}" for v in r) + "\n")
            f.write(" ".join(f"{v:.12g}" for v in P[:, 3]) + "\n")
            f.write(f"{int(w)} {int(h)}\n")


def parallax(ds, tmp, a, cam, name, extra):
    out = os.path.join(tmp, name)
    t0 = time.perf_counter()
    subprocess.run([BIN, "reconstruct", os.path.join(ds, "images"), "-o", out, *cam, "--threads", str(a.threads),
                    *extra], check=True, capture_output=True)
    total = time.perf_counter() - t0
    s = json.load(open(os.path.join(out, "summary.json")))
    st = s["time_s"]
    r = evaluate(os.path.join(out, "sparse", "0"), os.path.join(ds, "gt"))
    return r, (total, st["features"], st["matching"], st["mapping"]), s["num_points"], s.get("mean_track_length")


def colmap(ds, tmp, a, fx, fy, cx, cy):
    stats = {}
    r, times = run_colmap(ds, tmp, a, fx, fy, cx, cy, matcher="sequential", stats=stats)
    return r, times, stats.get("points", 0), stats.get("mean_track_length")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--uncalibrated", action="store_true", help="no intrinsics given to any system")
    a = ap.parse_args()
    a.cameras = "single"  # run_colmap's camera mode
    with tempfile.TemporaryDirectory() as tmp:
        ds = os.path.abspath(a.dataset)
        if os.path.exists(os.path.join(ds, "poses_00_first5.txt")):
            kitti_layout(ds, os.path.join(tmp, "set"))
            ds = os.path.join(tmp, "set")
        k = [float(v) for v in open(os.path.join(ds, "K.txt")).read().split()]
        fx, fy, cx, cy = k[0], k[4], k[2] + 0.5, k[5] + 0.5
        cam = [] if a.uncalibrated else ["--camera", f"PINHOLE:{fx},{fy},{cx},{cy}"]
        rows = [("Parallax, SIFT", parallax(ds, tmp, a, cam, "sift", [])),
                ("Parallax, --video", parallax(ds, tmp, a, cam, "video", ["--video"])),
                ("Parallax, --video, no keyframes",
                 parallax(ds, tmp, a, cam, "tracks", ["--video", "--video-keyframe-overlap", "0"])),
                ("COLMAP, sequential", colmap(ds, tmp, a, fx, fy, cx, cy))]
    setting = "no intrinsics given" if a.uncalibrated else "known intrinsics"
    print(f"# {a.dataset}, {a.threads} threads, {setting}; COLMAP {pycolmap.__version__} CPU")
    print("| system | total s | features s | matching s | mapping s | registered | mean centre error mm "
          "| mean rotation error deg | mean reprojection px | points | mean track length |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, (r, st, points, tl) in rows:
        num = lambda v, fmt: "-" if v is None else format(v, fmt)
        print(f"| {name} | {st[0]:.1f} | {st[1]:.1f} | {st[2]:.1f} | {st[3]:.1f} | {r[0]}/{r[1]} | {r[2] * 1e3:.2f} "
              f"| {r[4]:.3f} | {num(r[3], '.3f')} | {points} | {num(tl, '.1f')} |")
    base = rows[-1][1][1][0]
    print("time ratios to COLMAP: " + ", ".join(f"{name} {st[0] / base:.3f}" for name, (_, st, _, _) in rows[:-1]))


if __name__ == "__main__":
    main()
