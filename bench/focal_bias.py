#!/usr/bin/env python3
"""Is the focal length a free adjustment finds an artefact of the estimator, or of
the data? A finished model's tracks are re-triangulated through the reference
cameras (Strecha ground truth: its K as one SIMPLE_PINHOLE focal (fx + fy) / 2 and
principal point, its poses), which gives every observation a residual against the
reference. Synthetic observations are then made as the reference projection plus

- `gauss`: isotropic Gaussian noise of the residuals' RMS — the estimator's own bias
  and spread on this geometry, nothing systematic;
- `real`: each observation's own residual — the photos as they are (reproduces the
  model's focal under COLMAP's plain least squares);
- `image`: the residuals shuffled among the observations of each image — the same
  noise per image without its layout over the image and the tracks;
- `flip`: each residual with a random sign — the same magnitudes, no direction;
- `field`: each image's residuals averaged over a 16 x 12 grid of cells (its smooth
  part) plus Gaussian noise that makes up the rest of the RMS;
- `detail`: each residual less its cell's mean (the part that is not smooth);

and COLMAP's bundle adjuster (pycolmap, trivial loss, residuals clipped at 4 px)
adjusts poses, points and the focal from the reference (focal started 0.3 % off),
the principal point held. Prints the focal's error against the reference per mode
over SEEDS draws.

Usage: bench/.venv/bin/python bench/focal_bias.py MODEL_DIR DATASET_DIR [SEEDS]
"""
import os, sys, tempfile
import numpy as np
import pycolmap


def read_model(model):
    """images: id -> (name, [(x, y, point3D_id)]) from a COLMAP text model."""
    lines = [l for l in open(os.path.join(model, "images.txt")) if not l.startswith("#")]
    images = {}
    for i in range(0, len(lines) - 1, 2):
        a = lines[i].split()
        if not a:
            continue
        v = lines[i + 1].split()
        images[int(a[0])] = (a[9], [(float(v[j]), float(v[j + 1]), int(v[j + 2])) for j in range(0, len(v), 3)])
    return images


def reference(ds, names):
    cams = {}
    for n in names:
        v = [float(x) for x in open(os.path.join(ds, "gt", n + ".camera")).read().split()]
        k, r, c = np.array(v[0:9]).reshape(3, 3), np.array(v[12:21]).reshape(3, 3), np.array(v[21:24])
        cams[n] = (k, r.T, -r.T @ c, int(v[24]), int(v[25]))
    return cams


