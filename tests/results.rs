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

/// The continuation step that stands (README "Prosthesis: continuation"): the prosthesis
/// segments with the left knee and ankle muscles at half strength rise and stand on both feet to
/// the end, and `eval` reproduces the step's best score from its history.
#[test]
fn continuation_step_3_reproduces_and_stands_on_both_feet() {
    let step = "3_muscles_50_knee";
    let dir = common::path(&format!("results/prosthesis/continuation/{step}"));
    let out_dir = std::env::temp_dir().join(format!("sts-opt-continuation-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sts-opt"))
        .args(["eval", dir.join("best.par").to_str().unwrap(), "--scenario"])
        .arg(common::path(&format!("scenarios/continuation/{step}.ron")))
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let history = std::fs::read_to_string(dir.join("history.csv")).unwrap();
    let best: f64 = history
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(4)
        .unwrap()
        .parse()
        .unwrap();
    let printed = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        printed.starts_with(&format!("score {best:?} (5.000 s simulated)")),
        "eval printed `{}`, history best {best:?}",
        printed.lines().next().unwrap_or("")
    );
    let csv = std::fs::read_to_string(out_dir.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (time, pelvis, left, right) = (
        column("time"),
        column("pelvis_ty"),
        column("foot_l_force_y"),
        column("foot_r_force_y"),
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let standing: Vec<&Vec<f64>> = rows.iter().filter(|r| r[time] >= 4.5).collect();
    assert!(
        standing.iter().all(|r| r[pelvis] >= 0.88),
        "pelvis below 0.88 m after 4.5 s"
    );
    let last = rows.last().unwrap();
    assert!(
        last[left] > 150.0 && last[right] > 150.0,
        "feet carry {} N (left) and {} N (right) at the end",
        last[left],
        last[right]
    );
}
