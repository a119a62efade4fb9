#!/usr/bin/env python3
"""2D point tracking through a video, Parallax (`parallax track`) vs OpenCV's KLT
(goodFeaturesToTrack + calcOpticalFlowPyrLK with a forward-backward check and a
RANSAC fundamental-matrix check between consecutive frames, replenished like ours),
on frames with known motion: a real photograph (the graffiti wall, ../shared/data/
graffiti/graf1.png) seen through a smooth path of homographies (turning, zooming,
panning, tilting), with sensor noise. Every observation of every track is scored
against where the homographies put the track's first observation.

Prints per tracker: frames per second (wall, same thread count), tracks,
observations, mean track length, and the error's median and 95th percentile by the
age of the observation (frames since the track began).

Usage: bench/.venv/bin/python bench/tracking_vs_opencv.py [--frames 120] [--threads 2] [--noise 1.5]
"""
import argparse, os, subprocess, tempfile, time
import numpy as np
import cv2

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
GRAF = os.path.join(ROOT, "..", "shared", "data", "graffiti", "graf1.png")
W, H = 640, 480


def path_homography(k, n):
    """Frame k's homography from the photo to the frame (OpenCV pixel convention)."""
    t = k / max(n - 1, 1)
    a = np.deg2rad(25 * t)                     # turn about the optical axis
    s = 1.0 + 0.35 * t                         # zoom in
    tx, ty = 60 * np.sin(2 * np.pi * t), 40 * t  # pan
    px = 2.5e-4 * np.sin(np.pi * t)            # tilt (perspective)
    c = np.array([400.0, 320.0])               # photo centre
    R = np.array([[s * np.cos(a), -s * np.sin(a), 0], [s * np.sin(a), s * np.cos(a), 0], [0, 0, 1]])
    T1 = np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, 1]])
    P = np.array([[1, 0, 0], [0, 1, 0], [px, 0, 1]])
    T2 = np.array([[1, 0, W / 2 + tx], [0, 1, H / 2 + ty], [0, 0, 1]])
    return T2 @ P @ R @ T1


