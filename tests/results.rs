//! The committed results reproduce: `eval results/<name>/best.par` gives the committed score
//! bit-exactly, for the baseline and for the prosthesis model, both meet the baseline's criteria
//! over 0–5 s (the prosthesis model at half its time step too), and continuation steps 3, 12, 17,
//! 22, 25, 27, 28, 36 and 39 reproduce and stand (step 29 reproduces its mean), and step 114h
//! reproduces with its lifted foot striking the chair; step 120 reproduces and keeps the
//! prosthetic foot down longer than step 117. The steps are logged in
//! `results/prosthesis/continuation/README.md` ("the continuation log" below).

mod common;

use sts_opt::analysis::{CRITERIA_HORIZON, column, criteria, ground_load};
use sts_opt::balance::check_balance;
use sts_opt::evaluate::Evaluator;
use sts_opt::output::{Table, read_table};
use sts_opt::params::ParFile;
use sts_opt::scenario::{Scenario, load_scenario};
use sts_opt::stability::TERM_NAME;

/// The least value of a series (+∞ for none).
fn least(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}

/// Runs `sts-opt eval PAR [--scenario S] --out OUT [EXTRA...]` and returns what it printed.
fn eval(
    par: &std::path::Path,
    scenario: Option<&std::path::Path>,
    out: &std::path::Path,
    extra: &[&str],
) -> String {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_sts-opt"));
    command.arg("eval").arg(par);
    if let Some(scenario) = scenario {
        command.arg("--scenario").arg(scenario);
    }
    let output = command.arg("--out").arg(out).args(extra).output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).to_string()
}

/// Re-simulates `results/<name>/best.par`, checks the printed score against the committed
/// `score.json` bit for bit, and checks how the trajectory splits the contact forces: the ground
/// only pushes up, so a foot's ground load ([`ground_load`]: its vertical force less the chair's
/// part) is never negative, and the seat touches nothing but the chair. Returns the trajectory.
fn eval_reproduces(name: &str) -> Table {
    let dir = common::path(&format!("results/{name}"));
    let out_dir = common::Scratch::new(&format!("results-{name}"));
    let printed = eval(&dir.join("best.par"), None, &out_dir, &[]);
    let committed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("score.json")).unwrap()).unwrap();
    let total = committed["total"].as_f64().unwrap();
    assert!(
        printed.starts_with(&format!("score {total:?} ")),
        "eval printed `{}`, committed {total:?}",
        printed.lines().next().unwrap_or("")
    );
    let trajectory = read_table(&out_dir.join("trajectory.csv")).unwrap();
    for foot in ["foot_r", "foot_l"] {
        let lowest = least(&ground_load(&trajectory, foot).unwrap());
        assert!(lowest > -1e-6, "{foot}'s ground load reaches {lowest} N");
    }
    let seat = column(&trajectory, "seat_force_y").unwrap();
    let seat_chair = column(&trajectory, "seat_chair_force_y").unwrap();
    assert!(seat.iter().any(|f| *f > 0.0), "the seat never carries load");
    assert_eq!(
        seat, seat_chair,
        "the seat's vertical force is not all the chair's"
    );
    trajectory
}

#[test]
fn eval_of_the_committed_baseline_reproduces_its_score_and_meets_the_criteria() {
    let trajectory = eval_reproduces("baseline");
    let c = criteria(&trajectory, CRITERIA_HORIZON).unwrap();
    assert!(c.all_met(), "{c:?}");
}

/// The committed prosthesis result reproduces, and meets the baseline's criteria over 0–5 s at
/// its model's time step and, re-simulated on that model alone, at half of it.
#[test]
fn eval_of_the_committed_prosthesis_result_reproduces_its_score_and_meets_the_criteria() {
    let trajectory = eval_reproduces("prosthesis");
    let c = criteria(&trajectory, CRITERIA_HORIZON).unwrap();
    assert!(c.all_met(), "{c:?}");
    let out_dir = common::Scratch::new("results-prosthesis-half-step");
    let printed = eval(
        &common::path("results/prosthesis/best.par"),
        None,
        &out_dir,
        &["--time-step", "0.0000625", "also_scored_on=[]"],
    );
    assert!(printed.contains("all met"), "{printed}");
    let half = criteria(
        &read_table(&out_dir.join("trajectory.csv")).unwrap(),
        CRITERIA_HORIZON,
    )
    .unwrap();
    assert!(half.all_met(), "{half:?}");
    assert_ne!(half, c, "the half step re-simulated the same trajectory");
}

