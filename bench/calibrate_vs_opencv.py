#!/usr/bin/env python3
"""`parallax calibrate` against OpenCV's chessboard calibration, side by side on one
folder of chessboard photos (default: OpenCV's own samples in
../shared/data/opencv-chessboard, 9x6 inner corners of 25 mm squares).

OpenCV: findChessboardCorners, cornerSubPix (11x11 window, as its calibration
sample), calibrateCamera with its default five distortion terms. Parallax:
`parallax calibrate --board 9x6 --square 0.025 --json` (FULL_OPENCV with k4..k6 held,
the same model). Then two cross rows separate the corners from the solver:
OpenCV's calibrateCamera on Parallax's corners, and on OpenCV's own corners less
those more than 0.5 px from Parallax's. Principal points are printed in OpenCV's
convention (pixel centres at integers). Times are the best of three runs each,
decoding included.

Usage: bench/.venv/bin/python bench/calibrate_vs_opencv.py [DIR] [--board 9x6] [--square 0.025] [--threads 2]
"""
import argparse, glob, json, os, subprocess, tempfile, time

import cv2
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
DATA = os.path.join(ROOT, "..", "shared", "data", "opencv-chessboard")


def row(name, found, rms, K, d, secs):
    d = list(np.ravel(d)) + [0.0] * 5
    t = f"{secs:.3f}" if secs is not None else "—"
    return (f"| {name} | {found} | {rms:.3f} | {K[0][0]:.2f} | {K[1][1]:.2f} | {K[0][2]:.2f} | {K[1][2]:.2f} | "
            + " | ".join(f"{x:.4f}" for x in d[:5]) + f" | {t} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir", nargs="?", default=DATA)
    ap.add_argument("--board", default="9x6")
    ap.add_argument("--square", type=float, default=0.025)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    cols, rows = map(int, a.board.lower().split("x"))
    imgs = sorted(p for p in glob.glob(os.path.join(a.dir, "*")) if os.path.splitext(p)[1].lower() in (".jpg", ".jpeg", ".png"))
    objp = np.zeros((cols * rows, 3), np.float32)
    objp[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * a.square
    size = cv2.imread(imgs[0], 0).shape[::-1]

    def opencv():
        corners = {}
        for f in imgs:
            g = cv2.imread(f, 0)
            ok, c = cv2.findChessboardCorners(g, (cols, rows))
            if ok:
                c = cv2.cornerSubPix(g, c, (11, 11), (-1, -1),
                                     (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01))
                corners[os.path.basename(f)] = c.reshape(-1, 2)
        names = sorted(corners)
        rms, K, d, _, _ = cv2.calibrateCamera([objp] * len(names), [corners[n].reshape(-1, 1, 2) for n in names],
                                              size, None, None)
        return corners, rms, K, d

    cv2.setNumThreads(a.threads)
    best = None
    for _ in range(3):
        t = time.perf_counter()
        cv = opencv()
        dt = time.perf_counter() - t
        best = dt if best is None else min(best, dt)
    cv_corners, cv_rms, cv_K, cv_d = cv
    cv_time = best

    with tempfile.TemporaryDirectory() as tmp:
        yml, js = os.path.join(tmp, "calib.yml"), os.path.join(tmp, "calib.json")
        best = None
        for _ in range(3):
            t = time.perf_counter()
            subprocess.run([BIN, "calibrate", a.dir, "--board", a.board, "--square", str(a.square), "-o", yml,
                            "--json", js, "--threads", str(a.threads)], check=True, capture_output=True)
            dt = time.perf_counter() - t
            best = dt if best is None else min(best, dt)
        j = json.load(open(js))
    p = j["camera"]["params"]
    px_K = [[p[0], 0, p[2] - 0.5], [0, p[1], p[3] - 0.5]]
    px_corners = {v["name"]: np.array(v["corners"]) - 0.5 for v in j["views"]}

    print(f"# {a.dir}: {len(imgs)} photos {size[0]}x{size[1]}, board {a.board}, {a.threads} threads")
    print("| system | boards found | RMS px | fx | fy | cx | cy | k1 | k2 | p1 | p2 | k3 | time s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    print(row("Parallax", f"{len(j['views'])}/{len(imgs)}", j["rms_px"], px_K, [p[4], p[5], p[6], p[7], p[8]], best))
    print(row("OpenCV", f"{len(cv_corners)}/{len(imgs)}", cv_rms, cv_K, cv_d, cv_time))
    common = sorted(set(px_corners) & set(cv_corners))
    rms, K, d, _, _ = cv2.calibrateCamera([objp] * len(common),
                                          [px_corners[n].astype(np.float32).reshape(-1, 1, 2) for n in common],
                                          size, None, None)
    print(row("OpenCV's solver on Parallax's corners", len(common), rms, K, d, None))
    # OpenCV's corners matched to Parallax's by nearest; those within 0.5 px kept.
    kept_obj, kept_img, dists = [], [], []
    for n in common:
        c, q = cv_corners[n], px_corners[n]
        dd = np.linalg.norm(c[:, None, :] - q[None, :, :], axis=2).min(axis=1)
        dists.append(dd)
        keep = dd < 0.5
        kept_obj.append(objp[keep])
        kept_img.append(c[keep].astype(np.float32).reshape(-1, 1, 2))
    rms, K, d, _, _ = cv2.calibrateCamera(kept_obj, kept_img, size, None, None)
    print(row("OpenCV's corners within 0.5 px of Parallax's", sum(len(o) for o in kept_obj), rms, K, d, None))
    dd = np.concatenate(dists)
    print()
    print(f"Corners, OpenCV's against Parallax's: median {np.median(dd):.3f} px, "
          f"{int((dd > 0.5).sum())} of {len(dd)} more than 0.5 px apart, the farthest {dd.max():.2f} px "
          f"({', '.join(f'{n} {x.max():.2f}' for n, x in zip(common, dists) if x.max() > 0.5)}).")
    print(f"Time ratio Parallax / OpenCV: {best / cv_time:.2f}")


if __name__ == "__main__":
    main()
