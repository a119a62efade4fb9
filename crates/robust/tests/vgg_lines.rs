//! Line triangulation on real measurements: the Oxford VGG Model-House sequence
//! (10 views), whose line segments were measured in each image and matched
//! across views, with the cameras and 3D lines of its reference reconstruction.

use nalgebra::{Matrix3x4, Vector2, Vector3, Vector4};
use parallax_robust::line::refine_line_to_segments;
use parallax_solvers::{triangulate_line, triangulate_line_from_segments};
use std::path::PathBuf;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/oxford-vgg/Model-House")
}

fn numbers(name: &str) -> Vec<Vec<String>> {
    std::fs::read_to_string(dir().join(name))
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(String::from).collect())
        .collect()
}

#[test]
fn model_house_lines_are_triangulated_where_the_reference_has_them() {
    let views = 10;
    let cameras: Vec<Matrix3x4<f64>> = (0..views)
        .map(|v| {
            let rows = numbers(&format!("house.{v:03}.P"));
            Matrix3x4::from_fn(|r, c| rows[r][c].parse().unwrap())
        })
        .collect();
    let segments: Vec<Vec<[f64; 4]>> = (0..views)
        .map(|v| {
            numbers(&format!("house.{v:03}.lines"))
                .iter()
                .map(|r| std::array::from_fn(|k| r[k].parse().unwrap()))
                .collect()
        })
        .collect();
    let tracks = numbers("house.nview-lines");
    let reference = numbers("house.l3d");
    assert_eq!(tracks.len(), reference.len());
    // RMS distance (pixels) of the measured end points from a 3D line's images.
    let rms = |obs: &[(usize, [f64; 4])], a: &Vector3<f64>, b: &Vector3<f64>| {
        let mut sq = 0.0;
        for (v, [x0, y0, x1, y1]) in obs {
            let (pa, pb) = (cameras[*v] * a.push(1.0), cameras[*v] * b.push(1.0));
            let l = pa.cross(&pb);
            let l = l / l.xy().norm();
            sq += l.dot(&Vector3::new(*x0, *y0, 1.0)).powi(2)
                + l.dot(&Vector3::new(*x1, *y1, 1.0)).powi(2);
        }
        (sq / (2 * obs.len()) as f64).sqrt()
    };
    let mut well_determined = 0;
    let (mut ours_total, mut unweighted_total) = (0.0, 0.0);
    for (track, r) in tracks.iter().zip(&reference) {
        let obs: Vec<(usize, [f64; 4])> = track
            .iter()
            .enumerate()
            .filter(|(_, s)| *s != "*")
            .map(|(v, s)| (v, segments[v][s.parse::<usize>().unwrap()]))
            .collect();
        let planes: Vec<Vector4<f64>> = obs
            .iter()
            .map(|(v, [x0, y0, x1, y1])| {
                let l = Vector3::new(*x0, *y0, 1.0).cross(&Vector3::new(*x1, *y1, 1.0));
                cameras[*v].transpose() * (l / l.xy().norm())
            })
            .collect();
        assert!(planes.len() >= 2);
        let plain = triangulate_line(&planes).unwrap();
        let ps: Vec<Matrix3x4<f64>> = obs.iter().map(|(v, _)| cameras[*v]).collect();
        let segs: Vec<[Vector2<f64>; 2]> = obs
            .iter()
            .map(|(_, [x0, y0, x1, y1])| [Vector2::new(*x0, *y0), Vector2::new(*x1, *y1)])
            .collect();
        let start = triangulate_line_from_segments(&ps, &segs).unwrap();
        let line = refine_line_to_segments(&ps, &segs, &start).unwrap();
        assert!((line.rms - rms(&obs, &line.point, &(line.point + line.direction))).abs() < 1e-9);
        let v: Vec<f64> = r.iter().map(|x| x.parse().unwrap()).collect();
        let (a, b) = (
            Vector3::new(v[0], v[1], v[2]),
            Vector3::new(v[3], v[4], v[5]),
        );
        // The maximum-likelihood line fits the measurements as well as the
        // reference's, which its own adjustment made from them (0.06-1.4 px),
        // to a hundredth of a pixel, or better.
        let ours = rms(&obs, &line.point, &(line.point + line.direction));
        let theirs = rms(&obs, &a, &b);
        let unweighted = rms(&obs, &plain.point, &(plain.point + plain.direction));
        unweighted_total += unweighted;
        ours_total += ours;
        assert!(ours < 1.001 * theirs + 0.005, "{ours} px against {theirs}");
        // Short segments in a few views of this short sequence leave a line's
        // direction loose (the two lines can differ by degrees and fit alike);
        // seen in nine or ten views, it is fixed.
        if obs.len() >= 9 {
            let angle = line
                .direction
                .cross(&(b - a).normalize())
                .norm()
                .asin()
                .to_degrees();
            assert!(angle < 1.0, "{angle} deg in {} views", obs.len());
            well_determined += 1;
        }
    }
    assert!(well_determined >= 8, "{well_determined}");
    // The planes alone (weighed by depth, not by image distance) fit worse.
    assert!(
        unweighted_total > 1.3 * ours_total,
        "{unweighted_total} against {ours_total}"
    );
}