/// The committed prosthesis result's scenario, with `overrides`, and its parameter values.
fn committed_prosthesis(overrides: &[&str]) -> (Scenario, Vec<f64>) {
    let par = "results/prosthesis/best.par";
    let text = std::fs::read_to_string(common::path(par)).unwrap();
    let overrides: Vec<String> = overrides.iter().map(|o| o.to_string()).collect();
    let s = load_scenario(&common::path("scenarios/prosthesis.ron"), &overrides).unwrap();
    let (x, missing) = s.params.values_from(&ParFile::parse(&text, par).unwrap());
    assert!(missing.is_empty(), "{missing:?}");
    (s, x)
}

/// The committed stand is not an attractor: a twin nudged at 2 s by 1 mNm of lumbar torque for
/// one step runs away from it at about 2 per second (the divergence term, weighted 0 here,
/// which leaves the score bit for bit as it is), the same rate for a nudge 10 × smaller or of
/// the other sign, as an exponential instability's growth is. It is a slow fall timed to its
/// horizon: continued past 5.5 s it goes down to the prosthetic side within half a second, and
/// the balance check's rate, fitted up to the horizon while the motion goes on, is bit for bit
/// that divergence term (the check's default nudge is the same: 1 mNm of lumbar torque 0.5 s
/// after the task's start, fitted from 0.5 s later). docs/results.md, "Robustness".
#[test]
fn the_committed_stand_runs_away_from_a_nudge_and_falls_after_its_horizon() {
    let evaluate = |divergence: Option<String>| {
        let mut overrides = vec!["also_scored_on=[]"];
        overrides.extend(divergence.as_deref());
        let (s, x) = committed_prosthesis(&overrides);
        Evaluator::new(s).evaluate(&x)
    };
    let rate_and_total = |torque: f64| {
        let score = evaluate(Some(format!(
            "objective.divergence=Some((nudge_time: 2.0, actuator: \"lumbar_extension\", \
             torque: {torque}, start_time: 2.5, weight: 0))"
        )));
        let term = score.terms.iter().find(|t| t.name == TERM_NAME).unwrap();
        assert_eq!(score.divergence_rate, Some(term.value));
        (term.value, score.total)
    };
    let unmeasured = evaluate(None);
    assert!(unmeasured.terms.iter().all(|t| t.name != TERM_NAME));
    assert_eq!(unmeasured.divergence_rate, None);
    let (rate, total) = rate_and_total(1e-3);
    assert_eq!(total, unmeasured.total, "the twin changed the score");
    assert!(
        (1.5..2.6).contains(&rate),
        "the committed stand's twin grows at {rate}/s"
    );
    for torque in [1e-4, -1e-3] {
        let other = rate_and_total(torque).0;
        assert!(
            (other - rate).abs() < 0.01,
            "{torque} Nm: {other}/s against {rate}/s"
        );
    }
    let (s, x) = committed_prosthesis(&[]);
    let check = check_balance(&s, &x, 11.0).unwrap();
    assert_eq!(check.rate.map(f64::to_bits), Some(rate.to_bits()));
    let nudge = check.nudge.as_ref().unwrap();
    assert_eq!(
        (nudge.nudge_time, nudge.start_time, nudge.end_time),
        (2.0, 2.5, Some(5.5))
    );
    assert!(!check.holds(), "{check:?}");
    let (_, last_standing) = check.stand.standing.unwrap();
    assert!(
        (5.5..6.0).contains(&last_standing),
        "standing until {last_standing} s"
    );
    assert_eq!(
        check.direction(),
        "to the left (prosthetic) side",
        "{check:?}"
    );
}

/// Re-simulates a continuation step's best with its scenario, checks that the printed score is
/// the last best of its history bit for bit, followed by `ending` (how long it simulated and
/// why it stopped, as `eval` prints it), and returns the trajectory's columns by name.
fn replay_step(step: &str, ending: &str) -> impl Fn(&str) -> Vec<f64> {
    let trajectory = replay_table(step, ending);
    move |name: &str| column(&trajectory, name).unwrap()
}