def render(folder, n, noise, seed=0):
    photo = cv2.imread(GRAF, cv2.IMREAD_GRAYSCALE).astype(np.float32)
    rng = np.random.default_rng(seed)
    hs = []
    for k in range(n):
        Hk = path_homography(k, n)
        img = cv2.warpPerspective(photo, Hk, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(os.path.join(folder, f"frame_{k:04d}.png"), img)
        hs.append(Hk)
    return hs


def opencv_tracks(folder, n, max_tracks, threads):
    """The usual KLT loop; observations as (frame, track, x, y), OpenCV's convention."""
    cv2.setNumThreads(threads)
    names = sorted(os.listdir(folder))
    min_dist = max(3.0, 0.5 * np.sqrt(W * H / max_tracks))
    lk = dict(winSize=(15, 15), maxLevel=4, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    obs, next_id = [], 0
    prev, pts, ids = None, np.zeros((0, 1, 2), np.float32), np.zeros(0, int)
    t0 = time.perf_counter()
    for k, name in enumerate(names):
        img = cv2.imread(os.path.join(folder, name), cv2.IMREAD_GRAYSCALE)
        if prev is not None and len(pts):
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, img, pts, None, **lk)
            back, st2, _ = cv2.calcOpticalFlowPyrLK(img, prev, nxt, None, **lk)
            fb = np.linalg.norm((back - pts).reshape(-1, 2), axis=1)
            good = (st.ravel() == 1) & (st2.ravel() == 1) & (fb <= 0.5)
            inside = (nxt[:, 0, 0] >= 7) & (nxt[:, 0, 1] >= 7) & (nxt[:, 0, 0] <= W - 8) & (nxt[:, 0, 1] <= H - 8)
            good &= inside
            if good.sum() >= 15:
                _, mask = cv2.findFundamentalMat(pts[good], nxt[good], cv2.FM_RANSAC, 1.0, 0.9999)
                if mask is not None:
                    idx = np.flatnonzero(good)
                    good[idx[mask.ravel() == 0]] = False
            pts, ids = nxt[good], ids[good]
        if len(pts) < 0.95 * max_tracks:
            mask = np.full(img.shape, 255, np.uint8)
            for p in pts.reshape(-1, 2):
                cv2.circle(mask, (int(p[0]), int(p[1])), int(min_dist), 0, -1)
            new = cv2.goodFeaturesToTrack(img, max_tracks - len(pts), 0.001, min_dist, mask=mask, blockSize=5)
            if new is not None:
                new = cv2.cornerSubPix(img, new.astype(np.float32), (3, 3), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
                pts = np.concatenate([pts, new.astype(np.float32)])
                ids = np.concatenate([ids, np.arange(next_id, next_id + len(new))])
                next_id += len(new)
        obs += [(k, int(i), float(p[0]), float(p[1])) for i, p in zip(ids, pts.reshape(-1, 2))]
        prev = img
    return obs, time.perf_counter() - t0


def parallax_tracks(folder, out, max_tracks, threads, extra=()):
    t0 = time.perf_counter()
    subprocess.run([BIN, "track", folder, "-o", out, "--max-tracks", str(max_tracks), "--threads", str(threads),
                    *extra], check=True, capture_output=True)
    t = time.perf_counter() - t0
    index = {name: k for k, name in enumerate(sorted(os.listdir(folder)))}
    obs = []
    for line in open(out).readlines()[1:]:
        f, i, x, y = line.strip().split(",")
        obs.append((index[f], int(i), float(x) - 0.5, float(y) - 0.5))  # to OpenCV's convention
    return obs, t


def score(obs, hs):
    first = {}
    for k, i, x, y in obs:
        if i not in first or k < first[i][0]:
            first[i] = (k, np.array([x, y, 1.0]))
    errs = {}
    for k, i, x, y in obs:
        b, xb = first[i]
        if k == b:
            continue
        p = hs[k] @ np.linalg.inv(hs[b]) @ xb
        e = np.hypot(p[0] / p[2] - x, p[1] / p[2] - y)
        errs.setdefault(min((k - b) // 10, 5), []).append(e)
    lengths = {}
    for k, i, _, _ in obs:
        lengths[i] = lengths.get(i, 0) + 1
    return errs, len(lengths), len(obs), np.mean(list(lengths.values()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-tracks", type=int, default=2000)
    ap.add_argument("--noise", type=float, default=1.5, help="sensor noise, grey levels (sigma)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        frames = os.path.join(tmp, "frames"); os.makedirs(frames)
        hs = render(frames, a.frames, a.noise)
        runs = [("Parallax", *parallax_tracks(frames, os.path.join(tmp, "t.csv"), a.max_tracks, a.threads)),
                ("Parallax --no-anchor", *parallax_tracks(frames, os.path.join(tmp, "t2.csv"), a.max_tracks, a.threads,
                                                          ["--no-anchor"])),
                ("OpenCV " + cv2.__version__, *opencv_tracks(frames, a.frames, a.max_tracks, a.threads))]
    print(f"# {a.frames} frames {W}x{H} of graf1.png under a path of homographies, noise {a.noise} grey levels, "
          f"{a.threads} threads, at most {a.max_tracks} tracks")
    ages = ["1-9", "10-19", "20-29", "30-39", "40-49", "50+"]
    print("| tracker | frames/s | tracks | observations | mean track length | "
          + " | ".join(f"error px, age {g} (median / 95 %)" for g in ages) + " |")
    print("|---" * (5 + len(ages)) + "|")
    for name, obs, t in runs:
        errs, tracks, n, mean_len = score(obs, hs)
        cells = []
        for g in range(len(ages)):
            v = np.array(errs.get(g, []))
            cells.append(f"{np.median(v):.3f} / {np.percentile(v, 95):.3f}" if len(v) else "-")
        print(f"| {name} | {a.frames / t:.1f} | {tracks} | {n} | {mean_len:.1f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
