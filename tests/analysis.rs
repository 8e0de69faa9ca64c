//! Analysis functions on synthetic signals with known answers, and the report on a committed
//! trajectory.

mod common;

use sts_opt::analysis::*;
use sts_opt::balance::BalanceCheck;
use sts_opt::objective::DivergenceSpec;
use sts_opt::output::{Table, read_table};
use sts_opt::report::{Extras, PLOTS, analyse, balance_section, normalised_time, write_report};

fn extras(title: &str) -> Extras<'_> {
    Extras {
        title,
        ..Extras::default()
    }
}

fn times(n: usize, dt: f64) -> Vec<f64> {
    (0..n).map(|i| i as f64 * dt).collect()
}

#[test]
fn seat_off_is_where_the_seat_force_vanishes_for_good() {
    let t = times(200, 0.01);
    let f: Vec<f64> = t
        .iter()
        .map(|&t| if t < 0.47 { 700.0 - 1000.0 * t } else { 0.0 })
        .collect();
    assert_eq!(seat_off(&t, &f, 1e-6, 0.1), Some(t[47]));
    assert_eq!(
        seat_off(&t, &vec![0.0; 200], 1e-6, 0.1),
        None,
        "never loaded"
    );
    // A bounce while settling (zero for 0.04 s at 0.03 s, then loaded again) is not seat-off.
    let bounced: Vec<f64> = t
        .iter()
        .zip(&f)
        .map(|(&t, &f)| if (0.03..0.07).contains(&t) { 0.0 } else { f })
        .collect();
    assert_eq!(seat_off(&t, &bounced, 1e-6, 0.1), Some(t[47]));
    assert_eq!(
        seat_off(&t, &bounced, 1e-6, 0.03),
        Some(t[3]),
        "a short hold takes it"
    );
    // Zero from 1.95 s to the end of the record (less than the hold) still counts.
    let late: Vec<f64> = t
        .iter()
        .map(|&t| if t < 1.95 { 500.0 } else { 0.0 })
        .collect();
    assert_eq!(seat_off(&t, &late, 1e-6, 0.1), Some(t[195]));
}

#[test]
fn end_of_motion_needs_the_height_held() {
    let t = times(300, 0.01);
    // Reaches 0.93 m at 0.9 s, dips at 1.0 s, reaches again at 1.1 s and stays.
    let y: Vec<f64> = t
        .iter()
        .map(|&t| {
            if (0.9..1.0).contains(&t) || t >= 1.1 {
                0.94
            } else {
                0.8
            }
        })
        .collect();
    let end = end_of_motion(&t, &y, 0.93, 0.25).unwrap();
    assert!((end - 1.35).abs() < 1e-9, "{end}");
    assert!(end_of_motion(&t, &vec![0.92; 300], 0.93, 0.25).is_none());
}

#[test]
fn phase_ratio_asymmetry_and_fits() {
    assert!((phase_ratio(0.0, 0.47, 1.18) - (1.0 - 0.71 / 1.18)).abs() < 1e-12);
    assert!((degree_of_asymmetry(600.0, 400.0) - 20.0).abs() < 1e-12);
    assert!((degree_of_asymmetry(400.0, 600.0) + 20.0).abs() < 1e-12);
    let x: Vec<f64> = (0..50).map(|i| i as f64).collect();
    let y: Vec<f64> = x.iter().map(|v| 3.0 - 0.25 * v).collect();
    let (a, b) = linear_fit(&x, &y);
    assert!((a - 3.0).abs() < 1e-12 && (b + 0.25).abs() < 1e-12);
    // Knee moment 1.1 Nm/deg times the angle in degrees, over a window.
    let angle: Vec<f64> = (0..100)
        .map(|i| (-60.0 + 0.6 * i as f64).to_radians())
        .collect();
    let moment: Vec<f64> = angle.iter().map(|a| 5.0 + 1.1 * a.to_degrees()).collect();
    let (k, c) = quasi_stiffness(&angle, &moment, &(20..80).collect::<Vec<_>>());
    assert!((k - 1.1).abs() < 1e-9 && (c - 5.0).abs() < 1e-9);
}

#[test]
fn normalised_time_maps_phases_to_percent() {
    let t = [0.0, 0.25, 0.5, 0.75, 1.0];
    assert_eq!(
        normalised_time(&t, 0.5, 1.0),
        vec![0.0, 50.0, 100.0, 150.0, 200.0]
    );
}

