//! The committed baseline result reproduces: `eval results/baseline/best.par` gives the committed
//! score bit-exactly.

mod common;

#[test]
fn eval_of_the_committed_baseline_reproduces_its_score() {
    let dir = common::path("results/baseline");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sts-opt"))
        .args(["eval", dir.join("best.par").to_str().unwrap(), "--out"])
        .arg(std::env::temp_dir().join(format!("sts-opt-results-{}", std::process::id())))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed = String::from_utf8_lossy(&out.stdout).to_string();
    let committed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("score.json")).unwrap()).unwrap();
    let total = committed["total"].as_f64().unwrap();
    assert!(
        printed.starts_with(&format!("score {total:?} ")),
        "eval printed `{}`, committed {total:?}",
        printed.lines().next().unwrap_or("")
    );
}