/// [`replay_step`]'s checks, returning the trajectory as a table.
fn replay_table(step: &str, ending: &str) -> Table {
    let dir = common::path(&format!("results/prosthesis/continuation/{step}"));
    let out_dir = common::Scratch::new(&format!("continuation-{step}"));
    let printed = eval(
        &dir.join("best.par"),
        Some(&common::path(&format!("scenarios/continuation/{step}.ron"))),
        &out_dir,
        &[],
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
        printed.starts_with(&format!("score {best:?} ({ending}")),
        "eval printed `{}`, history best {best:?}",
        printed.lines().next().unwrap_or("")
    );
    read_table(&out_dir.join("trajectory.csv")).unwrap()
}

/// How `eval` ends its score line for a result that stays up for the whole 5 s.
const FULL_LENGTH: &str = "5.000 s simulated)";

/// The values of `series` at the times in [from, to] s.
fn window(time: &[f64], series: &[f64], from: f64, to: f64) -> Vec<f64> {
    time.iter()
        .zip(series)
        .filter(|(t, _)| (from..=to).contains(*t))
        .map(|(_, v)| *v)
        .collect()
}

/// Step 3 (the prosthesis segments, the left knee and ankle muscles at half strength): rises and
/// stands on both feet to the end.
#[test]
fn continuation_step_3_reproduces_and_stands_on_both_feet() {
    let series = replay_step("3_muscles_50_knee", FULL_LENGTH);
    let (time, pelvis) = (series("time"), series("pelvis_ty"));
    let (left, right) = (series("foot_l_force_y"), series("foot_r_force_y"));
    assert!(
        window(&time, &pelvis, 4.5, 5.0).iter().all(|p| *p >= 0.88),
        "pelvis below 0.88 m after 4.5 s"
    );
    let (left_end, right_end) = (*left.last().unwrap(), *right.last().unwrap());
    assert!(
        left_end > 150.0 && right_end > 150.0,
        "feet carry {left_end} N (left) and {right_end} N (right) at the end"
    );
}

/// A check that a series stays on one side of `limit` from `from` to `to` s.
struct Hold {
    from: f64,
    to: f64,
    limit: f64,
}

/// Checks a replayed step's standing: the pelvis at or above `pelvis.limit` m, the prosthetic knee
/// flexed less than `knee.limit` degrees, and each foot carrying more than `feet.limit` N, each
/// over its own window.
fn assert_stands(series: &impl Fn(&str) -> Vec<f64>, pelvis: Hold, knee: Hold, feet: Hold) {
    let time = series("time");
    let Hold { from, to, limit } = pelvis;
    assert!(
        window(&time, &series("pelvis_ty"), from, to)
            .iter()
            .all(|p| *p >= limit),
        "pelvis below {limit} m between {from} and {to} s"
    );
    let Hold { from, to, limit } = knee;
    assert!(
        window(&time, &series("knee_angle_l"), from, to)
            .iter()
            .all(|q| q.to_degrees() > -limit),
        "prosthetic knee flexed more than {limit}° between {from} and {to} s"
    );
    let Hold { from, to, limit } = feet;
    for foot in ["foot_l_force_y", "foot_r_force_y"] {
        let load = window(&time, &series(foot), from, to);
        assert!(load.iter().all(|f| *f > limit), "{foot} below {limit} N");
    }
}

/// Step 12 (the standing phase, without the left knee and ankle muscles): upright from 2 to 4 s
/// with the prosthetic knee straight and both feet loaded (its last second drifts, see the
/// continuation log).
#[test]
fn continuation_step_12_reproduces_and_stands_on_a_straight_prosthetic_knee() {
    assert_stands(
        &replay_step("12_standing_phase", FULL_LENGTH),
        Hold {
            from: 2.0,
            to: 4.0,
            limit: 0.9,
        },
        Hold {
            from: 3.0,
            to: 4.0,
            limit: 5.0,
        },
        Hold {
            from: 2.5,
            to: 4.0,
            limit: 150.0,
        },
    );
}

/// Step 17 (hamstrings_l re-attached to the femur, standing searched on step 16's rise): upright
/// on a straight prosthetic knee with both feet loaded from 2.2 to 3.9 s (it sinks after 4.2 s,
/// see the continuation log).
#[test]
fn continuation_step_17_reproduces_and_stands_with_the_hamstrings_reattached() {
    assert_stands(
        &replay_step("17_hamstrings_standing", FULL_LENGTH),
        Hold {
            from: 2.2,
            to: 3.9,
            limit: 0.93,
        },
        Hold {
            from: 2.5,
            to: 3.9,
            limit: 10.0,
        },
        Hold {
            from: 2.2,
            to: 3.9,
            limit: 100.0,
        },
    );
}