#[test]
fn net_joint_moment_is_force_times_moment_arm_plus_torques() {
    let m = common::model("scenarios/models/baseline.ron");
    let q = m.initial_coordinates();
    let mut labels = sts_opt::output::trajectory_labels(&m);
    labels.truncate(labels.len());
    let mut row = vec![0.0; labels.len()];
    for (d, dof) in m.dofs.iter().enumerate() {
        row[labels.iter().position(|l| *l == dof.name).unwrap()] = q[d];
    }
    let vasti = m.muscle_index("vasti_r").unwrap();
    row[labels.iter().position(|l| l == "vasti_r.force").unwrap()] = 1000.0;
    row[labels
        .iter()
        .position(|l| l == "knee_angle_r.limit_torque")
        .unwrap()] = -7.0;
    let t = Table {
        labels,
        rows: vec![row],
    };
    let moments = net_joint_moments(&m, &t).unwrap();
    let knee = m.dof_index("knee_angle_r").unwrap();
    let expected = 1000.0 * sts_opt::model::kinematics::moment_arm(&m, vasti, knee, &q) - 7.0;
    let got = moments.series("knee_angle_r.moment").unwrap()[0];
    assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    assert!(got > 20.0, "vasti extend the knee");
    assert_eq!(moments.series("hip_flexion_r.moment").unwrap()[0], 0.0);
}

#[test]
fn report_on_a_committed_trajectory_writes_every_plot_and_the_right_numbers() {
    let m = common::model("scenarios/models/baseline.ron");
    let t = read_table(&common::path("tests/data/rise.csv")).unwrap();
    let dir = common::Scratch::new("report");
    let history: Vec<sts_opt::optim::run::HistoryRow> = (1..=3)
        .map(|g| sts_opt::optim::run::HistoryRow {
            round: 0,
            member: 0,
            generation: g,
            evaluations: 20 * g,
            best: 10.0 / g as f64,
            generation_best: 10.0 / g as f64,
            median: 20.0,
            sigma: 0.3,
            evals_per_s: 10.0,
        })
        .collect();
    let a = write_report(&dir, &m, &t, None, &history, &extras("test")).unwrap();
    for p in PLOTS {
        let svg = std::fs::read_to_string(dir.join(p)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("<path"), "{p}");
    }
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        md.contains(
            "3 generations × 1 member(s), 60 evaluations, 6 s of evaluation wall time (10.0 evaluations/s)"
        ),
        "{md}"
    );
    // Independent recomputation of a few numbers from the raw columns.
    let time = t.series("time").unwrap();
    let seat = t.series("seat_force_y").unwrap();
    let first_loaded = seat.iter().position(|&f| f > 1e-6).unwrap();
    let so = (first_loaded..seat.len())
        .find(|&i| {
            (i..seat.len())
                .take_while(|&j| time[j] - time[i] <= sts_opt::report::SEAT_OFF_HOLD + 1e-9)
                .all(|j| seat[j] <= 1e-6)
        })
        .map(|i| time[i])
        .unwrap();
    assert_eq!(a.seat_off, Some(so));
    assert!(md.contains(&format!("| seat-off | {so:.3} s |")), "{md}");
    let (r, l) = (
        t.series("foot_r_force_y").unwrap(),
        t.series("foot_l_force_y").unwrap(),
    );
    let idx: Vec<usize> = (0..time.len()).filter(|&i| time[i] >= so).collect();
    let (pr, pl) = (peak(&r, &idx), peak(&l, &idx));
    if a.end.is_none() {
        assert!((a.grf_doa - degree_of_asymmetry(pr, pl)).abs() < 1e-9);
    }
    assert!(md.contains(&format!(
        "| DoA vertical GRF (right = S) | {:.1} % |",
        a.grf_doa
    )));
    // Final knee flexion: mean over the last 0.5 s, degrees, flexion positive.
    let knee = t.series("knee_angle_r").unwrap();
    let end_t = *time.last().unwrap();
    let last: Vec<usize> = (0..time.len())
        .filter(|&i| time[i] >= end_t - 0.5 - 1e-9)
        .collect();
    let flexion = -last.iter().map(|&i| knee[i]).sum::<f64>() / last.len() as f64 * 180.0
        / std::f64::consts::PI;
    assert!(
        (a.final_knee_flexion[0] - flexion).abs() < 0.05,
        "{} vs {flexion}",
        a.final_knee_flexion[0]
    );
    // The intact foot's share while standing, summed over first to last frame at 0.88 m.
    let ty = t.series("pelvis_ty").unwrap();
    let up: Vec<usize> = (0..time.len()).filter(|&i| ty[i] >= 0.88).collect();
    let (a0, b0) = (up[0], *up.last().unwrap());
    let (sr, sl) = (
        r[a0..=b0].iter().sum::<f64>(),
        l[a0..=b0].iter().sum::<f64>(),
    );
    assert!(
        md.contains(&format!(
            "| intact foot's share of the feet's vertical ground load while at or above 0.88 m | {:.3} |",
            sr / (sr + sl)
        )),
        "{md}"
    );
    assert_eq!(a.reached_088, Some(time[a0]));
    assert!(md.contains("Differences: "), "{md}");
    // The criteria as judged over 0–5 s, each shown with its outcome.
    let c = criteria(&t, CRITERIA_HORIZON).unwrap();
    assert_eq!(a.criteria.as_ref(), Some(&c));
    assert!(md.contains("Judged over 0–5.0 s"), "{md}");
    for (name, ok) in c.met() {
        let row = format!("| {name} | {} |", if ok { "yes" } else { "**no**" });
        assert!(md.contains(&row), "{row} in {md}");
    }
    if a.end.is_none() {
        assert!(
            md.contains(&format!(
                "with the knees flexed {:.0}°",
                a.final_knee_flexion[0]
            )),
            "{md}"
        );
    }
    let (a2, _) = analyse(&m, &t).unwrap();
    // Against itself, every compensation difference is zero (or `—` for an event not reached).
    let table = sts_opt::report::compensation(&a2, &a2);
    assert!(!table.contains("NaN"), "{table}");
    assert!(table.contains("| DoA peak knee moment |"));
    for line in table
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| quantity"))
    {
        let last = line.trim_end_matches(" |").rsplit("| ").next().unwrap();
        assert!(last.starts_with("+0.00") || last.starts_with("—"), "{line}");
    }
    assert_eq!(
        a2.peak_muscle_forces["vasti_r"],
        t.series("vasti_r.force")
            .unwrap()
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    );
}

