#!/usr/bin/env python3
"""A photographed texture laid flat on the ground and seen from above, as a drone
surveys it: a set of images with known cameras, for what a reconstruction without
intrinsics reports there.

Twelve views of 1024x768 px (focal 900 px, principal point 7 px right of and 5 px
above the centre) from 1.6 m over a 3.1 x 4.1 m texture (two Strecha photos from
`../shared`, halved by a Gaussian pyramid step to two millimetres per texel, so that
each view samples it at 0.9 texels per pixel and does not alias), three rows of four,
each view turned about the vertical by a random heading (0.3 rad standard deviation):

- `nadir`: every view looks straight down. Parallel optical axes over a plane fix
  neither the focal (it trades with the height) nor the principal point (it trades
  with the positions); a run without intrinsics must say so.
- `oblique`: each view tilted up to 20 degrees about both horizontal axes, which
  fixes both (Triggs 1998, autocalibration from planar scenes).

`--focal PX` renders through another focal (default 900), the heights scaled with it
so that the views cover the same ground (a telephoto from further up); `--tilt DEG`
sets the oblique views' largest tilt (default 20). `--k1 K` renders through radial
distortion (SIMPLE_RADIAL: a point at normalised radius r is drawn at r (1 + K r²)).
`--texel-mm 1` renders from the full-size photos instead (one millimetre per texel:
1.8 texels per pixel, sampled bilinearly without a prefilter, which aliases; the
sets of session 26). `--exif MM` writes JPEGs with an
EXIF block (make "Acme", model "Drone 1", `FocalLengthIn35mmFilm` MM) instead of PNGs. Writes `OUT/images`, `OUT/gt/*.camera`
(Strecha format, for `../shared/tools/eval_sfm.py`) and `OUT/K.txt`.

Usage: bench/.venv/bin/python bench/plane_survey.py OUT --mode nadir|oblique [--focal PX] [--tilt DEG] [--k1 K] [--exif MM] [--texel-mm 1|2]
"""
import argparse
import os

import cv2
import numpy as np

SHARED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data", "strecha")


def rotation(axis, angle):
    """Rotation by `angle` about the unit `axis` (Rodrigues)."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    return np.array([
        [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
        [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
        [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
    ])


def distort(img, k, k1):
    """`img` as seen through SIMPLE_RADIAL distortion `k1`: each output pixel samples
    the undistorted render where its normalised position, undistorted by fixed-point
    iteration, falls (pixel centres at integers, as `k` has them)."""
    h, w = img.shape[:2]
    xd, yd = np.meshgrid((np.arange(w) - k[0, 2]) / k[0, 0], (np.arange(h) - k[1, 2]) / k[1, 1])
    xu, yu = xd.copy(), yd.copy()
    for _ in range(50):
        s = 1.0 + k1 * (xu * xu + yu * yu)
        xu, yu = xd / s, yd / s
    mx = (xu * k[0, 0] + k[0, 2]).astype(np.float32)
    my = (yu * k[1, 1] + k[1, 2]).astype(np.float32)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderValue=(0, 0, 0))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--mode", choices=["nadir", "oblique"], required=True)
    ap.add_argument("--focal", type=float, default=900.0, help="focal length in pixels")
    ap.add_argument("--tilt", type=float, default=20.0, help="largest tilt of the oblique views, degrees")
    ap.add_argument("--k1", type=float, default=0.0, help="radial distortion of the renders (SIMPLE_RADIAL)")
    ap.add_argument("--exif", type=int, default=None, help="FocalLengthIn35mmFilm to write (JPEG)")
    ap.add_argument("--texel-mm", type=int, choices=[1, 2], default=2,
                    help="texture resolution: 2 (default) halves the photos by a pyramid step")
    a = ap.parse_args()
    tex = np.concatenate([
        cv2.imread(os.path.join(SHARED, "fountain-P11", "images", "0005.jpg")),
        cv2.imread(os.path.join(SHARED, "Herz-Jesus-P8", "images", "0003.jpg")),
    ], axis=0)
    if a.texel_mm == 2:
        # Gaussian prefilter and half sampling: the views then sample the texture at
        # 0.9 texels per pixel. Bilinear sampling of the full-size photos at 1.8 texels
        # per pixel aliases, and the aliasing is a systematic error that moved a
        # near-critical survey's focal by 35 % at a formal 1.3 %.
        tex = cv2.pyrDown(tex)
    w, h, f = 1024, 768, a.focal
    # Pixel centres at integer coordinates, as the Strecha files have them.
    k = np.array([[f, 0, w / 2 - 0.5 + 7], [0, f, h / 2 - 0.5 - 5], [0, 0, 1]])
    os.makedirs(os.path.join(a.out, "images"), exist_ok=True)
    os.makedirs(os.path.join(a.out, "gt"), exist_ok=True)
    rng = np.random.default_rng(1)
    # World to texel on the plane z = 0 (texel centres at integers: the pyramid step
    # puts texel j at the full-size photo's 2 j + 0.5, a shift of the texture on the
    # ground that moves no camera relative to it).
    texel_from_world = np.diag([1000.0 / a.texel_mm, 1000.0 / a.texel_mm, 1.0])
    for i in range(12):
        row, col = divmod(i, 4)
        height = (1.6 + 0.05 * rng.standard_normal()) * f / 900.0
        centre = np.array([0.9 + 0.75 * col, 0.9 + 0.6 * row, height])
        # Looking down: camera x = world x, camera y = -world y, camera z = -world z.
        down = np.diag([1.0, -1.0, -1.0])
        heading = rotation((0, 0, 1), 0.3 * rng.standard_normal())
        if a.mode == "oblique":
            tilt = rotation((1, 0, 0), np.deg2rad(a.tilt) * rng.uniform(-1, 1)) @ rotation(
                (0, 1, 0), np.deg2rad(a.tilt) * rng.uniform(-1, 1))
        else:
            tilt = np.eye(3)
        cam_from_world = down @ heading.T @ tilt.T
        t = -cam_from_world @ centre
        image_from_world = k @ np.column_stack([cam_from_world[:, 0], cam_from_world[:, 1], t])
        image_from_texel = image_from_world @ np.linalg.inv(texel_from_world)
        img = cv2.warpPerspective(tex, image_from_texel, (w, h), flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
        if a.k1:
            img = distort(img, k, a.k1)
        name = f"{i:04d}." + ("jpg" if a.exif else "png")
        path = os.path.join(a.out, "images", name)
        if a.exif:
            import piexif
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 97])
            assert ok
            exif = piexif.dump({
                "0th": {piexif.ImageIFD.Make: b"Acme", piexif.ImageIFD.Model: b"Drone 1"},
                "Exif": {piexif.ExifIFD.FocalLengthIn35mmFilm: a.exif},
            })
            with open(path, "wb") as fh:
                fh.write(buf.tobytes())
            piexif.insert(exif, path)
        else:
            cv2.imwrite(path, img)
        with open(os.path.join(a.out, "gt", name + ".camera"), "w") as fh:
            for r in k:
                fh.write(" ".join(f"{v:.17g}" for v in r) + "\n")
            fh.write(f"{a.k1:.17g} 0 0\n")
            for r in cam_from_world.T:
                fh.write(" ".join(f"{v:.17g}" for v in r) + "\n")
            fh.write(" ".join(f"{v:.17g}" for v in centre) + "\n")
            fh.write(f"{w} {h}\n")
    np.savetxt(os.path.join(a.out, "K.txt"), k)
    print(f"{a.out}: 12 views ({a.mode}{', EXIF ' + str(a.exif) + ' mm' if a.exif else ''})")


if __name__ == "__main__":
    main()
