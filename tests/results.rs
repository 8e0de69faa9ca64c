//! The committed results reproduce: `eval results/<name>/best.par` gives the committed score
//! bit-exactly, for the baseline and for the prosthesis model, and a continuation step stands.

mod common;

use sts_opt::analysis::column;
use sts_opt::output::read_table;

/// Runs `sts-opt eval PAR [--scenario S] --out OUT` and returns what it printed.
fn eval(
    par: &std::path::Path,
    scenario: Option<&std::path::Path>,
    out: &std::path::Path,
) -> String {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_sts-opt"));
    command.arg("eval").arg(par);
    if let Some(scenario) = scenario {
        command.arg("--scenario").arg(scenario);
    }
    let output = command.arg("--out").arg(out).output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).to_string()
}

fn eval_reproduces(name: &str) {
    let dir = common::path(&format!("results/{name}"));
    let printed = eval(
        &dir.join("best.par"),
        None,
        &std::env::temp_dir().join(format!("sts-opt-results-{name}-{}", std::process::id())),
    );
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
    let printed = eval(
        &dir.join("best.par"),
        Some(&common::path(&format!("scenarios/continuation/{step}.ron"))),
        &out_dir,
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
    assert!(
        printed.starts_with(&format!("score {best:?} (5.000 s simulated)")),
        "eval printed `{}`, history best {best:?}",
        printed.lines().next().unwrap_or("")
    );
    let trajectory = read_table(&out_dir.join("trajectory.csv")).unwrap();
    let series = |name: &str| column(&trajectory, name).unwrap();
    let (time, pelvis) = (series("time"), series("pelvis_ty"));
    let (left, right) = (series("foot_l_force_y"), series("foot_r_force_y"));
    assert!(
        time.iter()
            .zip(&pelvis)
            .filter(|(t, _)| **t >= 4.5)
            .all(|(_, p)| *p >= 0.88),
        "pelvis below 0.88 m after 4.5 s"
    );
    let (left_end, right_end) = (*left.last().unwrap(), *right.last().unwrap());
    assert!(
        left_end > 150.0 && right_end > 150.0,
        "feet carry {left_end} N (left) and {right_end} N (right) at the end"
    );
}