#[test]
fn passive_joint_stiffness_and_damping_are_recovered_from_the_recorded_torque() {
    let m = common::model("scenarios/models/prosthesis.ron");
    let (k, c) = (8.2, 1.4); // Nm/rad, Nm·s/rad
    let t = times(500, 0.01);
    let mut labels = vec!["time".to_string()];
    for d in ["knee_angle_l", "ankle_angle_l"] {
        labels.extend([
            d.to_string(),
            format!("{d}_speed"),
            format!("{d}.passive_torque"),
        ]);
    }
    let rows = t
        .iter()
        .map(|&t| {
            let (q, qd) = (-0.8 + 0.6 * (3.0 * t).sin(), 1.8 * (3.0 * t).cos());
            // The knee moves; the ankle is held still, so its k and c cannot be told apart.
            vec![t, q, qd, -k * q - c * qd, 0.1, 0.0, -k * 0.1]
        })
        .collect();
    let fits = passive_joint_fits(&m, &Table { labels, rows }).unwrap();
    assert_eq!(fits.len(), 1, "{fits:?}");
    assert_eq!(fits[0].dof, "knee_angle_l");
    assert!((fits[0].stiffness - k).abs() < 1e-9, "{fits:?}");
    assert!((fits[0].damping - c).abs() < 1e-9, "{fits:?}");
}