/// Step 22 (rect_fem_l's knee moment arm at 82 %, standing searched at dt 0.125 ms, where the
/// capsule foot does not chatter): upright on a straight prosthetic knee with both feet loaded
/// from 2.4 to 4.4 s; it sinks in the last half second and is given up at 4.999 s (the
/// continuation log).
#[test]
fn continuation_step_22_reproduces_and_stands_at_the_finer_time_step() {
    assert_stands(
        &replay_step(
            "22_rect_fem_75_standing_dt125",
            "4.999 s simulated; given up at t = 4.999 s",
        ),
        Hold {
            from: 2.4,
            to: 4.4,
            limit: 0.93,
        },
        Hold {
            from: 2.4,
            to: 4.4,
            limit: 10.0,
        },
        Hold {
            from: 2.4,
            to: 4.4,
            limit: 100.0,
        },
    );
}

/// Step 25 (rect_fem_l's knee moment arm at 59 %, 0.0189 m, searched with the diagonal
/// covariance): upright on two straight knees with both feet loaded from 2.1 to 3.5 s; then the
/// pelvis tilts forward and it falls, given up at 4.143 s (the continuation log).
#[test]
fn continuation_step_25_reproduces_and_stands_with_half_the_rect_fem_offset() {
    assert_stands(
        &replay_step(
            "25_rect_fem_50_standing_diagonal",
            "4.143 s simulated; given up at t = 4.143 s",
        ),
        Hold {
            from: 2.1,
            to: 3.5,
            limit: 0.94,
        },
        Hold {
            from: 2.1,
            to: 3.5,
            limit: 5.0,
        },
        Hold {
            from: 2.1,
            to: 3.5,
            limit: 150.0,
        },
    );
}

/// Step 27 (rect_fem_l's knee moment arm at 53 %, 0.0169 m, phase 3 searched at half its stds):
/// it stays up for the whole 5 s, upright on a straight prosthetic knee with both feet loaded
/// from 2.2 s to the end (the continuation log).
#[test]
fn continuation_step_27_reproduces_and_stands_to_the_end() {
    assert_stands(
        &replay_step("27_rect_fem_44_standing_diagonal", FULL_LENGTH),
        Hold {
            from: 2.2,
            to: 5.0,
            limit: 0.92,
        },
        Hold {
            from: 2.2,
            to: 5.0,
            limit: 5.0,
        },
        Hold {
            from: 2.2,
            to: 5.0,
            limit: 75.0,
        },
    );
}

/// Step 28 (rect_fem_l's knee moment arm at 46 %, 0.0148 m): upright on a straight prosthetic
/// knee with both feet loaded from 2.1 to 4.4 s; then it falls backward, given up at 4.882 s
/// (the continuation log).
#[test]
fn continuation_step_28_reproduces_and_stands_with_three_eighths_of_the_rect_fem_offset() {
    assert_stands(
        &replay_step(
            "28_rect_fem_37_standing_half_std",
            "4.882 s simulated; given up at t = 4.882 s",
        ),
        Hold {
            from: 2.1,
            to: 4.4,
            limit: 0.92,
        },
        Hold {
            from: 2.1,
            to: 4.4,
            limit: 5.0,
        },
        Hold {
            from: 2.1,
            to: 4.4,
            limit: 60.0,
        },
    );
}

/// Step 29 (scored as the mean over rect_fem_l's offset at 25 % and at 31.25 %, stopped): its
/// committed best reproduces the mean bit for bit; on its own model (25 %) it falls, given up at
/// 2.921 s (its standing is on the 31.25 % model, the continuation log).
#[test]
fn continuation_step_29_reproduces_its_mean_over_two_models() {
    let series = replay_step(
        "29_rect_fem_25_also_31",
        "2.921 s simulated; given up at t = 2.921 s",
    );
    let (time, pelvis) = (series("time"), series("pelvis_ty"));
    assert!(*time.last().unwrap() < 3.0);
    assert!(window(&time, &pelvis, 2.2, 2.5).iter().all(|p| *p >= 0.92));
}

