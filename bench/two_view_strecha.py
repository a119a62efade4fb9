#!/usr/bin/env python3
"""Relative pose of consecutive Strecha pairs with the ground-truth K, against the
ground truth: `python3 bench/two_view_strecha.py ../shared/data/strecha/fountain-P11 [--max-pairs N]`.
Prints per pair the rotation error, translation-direction error, inliers and time,
and the medians. Plain Python (no numpy), so it also runs in CI."""
import json, math, os, subprocess, sys, tempfile, argparse

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def read_cam(path):
    rows = [list(map(float, l.split())) for l in open(path) if l.strip()]
    K, R, C, (w, h) = rows[0:3], rows[4:7], rows[7], rows[8]
    return K, R, C, int(w), int(h)


def mt(a):
    return [list(r) for r in zip(*a)]


def mm(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def mv(a, v):
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def rot_err_deg(a, b):
    # atan2 of the skew and symmetric parts: accurate at small angles, unlike acos.
    m = mm(mt(a), b)
    c = (m[0][0] + m[1][1] + m[2][2] - 1) / 2
    v = [(m[2][1] - m[1][2]) / 2, (m[0][2] - m[2][0]) / 2, (m[1][0] - m[0][1]) / 2]
    return math.degrees(math.atan2(math.sqrt(sum(x * x for x in v)), c))


def ang_deg(a, b):
    cross = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    return math.degrees(math.atan2(math.sqrt(sum(x * x for x in cross)), sum(x * y for x, y in zip(a, b))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--max-pairs", type=int, default=100)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "parallax"))
    ap.add_argument("extra", nargs="*")
    a = ap.parse_args()
    imgs = sorted(f for f in os.listdir(os.path.join(a.dataset, "images")) if f.endswith(".jpg"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(min(len(imgs) - 1, a.max_pairs)):
            n1, n2 = imgs[i], imgs[i + 1]
            K, R1, C1, w, h = read_cam(os.path.join(a.dataset, "gt", n1 + ".camera"))
            _, R2, C2, _, _ = read_cam(os.path.join(a.dataset, "gt", n2 + ".camera"))
            r_true = mm(mt(R2), R1)
            t_true = mv(mt(R2), [C1[k] - C2[k] for k in range(3)])
            cam = f"PINHOLE:{K[0][0]},{K[1][1]},{K[0][2] + 0.5},{K[1][2] + 0.5}"
            out = os.path.join(tmp, "o.json")
            subprocess.run([a.bin, "two-view", os.path.join(a.dataset, "images", n1), os.path.join(a.dataset, "images", n2),
                            "--camera", cam, "--json", out, *a.extra], check=True, capture_output=True)
            j = json.load(open(out))
            re = rot_err_deg(j["R"], r_true) if "R" in j else float("nan")
            te = ang_deg(j["t"], t_true) if "t" in j else float("nan")
            rows.append((n1, n2, re, te, j["num_inliers"], j["configuration"], j["timings_ms"]["total"]))
            print(f"{n1}-{n2}: rotation {re:.4f} deg, translation {te:.4f} deg, {j['num_inliers']} inliers, {j['configuration']}, {j['timings_ms']['total']:.0f} ms", flush=True)
    med = lambda v: sorted(v)[len(v) // 2]
    print(f"median rotation {med([r[2] for r in rows]):.4f} deg, max {max(r[2] for r in rows):.4f}; "
          f"median translation {med([r[3] for r in rows]):.4f} deg, max {max(r[3] for r in rows):.4f}; "
          f"min inliers {min(r[4] for r in rows)}; median time {med([r[6] for r in rows]):.0f} ms")


if __name__ == "__main__":
    main()