#[test]
fn a_hydraulic_knee_has_its_flexion_and_extension_damping_recovered_apart() {
    // The knee damps flexion (q̇ < 0) with 3.5 and extension with 0.4 Nm·s/rad: the fit of a model
    // whose knee damps the directions differently recovers both, and the single damping fitted
    // to the same motion with the symmetric model is neither.
    let mut m = (*common::model("scenarios/models/prosthesis.ron")).clone();
    let (k, c_extending, c_flexing) = (8.2, 0.4, 3.5);
    let t = times(500, 0.01);
    let labels = [
        "time",
        "knee_angle_l",
        "knee_angle_l_speed",
        "knee_angle_l.passive_torque",
    ]
    .map(String::from)
    .to_vec();
    let rows: Vec<Vec<f64>> = t
        .iter()
        .map(|&t| {
            let (q, qd) = (-0.8 + 0.6 * (3.0 * t).sin(), 1.8 * (3.0 * t).cos());
            let c = if qd < 0.0 { c_flexing } else { c_extending };
            vec![t, q, qd, -k * q - c * qd]
        })
        .collect();
    m.passive_joints
        .retain(|p| m.dofs[p.dof].name == "knee_angle_l");
    let table = Table { labels, rows };
    let symmetric = passive_joint_fits(&m, &table).unwrap();
    assert_eq!(symmetric[0].damping_decreasing, None);
    assert!(
        (symmetric[0].damping - c_extending).abs() > 0.5,
        "{symmetric:?}"
    );
    m.passive_joints[0].damping_decreasing = Some(1.0);
    let fits = passive_joint_fits(&m, &table).unwrap();
    assert!((fits[0].stiffness - k).abs() < 1e-9, "{fits:?}");
    assert!((fits[0].damping - c_extending).abs() < 1e-9, "{fits:?}");
    let flexing = fits[0].damping_decreasing.expect("two dampings fitted");
    assert!((flexing - c_flexing).abs() < 1e-9, "{fits:?}");
}

fn stand_table(pelvis: impl Fn(f64) -> f64) -> Table {
    let labels = [
        "time",
        "pelvis_ty",
        "pelvis_tilt",
        "pelvis_list",
        "com_x",
        "calcn_r_x",
        "foot_r_force_y",
        "foot_l_force_y",
    ];
    let rows = times(300, 0.01)
        .into_iter()
        .map(|t| {
            // The COM moves from 0.2 m to 0.5 m; the heel is at 0.4 m; the intact foot carries
            // 600 N and the prosthetic foot 200 N.
            vec![t, pelvis(t), 0.1, -0.05, 0.2 + 0.1 * t, 0.4, 600.0, 200.0]
        })
        .collect();
    Table {
        labels: labels.iter().map(|l| l.to_string()).collect(),
        rows,
    }
}

#[test]
fn stand_measures_find_the_standing_interval_share_and_com() {
    let t = stand_table(|t| if (1.5..=2.2).contains(&t) { 0.9 } else { 0.6 });
    let m = stand_measures(&t, STANDING_PELVIS_HEIGHT).unwrap();
    let (from, to) = m.standing.unwrap();
    assert!(
        (from - 1.5).abs() < 1e-9 && (to - 2.2).abs() < 1e-9,
        "{from} {to}"
    );
    assert!(!m.standing_at_end);
    assert!((m.intact_share.unwrap() - 0.75).abs() < 1e-12);
    // Farthest forward while standing: at 2.2 s, 0.2 + 0.22 - 0.4 = 0.02 m ahead of the heel.
    let (ahead, at) = m.com_ahead_of_intact_heel.unwrap();
    assert!(
        (ahead - 0.02).abs() < 1e-9 && (at - 2.2).abs() < 1e-9,
        "{ahead} {at}"
    );
    assert_eq!(m.final_pelvis_tilt_list, (0.1, -0.05));
    let text = stand_text(&m);
    assert!(text.contains("from 1.500 to 2.200 s, then down"), "{text}");
    assert!(text.contains("0.020 m ahead of"), "{text}");

    let held = stand_measures(&stand_table(|t| 0.6 + 0.2 * t), 0.88).unwrap();
    assert!(held.standing_at_end, "{held:?}");
    let never = stand_measures(&stand_table(|_| 0.6), 0.88).unwrap();
    assert_eq!((never.standing, never.intact_share), (None, None));
    assert!(stand_text(&never).contains("never standing"));
}

