#!/usr/bin/env python3
"""A rendered set made to look more like real video: motion blur, sensor noise and
JPEG compression, for what the tracker (`reconstruct --video`) and SIFT lose on
frames that are not clean renders.

Reads a Strecha-style folder (`images/`, `gt/`, `K.txt`, as `parallax demo --views
N` writes) and writes the same layout to OUT, each frame:

- blurred along a line `--blur PX` long (default 4), turning by 0.3 rad from frame to
  frame, as a hand-held camera's motion does;
- with its exposure scaled by `exp(E sin(0.7 k))` at frame `k` for `--exposure E`
  (default 0: none; 0.2 changes it by up to 14 % from one frame to the next, as an
  auto-exposure hunting does);
- with Gaussian noise of `--noise` grey levels (default 3) per channel;
- compressed as a JPEG of quality `--jpeg` (default 80) and decoded again, kept under
  its original name (the ground truth names the frames).

The noise is drawn from `--seed` (default 1), so a set is the same on every run.

Usage: bench/.venv/bin/python bench/degrade_frames.py SRC OUT [--blur 4] [--exposure 0] [--noise 3] [--jpeg 80]
"""
import argparse
import os
import shutil

import cv2
import numpy as np


def motion_kernel(length, angle):
    """A normalised line kernel `length` pixels long at `angle` (radians)."""
    size = 2 * int(np.ceil(length / 2)) + 3
    ker = np.zeros((size, size), np.float32)
    c = size // 2
    for t in np.linspace(-length / 2, length / 2, 8 * size):
        ker[int(round(c + t * np.sin(angle))), int(round(c + t * np.cos(angle)))] += 1
    return ker / ker.sum()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src")
    ap.add_argument("out")
    ap.add_argument("--blur", type=float, default=4.0, help="motion blur length in pixels (0: none)")
    ap.add_argument("--exposure", type=float, default=0.0, help="log-exposure amplitude (0: constant)")
    ap.add_argument("--noise", type=float, default=3.0, help="noise standard deviation in grey levels")
    ap.add_argument("--jpeg", type=int, default=80, help="JPEG quality (100: near lossless)")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    os.makedirs(os.path.join(a.out, "images"), exist_ok=True)
    shutil.copytree(os.path.join(a.src, "gt"), os.path.join(a.out, "gt"), dirs_exist_ok=True)
    shutil.copy(os.path.join(a.src, "K.txt"), os.path.join(a.out, "K.txt"))
    rng = np.random.default_rng(a.seed)
    names = sorted(os.listdir(os.path.join(a.src, "images")))
    for k, name in enumerate(names):
        img = cv2.imread(os.path.join(a.src, "images", name), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"{name}: not an image")
        img = img.astype(np.float32)
        if a.blur > 0:
            img = cv2.filter2D(img, -1, motion_kernel(a.blur, 0.3 * k), borderType=cv2.BORDER_REFLECT)
        img *= np.exp(a.exposure * np.sin(0.7 * k))
        img = np.clip(img + rng.normal(0.0, a.noise, img.shape), 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, a.jpeg])
        if not ok:
            raise SystemExit(f"{name}: JPEG encoding failed")
        cv2.imwrite(os.path.join(a.out, "images", name), cv2.imdecode(buf, cv2.IMREAD_COLOR))
    print(f"{a.out}: {len(names)} frames, blur {a.blur} px, exposure {a.exposure}, noise {a.noise}, JPEG quality {a.jpeg}")


if __name__ == "__main__":
    main()
