#!/usr/bin/env python3
"""Photos unlike the shared sets, made from them with known truth: the Strecha
quarter-size sets cropped off-centre (the principal point far from the image
centre, as in a cropped photo) or warped through a known lens distortion (radial
barrel distortion, an equidistant fisheye mapping), or every other photo resized
(two cameras of different sizes in one folder). Each variant is written to a
temporary folder laid out like the sets (images/, gt/ with the principal point
moved by the crop, K.txt), reconstructed by Parallax without intrinsics, and
scored by ../shared/tools/eval_sfm.py; optionally also by COLMAP without
intrinsics (`--colmap`, pycolmap) and by a second Parallax binary (`--before`,
e.g. an older build, for a side-by-side of a change).

The warps sample the original photo at the undistorted position of each output
pixel (bicubic), with K as given (pixel centres at integers), so the truth is the
set's K with the distortion below:

  radial k1[,k2]: x_d = x_u (1 + k1 r^2 + k2 r^4) in normalised coordinates
  fisheye:        r_d = atan(r_u) (equidistant, the OPENCV_FISHEYE model with k = 0)
  opencv5 k1 k2 p1 p2 k3: OpenCV's five-term distortion (FULL_OPENCV with k4..k6 = 0);
                  the set also gets calib.yml, its truth as an OpenCV calibration file,
                  and is reconstructed a second time with `--camera calib.yml`
  resize s [all]: odd-numbered (or all) photos resized by s (INTER_AREA) to round(s w) x round(s h),
                  their K scaled per axis (c' = (c + 0.5) s' - 0.5), so that a size
                  whose rounding changes the aspect ratio gives fy/fx != 1
  zoom s [k]:     odd-numbered photos (or photo k alone) cut to their central s w x s h and enlarged back to
                  w x h (bicubic, about the image centre (w - 1) / 2, (h - 1) / 2), as a
                  zoom turned by 1 / s: one size, two focal lengths, no EXIF; their K
                  is f / s with the principal point scaled about that centre
  resize-exif s F: as resize s, and the even-numbered photos (kept at their size, their
                  JPEG bytes unchanged) get an EXIF block with FocalLengthIn35mmFilm F
                  (piexif): one camera with a focal prior, one without

Prints per variant: principal-point offset from the image centre, registered
images, the camera model chosen and its distortion, mean centre error (mm),
rotation error (deg), focal error (%), principal point error (px). For the models
eval_sfm.py does not read (the fisheye ones) the focal and principal point are
compared with K.txt here.

Usage: bench/.venv/bin/python bench/altered_photos.py [--threads 2] [--colmap]
       [--before PATH/TO/parallax] [--full] [--only NAME,NAME]
"""
import argparse, glob, json, os, subprocess, sys, tempfile

import cv2
import numpy as np
import piexif

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from small_sets import colmap_row  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
DATA = os.path.join(ROOT, "..", "shared", "data")
EVAL = os.path.join(ROOT, "..", "shared", "tools", "eval_sfm.py")