#[test]
fn a_foot_on_the_chair_is_not_ground_load() {
    let standing = |t: f64| if (1.5..=2.2).contains(&t) { 0.9 } else { 0.6 };
    let mut t = stand_table(standing);
    assert_eq!(
        ground_load(&t, "foot_l").unwrap(),
        vec![200.0; 300],
        "without a chair column, all of the force is ground load"
    );
    // The prosthetic foot's 200 N is 300 N from the ground and -100 N from the chair (struck
    // from below); the intact foot rests 100 N of its 600 N on the seat's edge.
    t.labels.push("foot_l_chair_force_y".into());
    t.labels.push("foot_r_chair_force_y".into());
    for row in &mut t.rows {
        row.extend([-100.0, 100.0]);
    }
    assert_eq!(ground_load(&t, "foot_l").unwrap(), vec![300.0; 300]);
    assert_eq!(ground_load(&t, "foot_r").unwrap(), vec![500.0; 300]);
    let m = stand_measures(&t, STANDING_PELVIS_HEIGHT).unwrap();
    assert!(
        (m.intact_share.unwrap() - 500.0 / 800.0).abs() < 1e-12,
        "{m:?}"
    );
    assert!(
        ground_load(&t, "seat").is_err(),
        "a group without columns is an error"
    );
}

/// A 6 s record (10 ms frames) for the criteria: the pelvis, the left calcaneus's forward
/// position and the left foot's ground load as functions of time; the right foot stays put at
/// 500 N.
fn criteria_table(
    pelvis: impl Fn(f64) -> f64,
    left_x: impl Fn(f64) -> f64,
    left_load: impl Fn(f64) -> f64,
) -> Table {
    let labels = [
        "time",
        "pelvis_ty",
        "calcn_r_x",
        "calcn_r_z",
        "calcn_l_x",
        "calcn_l_z",
        "foot_r_force_y",
        "foot_l_force_y",
    ];
    let rows = times(601, 0.01)
        .into_iter()
        .map(|t| vec![t, pelvis(t), 0.1, 0.1, left_x(t), -0.1, 500.0, left_load(t)])
        .collect();
    Table {
        labels: labels.iter().map(|l| l.to_string()).collect(),
        rows,
    }
}

#[test]
fn criteria_are_judged_over_the_first_five_seconds_only() {
    let risen = |t: f64| if t >= 1.2 { 0.9 } else { 0.6 };
    let still = |_: f64| 0.2;
    let loaded = |_: f64| 200.0;
    // Met over 0–5 s even though, after 5 s, the foot slides 5 cm, is lifted and the pelvis drops.
    let late = criteria_table(
        |t| if t > 5.2 { 0.5 } else { risen(t) },
        |t| if t > 5.1 { 0.25 } else { 0.2 },
        |t| if t > 5.05 { 0.0 } else { 200.0 },
    );
    let c = criteria(&late, CRITERIA_HORIZON).unwrap();
    assert_eq!(c.reached_standing, Some(1.2));
    assert!(c.recorded_to_horizon() && c.record_end == 6.0, "{c:?}");
    assert!(
        (c.pelvis_height_at_horizon.unwrap() - 0.9).abs() < 1e-12,
        "{c:?}"
    );
    assert_eq!(c.foot_load_at_horizon, Some([500.0, 200.0]));
    assert!(c.foot_slide[0] < 1e-12 && c.foot_slide[1] < 1e-12, "{c:?}");
    assert!(c.all_met(), "{c:?}");
    assert!(
        criteria_text(&c).ends_with(": all met\n"),
        "{}",
        criteria_text(&c)
    );
    // The same record judged over 6 s fails three criteria.
    let whole = criteria(&late, 6.0).unwrap();
    let failed: Vec<&str> = whole.met().iter().filter(|m| !m.1).map(|m| m.0).collect();
    assert_eq!(failed.len(), 3, "{failed:?}");
    assert!((whole.foot_slide[1] - 0.05).abs() < 1e-12, "{whole:?}");

    // Each criterion fails alone.
    let slides = criteria_table(risen, |t| 0.2 + 0.01 * t, loaded);
    let c = criteria(&slides, CRITERIA_HORIZON).unwrap();
    assert!((c.foot_slide[1] - 0.05).abs() < 1e-9, "{c:?}");
    assert_eq!(c.met().map(|m| m.1), [true, true, true, false]);
    assert!(
        criteria_text(&c).contains("not met: no foot slides more than 2 cm"),
        "{}",
        criteria_text(&c)
    );
    let late_rise = criteria_table(|t| if t >= 1.6 { 0.9 } else { 0.6 }, still, loaded);
    let c = criteria(&late_rise, CRITERIA_HORIZON).unwrap();
    assert_eq!(c.met().map(|m| m.1), [false, true, true, true]);
    let falls = criteria_table(
        |t| if (1.2..4.7).contains(&t) { 0.9 } else { 0.6 },
        still,
        loaded,
    );
    let c = criteria(&falls, CRITERIA_HORIZON).unwrap();
    assert_eq!(c.met().map(|m| m.1), [true, false, true, true]);
    let lifted = criteria_table(risen, still, |t| if t > 4.9 { 0.0 } else { 200.0 });
    let c = criteria(&lifted, CRITERIA_HORIZON).unwrap();
    assert_eq!(c.met().map(|m| m.1), [true, true, false, true]);
    // A record that ends before the horizon (given up) is neither balanced to it nor loaded at
    // it, even standing at its end; its figures say where it ends.
    let short = Table {
        labels: late.labels.clone(),
        rows: late.rows[..=300].to_vec(),
    };
    let c = criteria(&short, CRITERIA_HORIZON).unwrap();
    assert!(!c.recorded_to_horizon());
    assert_eq!(
        (c.pelvis_height_at_horizon, c.foot_load_at_horizon),
        (None, None)
    );
    assert_eq!(c.met().map(|m| m.1), [true, false, false, true]);
    assert!(
        criteria_figures(&c).contains("the record ends at 3.000 s"),
        "{}",
        criteria_figures(&c)
    );
}

