//! Reading whitespace-separated numeric text files (`#` starts a comment) and
//! writing outputs atomically.

use anyhow::{bail, Context, Result};
use std::path::Path;

/// Reads a file of rows of exactly `cols` finite numbers; errors name the file and line.
pub fn read_rows(path: &Path, cols: usize, what: &str) -> Result<Vec<Vec<f64>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut rows = Vec::new();
    for (no, line) in text.lines().enumerate() {
        let content = line.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let mut row = Vec::with_capacity(cols);
        for tok in content.split_whitespace() {
            let v: f64 = tok.parse().map_err(|_| {
                anyhow::anyhow!(
                    "{}:{}: '{}' is not a number (expected {what})",
                    path.display(),
                    no + 1,
                    tok
                )
            })?;
            if !v.is_finite() {
                bail!(
                    "{}:{}: '{}' is not a finite number (expected {what})",
                    path.display(),
                    no + 1,
                    tok
                );
            }
            row.push(v);
        }
        if row.len() != cols {
            bail!(
                "{}:{}: expected {cols} numbers ({what}), found {}",
                path.display(),
                no + 1,
                row.len()
            );
        }
        rows.push(row);
    }
    if rows.is_empty() {
        bail!(
            "{}: no data lines (expected lines of {what})",
            path.display()
        );
    }
    Ok(rows)
}

/// Writes an output file atomically (temporary file, then rename).
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    parallax_io::write_atomic(path, contents)
        .with_context(|| format!("cannot write {}", path.display()))
}
