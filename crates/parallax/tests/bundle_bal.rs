//! `parallax bundle-adjust` on the BAL problems: the final costs Ceres reaches
//! (Ceres 2.1, Schur solvers, no robust loss: 1.334432e+04 and 3.037865e+04).

use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn run(problem: &str, extra: &[&str]) -> Value {
    let bal = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/bal")
        .join(problem);
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("o.json");
    let out = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .args([
            "bundle-adjust",
            "--bal",
            bal.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

fn f(j: &Value, k: &str) -> f64 {
    j[k].as_f64().unwrap()
}

#[test]
fn bal_49_reaches_ceres_cost() {
    let j = run("problem-49-7776-pre.txt", &[]);
    assert!(
        (f(&j, "initial_cost") / 8.509125e5 - 1.0).abs() < 1e-6,
        "{j}"
    );
    assert!(f(&j, "final_cost") <= 1.334432e4 * (1.0 + 1e-5), "{j}");
    assert!((f(&j, "final_rmse_px") - 0.9155).abs() < 1e-3, "{j}");
}

#[test]
fn bal_21_reaches_ceres_cost_and_is_thread_independent() {
    let a = run("problem-21-11315-pre.txt", &["--threads", "1"]);
    let b = run("problem-21-11315-pre.txt", &["--threads", "2"]);
    assert!(
        (f(&a, "initial_cost") / 4.413239e6 - 1.0).abs() < 1e-6,
        "{a}"
    );
    assert!(f(&a, "final_cost") <= 3.037865e4 * (1.0 + 1e-5), "{a}");
    assert!((f(&a, "final_rmse_px") - 1.2910).abs() < 1e-3, "{a}");
    assert_eq!(a["final_cost"], b["final_cost"]);
    assert_eq!(a["iterations"], b["iterations"]);
    // A robust loss is accepted and lowers the robust cost.
    let h = run("problem-21-11315-pre.txt", &["--loss", "huber:1.0"]);
    assert!(f(&h, "final_cost") < f(&a, "final_cost"));
}

#[test]
fn bad_bal_files_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.txt");
    std::fs::write(&p, "2 1 1\n0 5 1.0 2.0\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .args([
            "bundle-adjust",
            "--bal",
            p.to_str().unwrap(),
            "--json",
            dir.path().join("o.json").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("bad.txt") && err.contains("out of range"),
        "{err}"
    );
}