def main():
    model, ds = sys.argv[1], sys.argv[2]
    seeds = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    images = read_model(model)
    ref = reference(ds, [n for n, _ in images.values()])
    k0, _, _, w, h = next(iter(ref.values()))
    # Strecha's K has pixel centres at integers; COLMAP's at +0.5.
    f_ref, cx, cy = 0.5 * (k0[0, 0] + k0[1, 1]), k0[0, 2] + 0.5, k0[1, 2] + 0.5
    kc = np.array([[f_ref, 0, cx], [0, f_ref, cy], [0, 0, 1]])
    proj = {i: kc @ np.hstack([ref[n][1], ref[n][2][:, None]]) for i, (n, _) in images.items()}
    tracks = {}
    for i, (_, obs) in images.items():
        for k, (x, y, p) in enumerate(obs):
            if p >= 0:
                tracks.setdefault(p, []).append((i, k, np.array([x, y])))
    points, residual = {}, {}
    for p, t in tracks.items():
        a = np.array([row for i, _, u in t for row in (u[0] * proj[i][2] - proj[i][0], u[1] * proj[i][2] - proj[i][1])])
        x = np.linalg.svd(a)[2][-1]
        points[p] = x[:3] / x[3]
        for i, k, u in t:
            q = proj[i] @ np.append(points[p], 1)
            residual[(p, i, k)] = u - q[:2] / q[2]
    keys = list(residual)
    rms = np.sqrt(np.mean([e @ e for e in residual.values()]) / 2)
    cell_of = {}
    for (p, i, k) in keys:
        u = images[i][1][k]
        cell_of[(p, i, k)] = (i, min(int(16 * u[0] / w), 15), min(int(12 * u[1] / h), 11))
    sums = {}
    for key in keys:
        s, n = sums.get(cell_of[key], (np.zeros(2), 0))
        sums[cell_of[key]] = (s + np.clip(residual[key], -4.0, 4.0), n + 1)
    smooth = {key: sums[cell_of[key]][0] / sums[cell_of[key]][1] for key in keys}
    smooth_rms = np.sqrt(np.mean([e @ e for e in smooth.values()]) / 2)
    # The smooth part split into what all images share (a lens pattern a camera model
    # could take up) and what each image has of its own (poses, per-image intrinsics);
    # coarser cells (8 x 6, at least 15 residuals) so the cell means are not noise.
    coarse = {}
    for key in keys:
        i, cx16, cy12 = cell_of[key]
        coarse.setdefault((i, cx16 // 2, cy12 // 2), []).append(np.clip(residual[key], -4.0, 4.0))
    means = {c: np.mean(v, 0) for c, v in coarse.items() if len(v) >= 15}
    shared = {}
    for (i, a, b), m in means.items():
        shared.setdefault((a, b), []).append(m)
    shared = {c: np.mean(v, 0) for c, v in shared.items()}
    common_rms = np.sqrt(np.mean([shared[c[1:]] @ shared[c[1:]] for c in means]) / 2)
    own_rms = np.sqrt(np.mean([(m - shared[c[1:]]) @ (m - shared[c[1:]]) for c, m in means.items()]) / 2)
    noise_rms = np.sqrt(np.mean([rms**2 / len(coarse[c]) for c in means]))
    n_obs = len(keys)
    print(f"# {model} against {ds}: {len(tracks)} tracks, {n_obs} observations, "
          f"residual through the reference {rms:.3f} px RMS per axis, its smooth part "
          f"{smooth_rms:.3f} px; 8 x 6 cell means: common to all images {common_rms:.3f} px, "
          f"each image's own {own_rms:.3f} px (noise alone would give {noise_rms:.3f} px)")
    print("| observations | focal error % (mean over draws) | spread % |")
    print("|---|---|---|")
    for mode in ("gauss", "real", "image", "flip", "field", "detail"):
        errs = []
        for seed in range(1 if mode in ("real", "detail") else seeds):
            rng = np.random.default_rng(seed)
            if mode == "image":
                perm = {}
                for i in images:
                    ks = [key for key in keys if key[1] == i]
                    order = rng.permutation(len(ks))
                    perm.update({ks[a]: ks[b] for a, b in enumerate(order)})
            noise = {}
            for key in keys:
                if mode == "gauss":
                    noise[key] = rng.normal(0.0, rms, 2)
                elif mode == "real":
                    noise[key] = residual[key]
                elif mode == "image":
                    noise[key] = residual[perm[key]]
                elif mode == "field":
                    noise[key] = smooth[key] + rng.normal(0.0, np.sqrt(max(rms**2 - smooth_rms**2, 0.0)), 2)
                elif mode == "detail":
                    noise[key] = np.clip(residual[key], -4.0, 4.0) - smooth[key]
                else:
                    noise[key] = residual[key] * rng.choice([-1.0, 1.0])
            errs.append(adjust(images, ref, points, tracks, proj, noise, (f_ref, cx, cy, w, h)))
        print(f"| {mode} | {np.mean(errs):+.4f} | {np.std(errs):.4f} |", flush=True)


def adjust(images, ref, points, tracks, proj, noise, camera):
    f_ref, cx, cy, w, h = camera
    with tempfile.TemporaryDirectory() as out:
        with open(os.path.join(out, "cameras.txt"), "w") as f:
            f.write(f"1 SIMPLE_PINHOLE {w} {h} {f_ref * 1.003} {cx} {cy}\n")
        rows, index = {i: [] for i in images}, {}
        for p, t in tracks.items():
            for i, k, _ in t:
                q = proj[i] @ np.append(points[p], 1)
                u = q[:2] / q[2] + np.clip(noise[(p, i, k)], -4.0, 4.0)
                index[(p, i)] = len(rows[i])
                rows[i].append(f"{u[0]} {u[1]} {p}")
        with open(os.path.join(out, "images.txt"), "w") as f:
            for i, (n, _) in images.items():
                q = pycolmap.Rotation3d(ref[n][1]).quat  # x y z w
                t = ref[n][2]
                f.write(f"{i} {q[3]} {q[0]} {q[1]} {q[2]} {t[0]} {t[1]} {t[2]} 1 {n}\n")
                f.write(" ".join(rows[i]) + "\n")
        with open(os.path.join(out, "points3D.txt"), "w") as f:
            for p, t in tracks.items():
                x = points[p]
                track = " ".join(f"{i} {index[(p, i)]}" for i, _, _ in t)
                f.write(f"{p} {x[0]} {x[1]} {x[2]} 0 0 0 0 {track}\n")
        r = pycolmap.Reconstruction(out)
    o = pycolmap.BundleAdjustmentOptions()
    o.refine_focal_length = True
    o.refine_principal_point = False
    o.refine_extra_params = False
    o.ceres.solver_options.function_tolerance = 1e-12
    o.ceres.solver_options.max_num_iterations = 200
    pycolmap.bundle_adjustment(r, o)
    return 100 * (float(list(r.cameras.values())[0].params[0]) / f_ref - 1)


if __name__ == "__main__":
    main()