#[test]
fn a_report_scored_on_several_models_says_whose_terms_it_lists() {
    let m = common::model("scenarios/models/baseline.ron");
    let t = read_table(&common::path("tests/data/rise.csv")).unwrap();
    let term = |name: &str, weighted: f64| sts_opt::objective::Term {
        name: name.into(),
        value: weighted,
        weighted,
    };
    let score = sts_opt::objective::Score {
        total: 2.25,
        terms: vec![term("task", 1.0), term("metabolic", 0.5)],
        simulated_time: 5.0,
        reason: None,
        friction_reversals: 0,
        also_scored: vec![2.25],
        divergence_rate: None,
    };
    let dir = common::Scratch::new("report-also");
    write_report(&dir, &m, &t, Some(&score), &[], &extras("test")).unwrap();
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("total 2.250000"), "{md}");
    assert!(
        md.contains(&format!(
            "The terms are this model's (`{}`: 1.500000 in all); the total combines that with the \
             totals on the scenario's `also_scored_on` models and under its `also_scored_with` \
             perturbations (2.250000)",
            m.name
        )),
        "{md}"
    );
    // Scored on one model, the terms are the total and nothing more is said.
    let single = sts_opt::objective::Score {
        total: 1.5,
        also_scored: Vec::new(),
        ..score
    };
    write_report(&dir, &m, &t, Some(&single), &[], &extras("test")).unwrap();
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(!md.contains("also_scored_on"), "{md}");
}

#[test]
fn robustness_summaries_count_and_rank_the_samples_of_each_spread() {
    use sts_opt::robustness::{Outcome, quantile, summarise};
    assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.5), 3.0);
    assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.25), 1.75);
    assert_eq!(quantile(&[7.0], 0.75), 7.0);
    let outcome =
        |spread: f64, sample: u64, score: f64, meets: bool, until: f64, time: f64| Outcome {
            spread,
            sample,
            score,
            reason: None,
            simulated_time: time,
            meets_criteria: meets,
            standing_until: Some(until),
            foot_slide_mm: [0.0; 2],
            departs_at: (!meets).then_some(until - 1.0),
            // Measured in the reference and the 0.1 % spread only: a tenth of the score.
            divergence_rate: (spread <= 0.001).then_some(score / 10.0),
        };
    let outcomes = [
        outcome(0.0, 0, 1.0, true, 5.5, 5.5),
        outcome(0.001, 1, 4.0, true, 5.5, 5.5),
        outcome(0.001, 2, 2.0, false, 5.5, 5.5),
        outcome(0.001, 3, 9.0, false, 4.0, 4.2),
        outcome(0.01, 1, 30.0, false, 3.0, 3.3),
    ];
    let s = summarise(&outcomes, &[0.001, 0.01], 5.5);
    assert_eq!(s.len(), 2);
    assert_eq!(
        (s[0].samples, s[0].meeting_criteria, s[0].standing_at_end),
        (3, 1, 2),
        "the reference is not a sample; a rise given up is not standing at the end"
    );
    assert_eq!(s[0].score_quantiles, [2.0, 3.0, 4.0, 6.5, 9.0]);
    assert_eq!((s[0].departing, s[0].median_departure), (2, Some(3.75)));
    assert_eq!(s[0].median_divergence_rate, Some(0.4));
    assert_eq!((s[1].samples, s[1].meeting_criteria), (1, 0));
    assert_eq!(s[1].score_quantiles, [30.0; 5]);
    assert_eq!(s[1].median_divergence_rate, None);
    let csv = sts_opt::robustness::csv(&outcomes);
    assert_eq!(csv.lines().count(), 6);
    let row = csv.lines().nth(4).unwrap();
    assert!(
        row.starts_with("0.001,3,9.0,false,4.0,3.0,4.2,") && row.ends_with(",0.9"),
        "{csv}"
    );
    assert!(csv.lines().nth(5).unwrap().ends_with("\","), "{csv}");
    let text = sts_opt::robustness::summary_text(&sts_opt::robustness::Summary {
        perturbed: 3,
        seed: 1,
        reference: outcomes[0].clone(),
        spreads: s,
    });
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].contains("divergence rate 0.100/s"), "{text}");
    assert!(lines[1].ends_with("median rate (1/s)"), "{text}");
    assert!(
        lines[2].ends_with("  0.400") && lines[3].ends_with("  —"),
        "{text}"
    );
}

