//! Bundle Adjustment in the Large problem files (Agarwal et al., ECCV 2010):
//! header `ncams npts nobs`, `cam pt x y` per observation, then 9 values per camera
//! (Rodrigues r, t, f, k1, k2) and 3 per point.

use std::path::Path;

#[derive(Clone, Debug)]
pub struct BalProblem {
    /// `[r0, r1, r2, t0, t1, t2, f, k1, k2]` per camera.
    pub cameras: Vec<[f64; 9]>,
    pub points: Vec<[f64; 3]>,
    /// `(camera, point, x, y)`.
    pub observations: Vec<(usize, usize, f64, f64)>,
}

#[derive(Debug, thiserror::Error)]
pub enum BalError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {why}")]
    Format { path: String, why: String },
}

/// Reads a BAL problem, checking counts and indices.
pub fn read_bal(path: &Path) -> Result<BalProblem, BalError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| BalError::Read {
        path: p.clone(),
        source,
    })?;
    let fmt = |why: String| BalError::Format {
        path: p.clone(),
        why,
    };
    let mut tok = text.split_ascii_whitespace();
    let mut next = |what: &str| -> Result<f64, BalError> {
        let t = tok
            .next()
            .ok_or_else(|| fmt(format!("file ends early (expected {what})")))?;
        t.parse::<f64>()
            .map_err(|_| fmt(format!("'{t}' is not a number (expected {what})")))
    };
    let count = |v: f64, what: &str| -> Result<usize, BalError> {
        if v >= 0.0 && v.fract() == 0.0 && v < 1e9 {
            Ok(v as usize)
        } else {
            Err(fmt(format!("{what} {v} is not a valid count")))
        }
    };
    let nc = count(next("number of cameras")?, "number of cameras")?;
    let np = count(next("number of points")?, "number of points")?;
    let no = count(next("number of observations")?, "number of observations")?;
    let mut observations = Vec::with_capacity(no);
    for k in 0..no {
        let c = count(next("camera index")?, "camera index")?;
        let pt = count(next("point index")?, "point index")?;
        let (x, y) = (next("x")?, next("y")?);
        if c >= nc || pt >= np {
            return Err(fmt(format!(
                "observation {k}: camera {c} / point {pt} out of range ({nc} cameras, {np} points)"
            )));
        }
        observations.push((c, pt, x, y));
    }
    let mut cameras = Vec::with_capacity(nc);
    for _ in 0..nc {
        let mut c = [0.0; 9];
        for v in c.iter_mut() {
            *v = next("camera parameter")?;
        }
        cameras.push(c);
    }
    let mut points = Vec::with_capacity(np);
    for _ in 0..np {
        points.push([
            next("point coordinate")?,
            next("point coordinate")?,
            next("point coordinate")?,
        ]);
    }
    Ok(BalProblem {
        cameras,
        points,
        observations,
    })
}