QF, QH = "strecha-quarter/fountain-P11", "strecha-quarter/Herz-Jesus-P8"
# COLMAP's models with two focal lengths (fx, fy, cx, cy, then the distortion).
TWO_FOCALS = ("PINHOLE", "OPENCV", "OPENCV_FISHEYE", "FULL_OPENCV", "FOV")
# name, set, ("crop", x0, y0, w, h) | ("radial", k1, k2) | ("fisheye",)
VARIANTS = [
    ("qf-crop-a", QF, ("crop", 0, 0, 640, 448)),
    ("qf-crop-b", QF, ("crop", 192, 0, 576, 512)),
    ("qh-crop-a", QH, ("crop", 128, 64, 640, 448)),
    ("qh-crop-b", QH, ("crop", 0, 96, 576, 416)),
    ("qf-radial-0.12", QF, ("radial", -0.12, 0.0)),
    ("qh-radial-0.12", QH, ("radial", -0.12, 0.0)),
    ("qf-radial-0.25", QF, ("radial", -0.25, 0.05)),
    ("qf-fisheye", QF, ("fisheye",)),
    ("qh-fisheye", QH, ("fisheye",)),
    ("qf-resize-0.8", QF, ("resize", 0.8)),
    ("qh-resize-0.8", QH, ("resize", 0.8)),
    ("qh-resize-0.75", QH, ("resize", 0.75)),
    ("qf-half", QF, ("resize", 0.5, "all")),
    ("qf-zoom-0.8", QF, ("zoom", 0.8)),
    ("qh-zoom-0.8", QH, ("zoom", 0.8)),
    ("qf-zoom-0.94", QF, ("zoom", 0.94)),
    ("qh-zoom-0.94", QH, ("zoom", 0.94)),
    ("qf-zoom-0.94-one", QF, ("zoom", 0.94, 5)),
    ("qf-resize-0.8-exif", QF, ("resize-exif", 0.8, 32)),
    ("qh-resize-0.8-exif", QH, ("resize-exif", 0.8, 32)),
    # The lens of OpenCV's chessboard samples (left_intrinsics.yml), at this focal.
    ("qf-opencv5", QF, ("opencv5", -0.266, -0.0386, 0.00178, -0.00028, 0.238)),
    ("qh-opencv5", QH, ("opencv5", -0.266, -0.0386, 0.00178, -0.00028, 0.238)),
]
FULL = [
    ("f-crop", "strecha/fountain-P11", ("crop", 0, 0, 2304, 1536)),
    ("h-crop", "strecha/Herz-Jesus-P8", ("crop", 768, 512, 2304, 1536)),
]