/// Step 36 (the myodesis: rect_fem_l and hamstrings_l both end on the distal femur, with the
/// slack lengths that keep their seated fibre lengths): upright on two straight knees with both
/// feet loaded from 2.0 to 3.2 s; then it falls backward, given up at 4.059 s (the continuation
/// log).
#[test]
fn continuation_step_36_reproduces_and_stands_with_the_myodesis() {
    assert_stands(
        &replay_step(
            "36_myodesis_rise_open",
            "4.059 s simulated; given up at t = 4.059 s",
        ),
        Hold {
            from: 2.0,
            to: 3.2,
            limit: 0.94,
        },
        Hold {
            from: 2.0,
            to: 3.2,
            limit: 5.0,
        },
        Hold {
            from: 2.0,
            to: 3.2,
            limit: 150.0,
        },
    );
}

/// Step 39 (the myodesis with the re-attached tendons a quarter of the way to the thesis's slack
/// lengths): upright on two straight knees with both feet loaded from 2.1 to 4.0 s, the intact
/// leg carrying more; then it falls to the intact side, given up at 4.995 s (the continuation log).
#[test]
fn continuation_step_39_reproduces_and_stands_a_quarter_of_the_way_to_the_thesis_slacks() {
    assert_stands(
        &replay_step(
            "39_myodesis_slack_25",
            "4.995 s simulated; given up at t = 4.995 s",
        ),
        Hold {
            from: 2.1,
            to: 4.0,
            limit: 0.94,
        },
        Hold {
            from: 2.1,
            to: 4.0,
            limit: 2.0,
        },
        Hold {
            from: 2.1,
            to: 4.0,
            limit: 60.0,
        },
    );
}

/// Step 114h (the continuation log): the lifted prosthetic foot, swung back under the chair,
/// strikes the seat's underside at about 2.47 s. The trajectory records that force as the
/// chair's part of the foot's (about -143 N, pointing down), and the foot's ground load stays at
/// or above zero.
#[test]
fn continuation_step_114h_reproduces_and_its_foot_strikes_the_chair_not_the_ground() {
    let trajectory = replay_table(
        "114h_c7_rise_abductors",
        "2.720 s simulated; given up at t = 2.720 s",
    );
    let chair = column(&trajectory, "foot_l_chair_force_y").unwrap();
    assert!(
        least(&chair) < -100.0,
        "the chair's least push {}",
        least(&chair)
    );
    let ground = ground_load(&trajectory, "foot_l").unwrap();
    assert!(
        least(&ground) > -1e-6,
        "ground load reaches {} N",
        least(&ground)
    );
}

/// The simulated time (s) in `eval`'s score line, `score X (T s simulated; …`.
fn simulated_time(printed: &str) -> f64 {
    let line = printed.lines().next().unwrap_or("");
    let after = line.split('(').nth(1).unwrap_or("");
    match after.split(' ').next().map(str::parse::<f64>) {
        Some(Ok(t)) => t,
        _ => panic!("no simulated time in `{line}`"),
    }
}

#[test]
fn continuation_step_120_reproduces_and_keeps_the_prosthetic_foot_down_longer_than_step_117() {
    let trajectory = replay_table(
        "120_c7_foot_down",
        "2.218 s simulated; given up at t = 2.218 s (calcn_l lifted more than 0.02 m))",
    );
    // Before the lift it stood with the prosthetic foot on the ground and carrying load.
    let pelvis = column(&trajectory, "pelvis_ty").unwrap();
    let load = ground_load(&trajectory, "foot_l").unwrap();
    let stood_on_it = pelvis
        .iter()
        .zip(&load)
        .any(|(&p, &f)| p >= 0.88 && f > 20.0);
    assert!(
        stood_on_it,
        "never up with the prosthetic foot carrying 20 N"
    );
    // Step 117's best under step 120's rule lifts the foot more than half a second sooner.
    let out = common::Scratch::new("step-117-under-step-120");
    let printed = eval(
        &common::path("results/prosthesis/continuation/117_c7_rise_residual_small/best.par"),
        Some(&common::path("scenarios/continuation/120_c7_foot_down.ron")),
        &out,
        &[],
    );
    assert!(
        printed.contains("calcn_l lifted more than 0.02 m"),
        "{printed}"
    );
    let t = simulated_time(&printed);
    assert!(t < 2.218 - 0.5, "step 117's best given up at {t} s");
}
