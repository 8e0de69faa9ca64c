//! The committed results reproduce: `eval results/<name>/best.par` gives the committed score
//! bit-exactly, for the baseline and for the prosthesis model.

mod common;

fn eval_reproduces(name: &str) {
    let dir = common::path(&format!("results/{name}"));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sts-opt"))
        .args(["eval", dir.join("best.par").to_str().unwrap(), "--out"])
        .arg(std::env::temp_dir().join(format!("sts-opt-results-{name}-{}", std::process::id())))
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

#[test]
fn eval_of_the_committed_baseline_reproduces_its_score() {
    eval_reproduces("baseline");
}

#[test]
fn eval_of_the_committed_prosthesis_result_reproduces_its_score() {
    eval_reproduces("prosthesis");
}