def make(src, dst, how):
    """Writes the altered set; returns the principal point's offset from the centre."""
    K = np.loadtxt(os.path.join(src, "K.txt"))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for sub in ("images", "gt"):
        os.makedirs(os.path.join(dst, sub))
    Kn = K.copy()
    for path in sorted(glob.glob(os.path.join(src, "images", "*.jpg"))):
        name = os.path.basename(path)
        im = cv2.imread(path, cv2.IMREAD_COLOR)
        h, w = im.shape[:2]
        lines = open(os.path.join(src, "gt", name + ".camera")).read().split("\n")
        if how[0] == "crop":
            x0, y0, cw, ch = how[1:]
            out = im[y0:y0 + ch, x0:x0 + cw]
            Kn = K.copy()
            Kn[0, 2] -= x0
            Kn[1, 2] -= y0
            size = f"{cw} {ch}"
        elif how[0] in ("resize", "resize-exif"):
            out, Kn, size = im, K.copy(), f"{w} {h}"
            if (how[0] == "resize" and len(how) > 2) or int(os.path.splitext(name)[0]) % 2 == 1:
                nw, nh = round(w * how[1]), round(h * how[1])
                out = cv2.resize(im, (nw, nh), interpolation=cv2.INTER_AREA)
                sx, sy = nw / w, nh / h
                Kn[0, 0], Kn[1, 1] = fx * sx, fy * sy
                Kn[0, 2], Kn[1, 2] = (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5
                size = f"{nw} {nh}"
        elif how[0] == "zoom":
            out, Kn, size = im, K.copy(), f"{w} {h}"
            k = int(os.path.splitext(name)[0])
            if (k == how[2]) if len(how) > 2 else (k % 2 == 1):
                z, x0, y0 = 1 / how[1], (w - 1) / 2, (h - 1) / 2
                A = np.array([[z, 0, x0 * (1 - z)], [0, z, y0 * (1 - z)]])
                out = cv2.warpAffine(im, A, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
                Kn[0, 0], Kn[1, 1] = fx * z, fy * z
                Kn[0, 2], Kn[1, 2] = (cx - x0) * z + x0, (cy - y0) * z + y0
        else:
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            xd, yd = (u - cx) / fx, (v - cy) / fy
            if how[0] == "radial":
                k1, k2 = how[1:]
                xu, yu = xd.copy(), yd.copy()
                for _ in range(50):  # fixed point of x_u = x_d / (1 + k1 r_u^2 + k2 r_u^4)
                    r2 = xu * xu + yu * yu
                    s = 1 + k1 * r2 + k2 * r2 * r2
                    xu, yu = xd / s, yd / s
            elif how[0] == "opencv5":
                k1, k2, p1, p2, k3 = how[1:]
                xu, yu = xd.copy(), yd.copy()
                for _ in range(100):  # fixed point of x_u = (x_d - tangential(x_u)) / radial(x_u)
                    r2 = xu * xu + yu * yu
                    s = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
                    tx = 2 * p1 * xu * yu + p2 * (r2 + 2 * xu * xu)
                    ty = p1 * (r2 + 2 * yu * yu) + 2 * p2 * xu * yu
                    xu, yu = (xd - tx) / s, (yd - ty) / s
            else:
                rd = np.sqrt(xd * xd + yd * yd) + 1e-12
                s = np.tan(np.minimum(rd, 1.5)) / rd
                xu, yu = xd * s, yd * s
            out = cv2.remap(im, (xu * fx + cx).astype(np.float32), (yu * fy + cy).astype(np.float32),
                            cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT)
            size = f"{w} {h}"
        for i in range(3):
            lines[i] = " ".join(f"{x:.6f}" for x in Kn[i])
        last = max(i for i, l in enumerate(lines) if l.strip())
        lines[last] = size
        if how[0] == "resize-exif" and out is im:
            exif = piexif.dump({"0th": {piexif.ImageIFD.Make: b"Acme", piexif.ImageIFD.Model: b"Phone 1"},
                                "Exif": {piexif.ExifIFD.FocalLengthIn35mmFilm: how[2]}})
            out_name = name
            piexif.insert(exif, open(path, "rb").read(), os.path.join(dst, "images", name))
        else:
            out_name = os.path.splitext(name)[0] + ".png"
            cv2.imwrite(os.path.join(dst, "images", out_name), out)
        open(os.path.join(dst, "gt", out_name + ".camera"), "w").write("\n".join(lines))
    if how[0] in ("resize-exif", "zoom") or (how[0] == "resize" and len(how) == 2):  # the photos kept at their size
        Kn, out = K, im
    np.savetxt(os.path.join(dst, "K.txt"), Kn, fmt="%.6f")
    if how[0] == "opencv5":
        fs = cv2.FileStorage(os.path.join(dst, "calib.yml"), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", w)
        fs.write("image_height", h)
        fs.write("camera_matrix", K)
        fs.write("distortion_coefficients", np.array(how[1:], dtype=np.float64).reshape(5, 1))
        fs.release()
    oh, ow = out.shape[:2]
    return float(np.hypot(Kn[0, 2] - (ow / 2 - 0.5), Kn[1, 2] - (oh / 2 - 0.5)))


def parallax(binary, d, out, threads, extra=()):
    subprocess.run([binary, "reconstruct", os.path.join(d, "images"), "-o", out, "--threads", str(threads),
                    *extra], check=True, capture_output=True)
    s = json.load(open(os.path.join(out, "summary.json")))
    if not s["models"]:
        return "0", "-", *([float("nan")] * 4)
    j = json.loads(subprocess.run([sys.executable, EVAL, os.path.join(out, "sparse", "0"), os.path.join(d, "gt")],
                                  check=True, capture_output=True, text=True).stdout)
    cam = s["models"][0]["cameras"][0]
    extra = cam["params"][4:] if cam["model"] in TWO_FOCALS else cam["params"][3:]
    model = cam["model"] + ("" if not extra else " " + ", ".join(f"{k:.3f}" for k in extra))
    mean = lambda key: (j.get(key) or {}).get("mean", float("nan"))
    focal, pp = 100 * mean("focal_rel_error"), mean("principal_point_error_px")
    if np.isnan(focal):  # a model eval_sfm.py does not read (the fisheye ones): as it would
        K = np.loadtxt(os.path.join(d, "K.txt"))
        p = cam["params"]
        two = cam["model"] in TWO_FOCALS
        f, c = (p[:2], p[2:4]) if two else ([p[0], p[0]], p[1:3])
        focal = 100 * float(np.mean([abs(f[0] / K[0, 0] - 1), abs(f[1] / K[1, 1] - 1)])) if two \
            else 100 * abs(f[0] / (0.5 * (K[0, 0] + K[1, 1])) - 1)
        pp = float(np.hypot(c[0] - K[0, 2], c[1] - K[1, 2]))  # as eval_sfm.py compares
    return (f"{j['num_registered']}/{j['num_gt_images']}", model, 1e3 * mean("center_error_m"),
            mean("rotation_error_deg"), focal, pp)


def colmap(d, threads):
    c = colmap_row(d, threads)
    return c[5], float(c[6]), float(c[7]), float(c[9]), float(c[10])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--colmap", action="store_true", help="also COLMAP without intrinsics (pycolmap)")
    ap.add_argument("--before", help="a second parallax binary to run side by side")
    ap.add_argument("--full", action="store_true", help="also two full-resolution crops")
    ap.add_argument("--only", help="comma-separated variant names to run")
    a = ap.parse_args()
    head = "| variant | pp offset px | registered | model chosen | centre mm | rotation ° | focal % | pp px |"
    rule = "|---|---|---|---|---|---|---|---|"
    if a.before:
        head += " before: centre mm | rotation ° | focal % | pp px |"
        rule += "---|---|---|---|"
    if a.colmap:
        head += " COLMAP: registered | centre mm | rotation ° | focal % | pp px |"
        rule += "---|---|---|---|---|"
    print(f"# {a.threads} threads")
    print(head)
    print(rule)
    with tempfile.TemporaryDirectory() as tmp:
        for name, rel, how in VARIANTS + (FULL if a.full else []):
            if a.only and name not in a.only.split(","):
                continue
            d = os.path.join(tmp, name)
            offset = make(os.path.join(DATA, rel), d, how)
            p = parallax(BIN, d, os.path.join(tmp, name + "-p"), a.threads)
            row = f"| {name} | {offset:.0f} | {p[0]} | {p[1]} | {p[2]:.2f} | {p[3]:.3f} | {p[4]:.3f} | {p[5]:.2f} |"
            if a.before:
                b = parallax(a.before, d, os.path.join(tmp, name + "-b"), a.threads)
                row += f" {b[2]:.2f} | {b[3]:.3f} | {b[4]:.3f} | {b[5]:.2f} |"
            if a.colmap:
                c = colmap(d, a.threads)
                row += f" {c[0]} | {c[1]:.2f} | {c[2]:.3f} | {c[3]:.3f} | {c[4]:.2f} |"
            print(row, flush=True)
            calib = os.path.join(d, "calib.yml")
            if os.path.exists(calib):  # the truth given as a calibration file
                g = parallax(BIN, d, os.path.join(tmp, name + "-g"), a.threads, ("--camera", calib))
                row = f"| {name}, `--camera calib.yml` | {offset:.0f} | {g[0]} | {g[1]} | {g[2]:.2f} | {g[3]:.3f} | — | — |"
                if a.before:
                    try:
                        b = parallax(a.before, d, os.path.join(tmp, name + "-bg"), a.threads, ("--camera", calib))
                        row += f" {b[2]:.2f} | {b[3]:.3f} | — | — |"
                    except subprocess.CalledProcessError:  # a build that reads no calibration file
                        row += " fails | | | |"
                print(row, flush=True)


if __name__ == "__main__":
    main()
