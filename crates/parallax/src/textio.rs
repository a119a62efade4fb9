//! Reading whitespace-separated numeric text files (`#` starts a comment) and
//! writing outputs atomically.

use anyhow::{bail, Context, Result};
use std::io::Write;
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

/// Writes `contents` to `path` through a temporary file in the same folder and a rename,
/// so that a reader never sees a half-written file.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .with_context(|| format!("{} is not a file path", path.display()))?;
    let tmp = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| -> Result<()> {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        f.write_all(contents)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
