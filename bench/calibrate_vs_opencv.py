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

With `--synthetic`, boards are rendered instead through a known camera (640x480,
f 600, principal point 3.5 / -2.5 px off the centre, k1 -0.25, k2 0.08, p1 0.001,
p2 -0.0005; 12 tilted views, 3x3 supersampled) with blur and noise, and both
systems are scored against the truth: the corners' RMS distance from the true
projections, the intrinsics' errors, and the RMS distance between the estimated and
the true camera's pixels for rays over the image less a 5 % margin.

Usage: bench/.venv/bin/python bench/calibrate_vs_opencv.py [DIR] [--board 9x6] [--square 0.025] [--threads 2]
       bench/.venv/bin/python bench/calibrate_vs_opencv.py --synthetic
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


TRUE_DIST = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])


def true_camera(w=640, h=480, f=600.0):
    return np.array([[f, 0, w / 2 + 3.5], [0, f * 1.002, h / 2 - 2.5], [0, 0, 1]])


def synthetic_views(n=12):
    """(rvec, tvec) of each view of a 10x7-square board of 25 mm, inner corner (0, 0)
    at the board frame's origin."""
    centre = np.array([0.1, 0.0625, 0.0])
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        rvec = np.array([0.45 * np.cos(a), 0.45 * np.sin(a), 0.2 * np.sin(2 * a)])
        R, _ = cv2.Rodrigues(rvec)
        z = 0.42 + 0.05 * (k % 3)
        off = np.array([0.06 * np.cos(2 * a), 0.045 * np.sin(2 * a), z]) if k % 4 else np.array([0, 0, z])
        out.append((rvec, off - R @ centre))
    return out


def render(K, dist, rvec, tvec, w, h, blur, noise, rng, sq=0.025, ss=3):
    """The board through the camera: each pixel's sub-samples undistorted, their
    rays cut with the board's plane (10 x 7 squares with a white margin of one, on
    grey)."""
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    R, _ = cv2.Rodrigues(rvec)
    acc = np.zeros((h, w))
    for oy in offs:
        for ox in offs:
            pts = np.stack([xs + ox, ys + oy], -1).reshape(-1, 1, 2).astype(np.float64)
            n = cv2.undistortPoints(pts, K, dist).reshape(-1, 2)
            rt = R.T @ np.concatenate([n, np.ones((len(n), 1))], 1).T
            ct = -(R.T @ tvec)
            s = -ct[2] / rt[2]
            X = ct[:, None] + rt * s
            u, v = X[0] / sq + 2, X[1] / sq + 2  # squares; the inner corners at u, v = 2..10, 2..7
            board = (s > 0) & (u >= 0) & (v >= 0) & (u < 12) & (v < 9)
            inner = board & (u >= 1) & (v >= 1) & (u < 11) & (v < 8)
            val = np.full(len(u), 120.0)
            val[board] = 230
            val[inner & (((np.floor(u) + np.floor(v)) % 2) == 1)] = 25
            acc += val.reshape(h, w)
    img = acc / ss / ss
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)


def synthetic(threads):
    w, h = 640, 480
    K0 = true_camera()
    objp = np.zeros((54, 3), np.float32)
    objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.025
    xs, ys = np.meshgrid(np.linspace(32, 608, 19), np.linspace(24, 456, 13))
    grid = np.stack([xs, ys], -1).reshape(-1, 1, 2)
    rays = cv2.undistortPoints(grid, K0, TRUE_DIST).reshape(-1, 2)
    rays3 = np.concatenate([rays, np.ones((len(rays), 1))], 1)

    def gap(K, d):
        p, _ = cv2.projectPoints(rays3, np.zeros(3), np.zeros(3), K, np.ravel(d)[:5])
        return float(np.sqrt((np.linalg.norm(p.reshape(-1, 2) - grid.reshape(-1, 2), axis=1) ** 2).mean()))

    print("| set | system | boards | corner error RMS px | RMS px | fx error | cx error | cy error | mapping gap RMS px |")
    print("|---|---|---|---|---|---|---|---|---|")
    views = synthetic_views()
    for name, blur, noise in (("clean", 0.0, 1.0), ("blur 1.5", 1.5, 2.0), ("blur 2.5", 2.5, 2.0),
                              ("blur 3.5", 3.5, 2.0), ("noise 8", 0.7, 8.0)):
        rng = np.random.default_rng(0)
        with tempfile.TemporaryDirectory() as tmp:
            truth = {}
            for k, (rv, tv) in enumerate(views):
                cv2.imwrite(os.path.join(tmp, f"{k:02d}.png"), render(K0, TRUE_DIST, rv, tv, w, h, blur, noise, rng))
                p, _ = cv2.projectPoints(objp.astype(np.float64), rv, tv, K0, TRUE_DIST)
                truth[f"{k:02d}.png"] = p.reshape(-1, 2)
            js = os.path.join(tmp, "c.json")
            r = subprocess.run([BIN, "calibrate", tmp, "--board", "9x6", "--square", "0.025", "-o",
                                os.path.join(tmp, "c.yml"), "--json", js, "--threads", str(threads)],
                               capture_output=True, text=True)
            rows = []
            if r.returncode == 0:
                j = json.load(open(js))
                p = j["camera"]["params"]
                K = np.array([[p[0], 0, p[2] - 0.5], [0, p[1], p[3] - 0.5], [0, 0, 1]])
                corners = {v["name"]: np.array(v["corners"]) - 0.5 for v in j["views"]}
                rows.append(("Parallax", corners, j["rms_px"], K, p[4:9]))
            else:
                rows.append(("Parallax", {}, float("nan"), None, None))
            corners = {}
            for n in truth:
                g = cv2.imread(os.path.join(tmp, n), 0)
                ok, c = cv2.findChessboardCorners(g, (9, 6))
                if ok:
                    corners[n] = cv2.cornerSubPix(g, c, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)).reshape(-1, 2)
            if len(corners) >= 3:
                names = sorted(corners)
                rms, K, d, _, _ = cv2.calibrateCamera([objp] * len(names), [corners[n].reshape(-1, 1, 2) for n in names],
                                                      (w, h), None, None)
                rows.append(("OpenCV", corners, rms, K, np.ravel(d)))
            else:
                rows.append(("OpenCV", corners, float("nan"), None, None))
        for system, corners, rms, K, d in rows:
            if K is None:
                print(f"| {name} | {system} | {len(corners)}/12 | — | — | — | — | — | — |")
                continue
            e = np.concatenate([np.linalg.norm(c[:, None] - truth[n][None], axis=2).min(axis=1) for n, c in corners.items()])
            print(f"| {name} | {system} | {len(corners)}/12 | {np.sqrt((e ** 2).mean()):.4f} | {rms:.3f} | "
                  f"{K[0, 0] - K0[0, 0]:+.2f} | {K[0, 2] - K0[0, 2]:+.2f} | {K[1, 2] - K0[1, 2]:+.2f} | {gap(K, d):.3f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir", nargs="?", default=DATA)
    ap.add_argument("--board", default="9x6")
    ap.add_argument("--square", type=float, default=0.025)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--synthetic", action="store_true", help="boards rendered through a known camera")
    a = ap.parse_args()
    if a.synthetic:
        synthetic(a.threads)
        return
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