#[test]
fn a_sample_departs_where_its_pelvis_is_first_a_distance_from_the_reference() {
    use sts_opt::robustness::{departure, pelvis_path};
    let time = times(6, 0.5);
    let reference: Vec<[f64; 3]> = time.iter().map(|&t| [0.1 * t, 0.9, 0.0]).collect();
    // 0, 3, 6, 8 mm apart sideways (and 1 mm forward: 8.06 mm), then 12 mm.
    let path: Vec<[f64; 3]> = reference
        .iter()
        .zip([0.0, 0.003, 0.006, 0.008, 0.012, 0.02])
        .enumerate()
        .map(|(i, (p, dz))| [p[0] + if i == 3 { 0.001 } else { 0.0 }, p[1], dz])
        .collect();
    assert_eq!(departure(&time, &reference, &path, 0.01), Some(2.0));
    assert_eq!(departure(&time, &reference, &path, 0.008), Some(1.5));
    assert_eq!(departure(&time, &reference, &reference, 0.0), None);
    assert_eq!(
        departure(&time, &reference, &path[..4], 0.01),
        None,
        "only the frames both have count"
    );
    let t = Table {
        labels: ["time", "pelvis_tx", "pelvis_ty", "pelvis_tz"]
            .map(String::from)
            .to_vec(),
        rows: vec![vec![0.0, 0.1, 0.2, 0.3], vec![0.5, 0.4, 0.5, 0.6]],
    };
    assert_eq!(
        pelvis_path(&t).unwrap(),
        vec![[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]
    );
}

#[test]
fn robustness_perturbs_the_selected_parameters_by_seeded_normal_deviations() {
    use sts_opt::params::{
        ParamInit, ParameterSpace, normal_deviations, random_factors, scaled_into,
    };
    use sts_opt::robustness::{Perturbation, select};
    let a = normal_deviations(3, 1, 20_000);
    assert_eq!(a, normal_deviations(3, 1, 20_000), "seeded");
    assert_ne!(a[..5], normal_deviations(3, 2, 5)[..], "another sample");
    assert_ne!(a[..5], normal_deviations(4, 1, 5)[..], "another seed");
    assert_eq!(
        a[..5],
        normal_deviations(3, 1, 5)[..],
        "a prefix of a longer draw"
    );
    let mean = a.iter().sum::<f64>() / a.len() as f64;
    let var = a.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / a.len() as f64;
    assert!(
        mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
        "{mean} {var}"
    );

    let factors = random_factors(&[0, 2], 3, 1, 0.01);
    assert_eq!(
        factors,
        vec![(0, 1.0 + 0.01 * a[0]), (2, 1.0 + 0.01 * a[1])]
    );
    let mut y = vec![9.0];
    scaled_into(&[1.0, 2.0, 4.0], &factors, &mut y);
    assert_eq!(
        y,
        vec![1.0 * (1.0 + 0.01 * a[0]), 2.0, 4.0 * (1.0 + 0.01 * a[1])]
    );

    let mut space = ParameterSpace::default();
    for (name, std) in [
        ("phase1.a.KL", 0.1),
        ("phase1.b.KL", 0.0),
        ("prosthesis.k", 0.0),
    ] {
        space
            .add(name.into(), ParamInit(1.0, std, 0.0, 2.0))
            .unwrap();
    }
    assert_eq!(select(&space, &[]).unwrap(), vec![0], "the free ones");
    assert_eq!(
        select(&space, &["prosthesis.*".into(), "*.b.*".into()]).unwrap(),
        vec![1, 2],
        "locked ones too, by pattern"
    );
    let e = select(&space, &["phase2.*".into()]).unwrap_err();
    assert!(e.contains("`phase2.*` matches no parameter"), "{e}");
    let locked = {
        let mut s = space.clone();
        s.params[0].std = 0.0;
        s
    };
    assert!(select(&locked, &[]).unwrap_err().contains("none free"));

    let p = |spreads: Vec<f64>, samples: usize| Perturbation {
        spreads,
        samples,
        seed: 1,
        selected: vec![0],
    };
    assert_eq!(p(vec![0.001, 0.1], 1).problem(), None);
    for bad in [vec![], vec![0.001, 0.0], vec![0.2], vec![f64::NAN]] {
        assert!(p(bad.clone(), 1).problem().is_some(), "{bad:?}");
    }
    assert!(p(vec![0.001], 0).problem().unwrap().contains("at least 1"));
}

fn balance_check(
    rate: Option<f64>,
    standing_to: f64,
    stopped: Option<&str>,
    com: [f64; 2],
) -> BalanceCheck {
    BalanceCheck {
        horizon: 5.5,
        until: 11.0,
        nudge: Some(DivergenceSpec {
            nudge_time: 2.0,
            actuator: "lumbar_extension".into(),
            torque: 1e-3,
            start_time: 2.5,
            end_time: Some(5.5),
            max_rate: 0.0,
            weight: 0.0,
        }),
        rate,
        simulated: if stopped.is_some() {
            standing_to + 0.3
        } else {
            11.0
        },
        stopped: stopped.map(String::from),
        stand: StandMeasures {
            height: STANDING_PELVIS_HEIGHT,
            standing: Some((1.5, standing_to)),
            standing_at_end: stopped.is_none(),
            intact_share: Some(0.8),
            com_ahead_of_intact_heel: None,
            final_pelvis_tilt_list: (0.0, 0.0),
        },
        com_over_feet_at_end: com,
        prosthesis: true,
    }
}

/// The balance section says which way a stand that ends after the horizon went, how fast a
/// nudge grows, and calls a negative rate stable.
#[test]
fn the_balance_section_reads_the_check() {
    let fell = balance_check(
        Some(2.05),
        5.61,
        Some("given up at t = 5.945 s (pelvis still below the give-up height)"),
        [0.01, -0.098],
    );
    assert!(!fell.holds());
    assert_eq!(fell.direction(), "to the left (prosthetic) side");
    let s = balance_section(&fell);
    assert!(
        s.contains("simulated on to 11.0 s (the horizon is 5.5 s)"),
        "{s}"
    );
    assert!(
        s.contains("0.001 Nm more `lumbar_extension` torque for one step at 2.000 s"),
        "{s}"
    );
    assert!(s.contains("fitted over 2.500–5.500 s"), "{s}");
    assert!(
        s.contains("| 2.050 /s: unstable, a deviation grows e-fold in 0.49 s |"),
        "{s}"
    );
    assert!(s.contains("| until 5.610 s, then down |"), "{s}");
    assert!(s.contains("5.910 s (given up at t = 5.945 s"), "{s}");
    assert!(s.contains("went to the left (prosthetic) side"), "{s}");
    let held = balance_check(Some(-0.8), 11.0, None, [0.03, 0.01]);
    assert!(held.holds());
    assert_eq!(held.direction(), "forward");
    let s = balance_section(&held);
    assert!(
        s.contains("| -0.800 /s: stable, a deviation decays e-fold in 1.25 s |"),
        "{s}"
    );
    assert!(s.contains("| to the end (11.000 s) |"), "{s}");
    assert!(s.contains("drifted forward"), "{s}");
    let symmetric = BalanceCheck {
        prosthesis: false,
        ..fell
    };
    assert_eq!(symmetric.direction(), "to the left");
}
