//! `report`: a readable account of one simulated rise: events, asymmetries, stiffness, peaks and
//! ranges computed from the trajectory (none typed in), compared with the thesis and with
//! measurements, plus SVG plots. Reads trajectories and run files; never runs the optimiser.

use crate::analysis::*;
use crate::balance::BalanceCheck;
use crate::model::{DofKind, Model};
use crate::objective::Score;
use crate::optim::run::HistoryRow;
use crate::output::{Table, write_atomic};
use crate::svg::{Chart, Series, grid};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Everything computed about a rise.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Analysis {
    /// Seat-off time (s).
    pub seat_off: Option<f64>,
    /// End of the motion (s): pelvis ≥ 0.93 m held 0.25 s, plus 0.25 s.
    pub end: Option<f64>,
    /// Phase ratio P1.
    pub phase_ratio: Option<f64>,
    /// Time the pelvis first reaches 0.88 m (s).
    pub reached_088: Option<f64>,
    /// How long and how well it stands: interval at 0.88 m, intact share, COM against the intact
    /// heel (absent from analysis files written before it existed).
    #[serde(default)]
    pub stand: Option<StandMeasures>,
    /// Simulated time (s).
    pub duration: f64,
    /// Mean pelvis height over the last 0.5 s (m).
    pub final_pelvis_height: f64,
    /// Mean knee flexion over the last 0.5 s (deg, positive = flexed), right then left.
    #[serde(default)]
    pub final_knee_flexion: [f64; 2],
    /// Largest horizontal displacement of each foot from its start (m), right then left.
    pub foot_slide: [f64; 2],
    /// Vertical ground load on each foot at the end (N, [`ground_load`]), right then left.
    pub final_foot_load: [f64; 2],
    /// Peak vertical GRF per foot (N, ground only: [`ground_load`]) from seat-off to the end,
    /// right then left.
    pub peak_grf: [f64; 2],
    /// DoA of peak vertical GRF (%, right = sound side).
    pub grf_doa: f64,
    /// Peak knee extension moment per side (Nm).
    pub peak_knee_moment: [f64; 2],
    /// Peak hip extension moment per side (Nm).
    pub peak_hip_moment: [f64; 2],
    /// DoA of peak knee moments (%).
    pub knee_doa: f64,
    /// DoA of peak hip moments (%).
    pub hip_doa: f64,
    /// Knee quasi-stiffness (Nm/deg) and intercept per side, seat-off to end.
    pub knee_quasi_stiffness: [(f64, f64); 2],
    /// Peak absolute net moment per DoF (Nm).
    pub peak_moments: BTreeMap<String, f64>,
    /// Peak muscle force per muscle (N).
    pub peak_muscle_forces: BTreeMap<String, f64>,
    /// Range (min, max) of every DoF: degrees for rotations, m for translations.
    pub ranges: BTreeMap<String, (f64, f64)>,
    /// Stiffness and damping of the passive (prosthetic) joints, fitted to their recorded torque.
    #[serde(default)]
    pub passive_joints: Vec<PassiveJointFit>,
    /// The baseline's criteria figures over the first [`CRITERIA_HORIZON`] seconds (absent from
    /// analysis files written before they were judged over a fixed window).
    #[serde(default)]
    pub criteria: Option<Criteria>,
}

fn idx_all(n: usize) -> Vec<usize> {
    (0..n).collect()
}

/// How long (s) the seat force must stay zero for the model to have left the seat.
pub const SEAT_OFF_HOLD: f64 = 0.1;

/// Analyses a trajectory of `model` (right = sound side, left = prosthetic side).
pub fn analyse(model: &Model, t: &Table) -> Result<(Analysis, Table), String> {
    let time = column(t, "time")?;
    let seat = column(t, "seat_force_y")?;
    let ty = column(t, "pelvis_ty")?;
    let seat_off = seat_off(&time, &seat, 1e-6, SEAT_OFF_HOLD);
    let end = end_of_motion(&time, &ty, 0.93, 0.25);
    let phase_ratio = match (seat_off, end) {
        (Some(s), Some(e)) => Some(phase_ratio(time[0], s, e)),
        _ => None,
    };
    let duration = *time.last().unwrap_or(&0.0);
    let motion = window(&time, seat_off.unwrap_or(time[0]), end.unwrap_or(duration));
    let whole = idx_all(time.len());
    let moments = net_joint_moments(model, t)?;
    let mcol = |d: &str| column(&moments, &format!("{d}.moment"));
    let sides = ["r", "l"];
    let mut peak_grf = [0.0; 2];
    let mut foot_slide = [0.0; 2];
    let mut final_foot_load = [0.0; 2];
    let mut peak_knee_moment = [0.0; 2];
    let mut peak_hip_moment = [0.0; 2];
    let mut knee_quasi_stiffness = [(0.0, 0.0); 2];
    for (k, s) in sides.iter().enumerate() {
        let grf = ground_load(t, &format!("foot_{s}"))?;
        peak_grf[k] = peak(&grf, &motion);
        final_foot_load[k] = *grf.last().unwrap_or(&0.0);
        foot_slide[k] = calcaneus_slide(t, s, &whole)?;
        let knee = mcol(&format!("knee_angle_{s}"))?;
        peak_knee_moment[k] = peak(&knee, &motion).max(0.0);
        let hip = mcol(&format!("hip_flexion_{s}"))?;
        let hip_ext: Vec<f64> = hip.iter().map(|v| -v).collect();
        peak_hip_moment[k] = peak(&hip_ext, &motion).max(0.0);
        let angle = column(t, &format!("knee_angle_{s}"))?;
        knee_quasi_stiffness[k] = quasi_stiffness(&angle, &knee, &motion);
    }
    let stand = stand_measures(t, STANDING_PELVIS_HEIGHT)?;
    let reached_088 = stand.standing.map(|(from, _)| from);
    let last = window(&time, duration - 0.5, duration);
    let final_pelvis_height = mean(&ty, &last);
    let mut final_knee_flexion = [0.0; 2];
    for (k, side) in ["r", "l"].iter().enumerate() {
        let knee = column(t, &format!("knee_angle_{side}"))?;
        final_knee_flexion[k] = -mean(&knee, &last) * 180.0 / std::f64::consts::PI;
    }
    let mut peak_moments = BTreeMap::new();
    for d in &model.dofs {
        if d.kind == DofKind::Rotation && model.joints[d.joint].parent.is_some() {
            peak_moments.insert(d.name.clone(), peak_abs(&mcol(&d.name)?, &motion));
        }
    }
    let mut peak_muscle_forces = BTreeMap::new();
    for m in &model.muscles {
        peak_muscle_forces.insert(
            m.name.clone(),
            peak(&column(t, &format!("{}.force", m.name))?, &whole),
        );
    }
    let mut ranges = BTreeMap::new();
    for d in &model.dofs {
        let v = column(t, &d.name)?;
        let scale = if d.kind == DofKind::Rotation {
            180.0 / std::f64::consts::PI
        } else {
            1.0
        };
        let lo = v.iter().fold(f64::INFINITY, |a, &b| a.min(b)) * scale;
        let hi = v.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b)) * scale;
        ranges.insert(d.name.clone(), (lo, hi));
    }
    let a = Analysis {
        seat_off,
        end,
        phase_ratio,
        reached_088,
        stand: Some(stand),
        duration,
        final_pelvis_height,
        final_knee_flexion,
        foot_slide,
        final_foot_load,
        peak_grf,
        grf_doa: degree_of_asymmetry(peak_grf[0], peak_grf[1]),
        peak_knee_moment,
        peak_hip_moment,
        knee_doa: degree_of_asymmetry(peak_knee_moment[0], peak_knee_moment[1]),
        hip_doa: degree_of_asymmetry(peak_hip_moment[0], peak_hip_moment[1]),
        knee_quasi_stiffness,
        peak_moments,
        peak_muscle_forces,
        ranges,
        passive_joints: passive_joint_fits(model, t)?,
        criteria: Some(criteria(t, CRITERIA_HORIZON)?),
    };
    Ok((a, moments))
}

/// Normalised time: P1 (start → seat-off) maps to 0–100 %, P2+P3 (seat-off → end) to 100–200 %.
pub fn normalised_time(time: &[f64], seat_off: f64, end: f64) -> Vec<f64> {
    time.iter()
        .map(|&t| {
            if t <= seat_off {
                100.0 * (t - time[0]) / (seat_off - time[0])
            } else {
                100.0 + 100.0 * (t - seat_off) / (end - seat_off)
            }
        })
        .collect()
}

/// Files the report writes (`history.svg` only when a history is given).
pub const PLOTS: [&str; 6] = [
    "joint_angles.svg",
    "ground_reaction.svg",
    "activations.svg",
    "muscle_forces.svg",
    "knee_moment_angle.svg",
    "history.svg",
];

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or("not reached".to_string(), |v| format!("{v:.3} {unit}"))
}

/// What a report adds to the analysis of its own trajectory.
#[derive(Debug, Clone, Copy, Default)]
pub struct Extras<'a> {
    /// The report's heading.
    pub title: &'a str,
    /// The baseline result's analysis: adds the compensation section.
    pub baseline: Option<&'a Analysis>,
    /// A balance check of the same parameters: adds the balance section.
    pub balance: Option<&'a BalanceCheck>,
}

/// Writes `report.md`, `analysis.json` and the SVG plots into `dir`.
pub fn write_report(
    dir: &Path,
    model: &Model,
    t: &Table,
    score: Option<&Score>,
    history: &[HistoryRow],
    extras: &Extras,
) -> Result<Analysis, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let (a, moments) = analyse(model, t)?;
    let time = column(t, "time")?;
    let (x, x_label, markers) = match (a.seat_off, a.end) {
        (Some(s), Some(e)) if e > s => {
            let mut n = normalised_time(&time, s, e);
            for v in &mut n {
                *v = v.min(200.0 + 100.0 * (time.last().unwrap() - e) / (e - s));
            }
            (
                n,
                "normalised time (P1 0–100 %, P2+P3 100–200 %)".to_string(),
                vec![100.0, 200.0],
            )
        }
        _ => (time.clone(), "time (s)".to_string(), vec![]),
    };
    let deg = |c: &str| column(t, c).map(|v| v.iter().map(|r| r.to_degrees()).collect::<Vec<_>>());
    let line = |name: &str, y: Vec<f64>, dashed: bool| Series {
        name: name.to_string(),
        x: x.clone(),
        y,
        dashed,
    };
    // The prosthesis is on the left: its plots name the sides intact and prosthetic.
    let (right, left) = if model.passive_joints.is_empty() {
        ("right", "left")
    } else {
        ("intact", "prosthetic")
    };
    let mut angle_charts = Vec::new();
    for (title, stem) in [
        ("hip flexion", "hip_flexion"),
        ("hip adduction", "hip_adduction"),
        ("hip rotation", "hip_rotation"),
        ("knee angle", "knee_angle"),
        ("ankle angle", "ankle_angle"),
    ] {
        angle_charts.push(Chart {
            title: title.into(),
            x_label: x_label.clone(),
            y_label: "deg".into(),
            series: vec![
                line(right, deg(&format!("{stem}_r"))?, false),
                line(left, deg(&format!("{stem}_l"))?, true),
            ],
            markers: markers.clone(),
        });
    }
    for (title, c) in [
        ("pelvis tilt", "pelvis_tilt"),
        ("pelvis list", "pelvis_list"),
        ("lumbar extension", "lumbar_extension"),
        ("lumbar bending", "lumbar_bending"),
        ("lumbar rotation", "lumbar_rotation"),
        ("thorax extension", "thorax_extension"),
    ] {
        angle_charts.push(Chart {
            title: title.into(),
            x_label: x_label.clone(),
            y_label: "deg".into(),
            series: vec![line(c, deg(c)?, false)],
            markers: markers.clone(),
        });
    }
    angle_charts.push(Chart {
        title: "pelvis height".into(),
        x_label: x_label.clone(),
        y_label: "m".into(),
        series: vec![line("pelvis_ty", column(t, "pelvis_ty")?, false)],
        markers: markers.clone(),
    });
    let plots = dir.to_path_buf();
    let write = |name: &str, svg: String| {
        write_atomic(&plots.join(name), svg.as_bytes()).map_err(|e| format!("{name}: {e}"))
    };
    write("joint_angles.svg", grid(&angle_charts, 3))?;
    write(
        "ground_reaction.svg",
        grid(
            &[Chart {
                title: "vertical ground load of the feet, seat force".into(),
                x_label: x_label.clone(),
                y_label: "N".into(),
                series: vec![
                    line(&format!("{right} foot"), ground_load(t, "foot_r")?, false),
                    line(&format!("{left} foot"), ground_load(t, "foot_l")?, true),
                    line("seat", column(t, "seat_force_y")?, false),
                ],
                markers: markers.clone(),
            }],
            1,
        ),
    )?;
    let muscle_stems: Vec<String> = {
        let mut v: Vec<String> = model
            .muscles
            .iter()
            .map(|m| {
                m.name
                    .trim_end_matches("_r")
                    .trim_end_matches("_l")
                    .to_string()
            })
            .collect();
        v.dedup();
        let mut seen = Vec::new();
        v.retain(|s| {
            if seen.contains(s) {
                false
            } else {
                seen.push(s.clone());
                true
            }
        });
        v
    };
    for (file, quantity, unit) in [
        ("activations.svg", "activation", "activation (0–1)"),
        ("muscle_forces.svg", "force", "N"),
    ] {
        let charts: Vec<Chart> = muscle_stems
            .iter()
            .map(|stem| {
                let mut series = Vec::new();
                for (side, dashed) in [("r", false), ("l", true)] {
                    if let Ok(y) = column(t, &format!("{stem}_{side}.{quantity}")) {
                        series.push(line(if side == "r" { right } else { left }, y, dashed));
                    }
                }
                Chart {
                    title: stem.clone(),
                    x_label: x_label.clone(),
                    y_label: unit.into(),
                    series,
                    markers: markers.clone(),
                }
            })
            .collect();
        write(file, grid(&charts, 4))?;
    }
    let motion = window(
        &time,
        a.seat_off.unwrap_or(time[0]),
        a.end.unwrap_or(a.duration),
    );
    let mut knee_charts = Vec::new();
    for (k, s) in ["r", "l"].iter().enumerate() {
        let ang: Vec<f64> = motion
            .iter()
            .map(|&i| column(t, &format!("knee_angle_{s}")).map(|v| v[i].to_degrees()))
            .collect::<Result<_, _>>()?;
        let mom_all = column(&moments, &format!("knee_angle_{s}.moment"))?;
        let mom: Vec<f64> = motion.iter().map(|&i| mom_all[i]).collect();
        let (slope, intercept) = a.knee_quasi_stiffness[k];
        let (lo, hi) = ang
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        knee_charts.push(Chart {
            title: format!(
                "knee {} (seat-off to standing)",
                if k == 0 { right } else { left }
            ),
            x_label: "knee angle (deg)".into(),
            y_label: "knee moment (Nm)".into(),
            series: vec![
                Series {
                    name: "moment".into(),
                    x: ang,
                    y: mom,
                    dashed: false,
                },
                Series {
                    name: format!("fit {slope:.3} Nm/deg"),
                    x: vec![lo, hi],
                    y: vec![intercept + slope * lo, intercept + slope * hi],
                    dashed: true,
                },
            ],
            markers: vec![],
        });
    }
    write("knee_moment_angle.svg", grid(&knee_charts, 2))?;
    let hist = Chart {
        title: "optimisation history".into(),
        x_label: "evaluations".into(),
        y_label: "score".into(),
        series: {
            let mut v = Vec::new();
            let members: Vec<usize> = history
                .iter()
                .map(|h| h.member)
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect();
            for m in members {
                let rows: Vec<&HistoryRow> = history.iter().filter(|h| h.member == m).collect();
                v.push(Series {
                    name: format!("member {m} best"),
                    x: rows.iter().map(|h| h.evaluations as f64).collect(),
                    y: rows.iter().map(|h| h.best.log10()).collect(),
                    dashed: false,
                });
            }
            v
        },
        markers: vec![],
    };
    let mut hist = hist;
    hist.y_label = "log10 best score".into();
    if !history.is_empty() {
        write("history.svg", grid(&[hist], 1))?;
    }
    let mut md = markdown(model, &a, score, history, extras.title);
    if let Some(b) = extras.balance {
        md.push_str(&balance_section(b));
    }
    if let Some(b) = extras.baseline {
        md.push_str(&compensation(&a, b));
    }
    write_atomic(&dir.join("report.md"), md.as_bytes()).map_err(|e| e.to_string())?;
    write_atomic(
        &dir.join("analysis.json"),
        serde_json::to_string_pretty(&a)
            .unwrap_or_default()
            .as_bytes(),
    )
    .map_err(|e| e.to_string())?;
    Ok(a)
}

/// The balance section: how long the continued motion stands, where its centre of mass went
/// and how fast a nudge grows.
pub fn balance_section(b: &BalanceCheck) -> String {
    let mut s = String::from("\n## Balance\n\n");
    let _ = write!(
        s,
        "The same parameters simulated on to {:.1} s (the horizon is {:.1} s) with the \
         scenario's fall and give-up rules (`report --until`)",
        b.until, b.horizon
    );
    match &b.nudge {
        Some(n) => {
            let _ = writeln!(
                s,
                ", and beside them a twin given {} Nm more `{}` torque for one step at {:.3} s; \
                 the growth rate of the distance between the two centres of mass is fitted over \
                 {:.3}–{:.3} s (negative: the nudge dies out, the motion is an attractor).\n",
                n.torque,
                n.actuator,
                n.nudge_time,
                n.start_time,
                n.end_time.unwrap_or(b.horizon)
            );
        }
        None => {
            let _ = writeln!(s, " (no nudge: no torque actuator, or no time for one).\n");
        }
    }
    let _ = writeln!(s, "| quantity | value |\n|---|---|");
    let rate = match (b.rate, b.time_constant()) {
        (Some(r), Some(tau)) if r > 0.0 => {
            format!("{r:.3} /s: unstable, a deviation grows e-fold in {tau:.2} s")
        }
        (Some(r), Some(tau)) => {
            format!("{r:.3} /s: stable, a deviation decays e-fold in {tau:.2} s")
        }
        (Some(r), None) => format!("{r:.3} /s"),
        (None, _) => "—".into(),
    };
    let _ = writeln!(s, "| growth rate of a nudge | {rate} |");
    let standing = match b.stand.standing {
        Some((_, to)) if b.holds() => format!("to the end ({to:.3} s)"),
        Some((_, to)) => format!("until {to:.3} s, then down"),
        None => "never".into(),
    };
    let _ = writeln!(
        s,
        "| standing (pelvis ≥ {} m) | {standing} |",
        b.stand.height
    );
    let _ = writeln!(
        s,
        "| simulation | {:.3} s{} |",
        b.simulated,
        b.stopped
            .as_ref()
            .map_or(String::new(), |r| format!(" ({r})"))
    );
    let [x, z] = b.com_over_feet_at_end;
    let _ = writeln!(
        s,
        "| centre of mass over the feet's midpoint at the end | {x:.3} m fore-aft, {z:.3} m \
         sideways: {} {} |",
        if b.holds() { "drifted" } else { "went" },
        b.direction()
    );
    s
}

/// Optimisation cost from the history: (evaluations, wall seconds).
pub fn optimisation_cost(history: &[HistoryRow]) -> (u64, f64) {
    let evaluations = history.last().map_or(0, |h| h.evaluations);
    let mut previous = 0;
    let mut wall = 0.0;
    for h in history {
        let n = h.evaluations - previous;
        previous = h.evaluations;
        if h.evals_per_s > 0.0 {
            wall += n as f64 / h.evals_per_s;
        }
    }
    (evaluations, wall)
}

/// Where a baseline result differs from the thesis BM and from young adults, in sentences built
/// from the analysis (thresholds: 0.1 s for times, 10 deg for angles, the measured ranges).
fn baseline_differences(a: &Analysis, peak_hip_flexion: f64) -> String {
    let mut notes = Vec::new();
    if let Some(t) = a.seat_off
        && (t - 0.47).abs() > 0.1
    {
        notes.push(format!(
            "Seat-off comes {:.2} s {} than the thesis's 0.47 s.",
            (t - 0.47).abs(),
            if t > 0.47 { "later" } else { "earlier" }
        ));
    }
    if a.end.is_none() {
        notes.push(format!(
            "The end of motion is never reached: over the last 0.5 s the pelvis stands at {:.3} m, \
             below the 0.93 m threshold (young adults stand at 0.93–0.95 m), with the knees flexed \
             {:.0}° / {:.0}° (right / left), so the end time and P1 are undefined.",
            a.final_pelvis_height, a.final_knee_flexion[0], a.final_knee_flexion[1]
        ));
    }
    if (peak_hip_flexion - 67.0).abs() > 10.0 {
        let (amount, rise) = if peak_hip_flexion < 67.0 {
            ("less", "more upright")
        } else {
            ("more", "more flexed")
        };
        notes.push(format!(
            "The hips flex {:.0}° {amount} than the thesis's about 67°: a {rise} rise.",
            (peak_hip_flexion - 67.0).abs()
        ));
    }
    let grf = a.grf_doa.abs();
    notes.push(format!(
        "The vertical-GRF asymmetry ({grf:.1} %) is {} young adults' 5.7 ± 4.7 %.",
        if (1.0..=10.4).contains(&grf) {
            "within one standard deviation of"
        } else {
            "outside one standard deviation of"
        }
    ));
    format!("Differences: {}", notes.join(" "))
}

fn markdown(
    model: &Model,
    a: &Analysis,
    score: Option<&Score>,
    history: &[HistoryRow],
    title: &str,
) -> String {
    let prosthesis = !model.passive_joints.is_empty();
    let mut s = String::new();
    let _ = writeln!(s, "# {title}\n");
    let _ = writeln!(
        s,
        "Model `{}` ({:.2} kg). Every number below is computed from the simulated trajectory.\n",
        model.name,
        model.total_mass()
    );
    let _ = writeln!(s, "## Result\n");
    let _ = writeln!(s, "| quantity | value |\n|---|---|");
    let _ = writeln!(s, "| simulated time | {:.3} s |", a.duration);
    let _ = writeln!(s, "| seat-off | {} |", opt(a.seat_off, "s"));
    let _ = writeln!(s, "| pelvis reaches 0.88 m | {} |", opt(a.reached_088, "s"));
    if let Some(st) = &a.stand {
        let _ = writeln!(
            s,
            "| pelvis last at or above {} m | {}{} |",
            st.height,
            opt(st.standing.map(|(_, to)| to), "s"),
            if st.standing_at_end { " (the end)" } else { "" }
        );
        let _ = writeln!(
            s,
            "| intact foot's share of the feet's vertical ground load while at or above {} m | {} |",
            st.height,
            st.intact_share.map_or("—".into(), |v| format!("{v:.3}"))
        );
        let _ = writeln!(
            s,
            "| COM ahead of the intact calcaneus, at most, while at or above {} m | {} |",
            st.height,
            opt(st.com_ahead_of_intact_heel.map(|(d, _)| d), "m")
        );
    }
    let _ = writeln!(
        s,
        "| end of motion (0.93 m held 0.25 s, + 0.25 s) | {} |",
        opt(a.end, "s")
    );
    let _ = writeln!(
        s,
        "| phase ratio P1 | {} |",
        a.phase_ratio.map_or("—".into(), |v| format!("{v:.3}"))
    );
    let _ = writeln!(
        s,
        "| pelvis height, last 0.5 s | {:.3} m |",
        a.final_pelvis_height
    );
    let _ = writeln!(
        s,
        "| largest foot slide right / left | {:.1} / {:.1} mm |",
        a.foot_slide[0] * 1e3,
        a.foot_slide[1] * 1e3
    );
    let _ = writeln!(
        s,
        "| vertical load right / left foot at the end | {:.0} / {:.0} N |",
        a.final_foot_load[0], a.final_foot_load[1]
    );
    let _ = writeln!(
        s,
        "| peak vertical GRF right / left | {:.0} / {:.0} N |",
        a.peak_grf[0], a.peak_grf[1]
    );
    let _ = writeln!(s, "| DoA vertical GRF (right = S) | {:.1} % |", a.grf_doa);
    let _ = writeln!(
        s,
        "| peak knee extension moment right / left | {:.1} / {:.1} Nm |",
        a.peak_knee_moment[0], a.peak_knee_moment[1]
    );
    let _ = writeln!(s, "| DoA peak knee moment | {:.1} % |", a.knee_doa);
    let _ = writeln!(
        s,
        "| peak hip extension moment right / left | {:.1} / {:.1} Nm |",
        a.peak_hip_moment[0], a.peak_hip_moment[1]
    );
    let _ = writeln!(s, "| DoA peak hip moment | {:.1} % |", a.hip_doa);
    let _ = writeln!(
        s,
        "| knee quasi-stiffness right / left | {:.4} / {:.4} Nm/deg |",
        a.knee_quasi_stiffness[0].0, a.knee_quasi_stiffness[1].0
    );
    let hip = a
        .ranges
        .get("hip_flexion_r")
        .map_or(f64::NAN, |r| r.1)
        .max(a.ranges.get("hip_flexion_l").map_or(f64::NAN, |r| r.1));
    let _ = writeln!(s, "| peak hip flexion | {hip:.1} deg |");
    if let Some(c) = &a.criteria {
        let _ = writeln!(
            s,
            "\n## Criteria\n\nJudged over 0–{:.1} s whatever the record's length: {}.\n\n\
             | criterion | met |\n|---|---|",
            c.horizon,
            criteria_figures(c)
        );
        for (name, ok) in c.met() {
            let _ = writeln!(s, "| {name} | {} |", if ok { "yes" } else { "**no**" });
        }
    }
    if let Some(score) = score {
        let _ = writeln!(
            s,
            "\n## Score\n\ntotal {:.6}{}\n\n| term | value | weighted |\n|---|---|---|",
            score.total,
            score
                .reason
                .as_ref()
                .map_or(String::new(), |r| format!(" ({r})"))
        );
        for t in &score.terms {
            let _ = writeln!(s, "| {} | {:.6} | {:.6} |", t.name, t.value, t.weighted);
        }
        if !score.also_scored.is_empty() {
            let own: f64 = score.terms.iter().map(|t| t.weighted).sum();
            let others: Vec<String> = score
                .also_scored
                .iter()
                .map(|v| format!("{v:.6}"))
                .collect();
            let _ = writeln!(
                s,
                "\nThe terms are this model's (`{}`: {own:.6} in all); the total combines that \
                 with the totals on the scenario's `also_scored_on` models and under its \
                 `also_scored_with` perturbations ({}), as its `also_scored_as` says (the mean, \
                 or the worst).",
                model.name,
                others.join(", ")
            );
        }
    }
    if prosthesis {
        let _ = writeln!(
            s,
            "\n## Prosthesis\n\nStiffness and damping fitted to the recorded passive joint torque \
             (τ = −k (q − q₀) − c q̇, the rest angle q₀ the simulated one).\n\n| joint | stiffness \
             (Nm/deg) | (Nm/rad) | damping (Nm·s/deg) | (Nm·s/rad) | q₀ (deg) | thesis PM (Nm/deg, \
             Nm·s/deg) |\n|---|---|---|---|---|---|---|"
        );
        for f in &a.passive_joints {
            let thesis = thesis_prosthesis(&f.dof)
                .map_or("—".to_string(), |(k, c)| format!("{k:.4}, {c:.4}"));
            let per_deg_to_per_rad = crate::evaluate::PER_DEG_TO_PER_RAD;
            let (per_deg, per_rad) = match f.damping_decreasing {
                Some(c) => (
                    format!(
                        "{:.4} / {:.4}",
                        f.damping / per_deg_to_per_rad,
                        c / per_deg_to_per_rad
                    ),
                    format!("{:.3} / {c:.3}", f.damping),
                ),
                None => (
                    format!("{:.4}", f.damping / per_deg_to_per_rad),
                    format!("{:.3}", f.damping),
                ),
            };
            let _ = writeln!(
                s,
                "| {} | {:.4} | {:.3} | {per_deg} | {per_rad} | {:.2} | {thesis} |",
                f.dof,
                f.stiffness / per_deg_to_per_rad,
                f.stiffness,
                f.rest_angle.to_degrees()
            );
        }
        if a.passive_joints
            .iter()
            .any(|f| f.damping_decreasing.is_some())
        {
            let _ = writeln!(
                s,
                "\nTwo dampings: while the angle increases / while it decreases (knee extension / \
                 flexion; at the ankle, dorsiflexion / plantarflexion), each fitted apart."
            );
        }
    }
    let _ = writeln!(s, "\n## Comparison\n");
    if prosthesis {
        let _ = writeln!(
            s,
            "| quantity | this simulation | thesis PM | measured (Highsmith et al.) |\n|---|---|---|---|"
        );
        let _ = writeln!(s, "| seat-off | {} | 1.28 s | — |", opt(a.seat_off, "s"));
        let _ = writeln!(s, "| end of motion | {} | 1.97 s | — |", opt(a.end, "s"));
        let _ = writeln!(
            s,
            "| DoA vertical GRF | {:.1} % | 14.75 % | 53–69 % (prostheses) |",
            a.grf_doa
        );
        let _ = writeln!(s, "| DoA knee moment | {:.1} % | 82.38 % | — |", a.knee_doa);
        let _ = writeln!(
            s,
            "| DoA hip moment | {:.1} % | −32 % (towards the prosthesis) | 34 ± 16 % (Power Knee) |",
            a.hip_doa
        );
    } else {
        let _ = writeln!(
            s,
            "| quantity | this simulation | thesis BM | young adults (measured) |\n|---|---|---|---|"
        );
        let _ = writeln!(
            s,
            "| seat-off | {} | 0.47 s | about 0.5 s after movement onset |",
            opt(a.seat_off, "s")
        );
        let _ = writeln!(s, "| end of motion | {} | 1.18 s | — |", opt(a.end, "s"));
        let _ = writeln!(
            s,
            "| standing pelvis height | {:.3} m | — | 0.93–0.95 m |",
            a.final_pelvis_height
        );
        let _ = writeln!(
            s,
            "| DoA vertical GRF (absolute) | {:.1} % | 4.4 % | 5.7 ± 4.7 % |",
            a.grf_doa.abs()
        );
        let _ = writeln!(
            s,
            "| DoA knee moment (absolute) | {:.1} % | 7.7 % | −3 ± 11 % (Highsmith, non-amputees) |",
            a.knee_doa.abs()
        );
        let _ = writeln!(
            s,
            "| DoA hip moment (absolute) | {:.1} % | 2.1 % | 21 ± 10 % (Highsmith, non-amputees) |",
            a.hip_doa.abs()
        );
        let _ = writeln!(s, "| peak hip flexion | {hip:.1} deg | about 67 deg | — |");
        let _ = writeln!(s, "\n{}", baseline_differences(a, hip));
    }
    let _ = writeln!(
        s,
        "\n## Peaks and ranges\n\n| muscle | peak force (N) |\n|---|---|"
    );
    for (m, f) in &a.peak_muscle_forces {
        let _ = writeln!(s, "| {m} | {f:.0} |");
    }
    let _ = writeln!(s, "\n| DoF | peak net moment (Nm) |\n|---|---|");
    for (d, m) in &a.peak_moments {
        let _ = writeln!(s, "| {d} | {m:.1} |");
    }
    let _ = writeln!(s, "\n| DoF | min | max |\n|---|---|---|");
    for (d, (lo, hi)) in &a.ranges {
        let _ = writeln!(s, "| {d} | {lo:.2} | {hi:.2} |");
    }
    if !history.is_empty() {
        let (evaluations, wall) = optimisation_cost(history);
        let _ = writeln!(
            s,
            "\n## Optimisation\n\n{} generations × {} member(s), {evaluations} evaluations, {:.0} s of evaluation wall time ({:.1} evaluations/s).",
            history
                .iter()
                .map(|h| (h.round, h.generation))
                .collect::<std::collections::BTreeSet<_>>()
                .len(),
            history.iter().map(|h| h.member + 1).max().unwrap_or(0),
            wall,
            evaluations as f64 / wall.max(1e-9)
        );
    }
    let _ = writeln!(s, "\n## Plots\n");
    for p in PLOTS
        .iter()
        .filter(|p| !history.is_empty() || **p != "history.svg")
    {
        let _ = writeln!(s, "![{p}]({p})");
    }
    s
}

/// The thesis's optimised prosthesis values for a DoF: stiffness (Nm/deg), damping (Nm·s/deg).
pub fn thesis_prosthesis(dof: &str) -> Option<(f64, f64)> {
    match dof {
        "knee_angle_l" => Some((0.1432, 0.0246)),
        "ankle_angle_l" => Some((0.1968, 0.1350)),
        _ => None,
    }
}

fn row(s: &mut String, name: &str, this: f64, base: f64, unit: &str) {
    let value = |v: f64| {
        if v.is_finite() {
            format!("{v:.2} {unit}")
        } else {
            "not reached".to_string()
        }
    };
    let difference = if this.is_finite() && base.is_finite() {
        format!("{:+.2} {unit}", this - base)
    } else {
        "—".to_string()
    };
    let _ = writeln!(
        s,
        "| {name} | {} | {} | {difference} |",
        value(this),
        value(base)
    );
}

/// The compensation table of a prosthesis rise against a baseline rise (right = sound side).
pub fn compensation(a: &Analysis, b: &Analysis) -> String {
    let mut s = String::from(
        "\n## Compensation: this model against the baseline\n\n| quantity | this model | baseline | difference |\n|---|---|---|---|\n",
    );
    let t = |v: Option<f64>| v.unwrap_or(f64::NAN);
    row(&mut s, "seat-off", t(a.seat_off), t(b.seat_off), "s");
    row(&mut s, "end of motion", t(a.end), t(b.end), "s");
    row(
        &mut s,
        "DoA vertical GRF (Highsmith prostheses 53–69 %)",
        a.grf_doa,
        b.grf_doa,
        "%",
    );
    row(&mut s, "DoA peak knee moment", a.knee_doa, b.knee_doa, "%");
    row(&mut s, "DoA peak hip moment", a.hip_doa, b.hip_doa, "%");
    for (k, side) in ["right (sound)", "left (prosthetic)"].iter().enumerate() {
        row(
            &mut s,
            &format!("peak knee extension moment, {side}"),
            a.peak_knee_moment[k],
            b.peak_knee_moment[k],
            "Nm",
        );
        row(
            &mut s,
            &format!("peak hip extension moment, {side}"),
            a.peak_hip_moment[k],
            b.peak_hip_moment[k],
            "Nm",
        );
        row(
            &mut s,
            &format!("knee quasi-stiffness, {side}"),
            a.knee_quasi_stiffness[k].0,
            b.knee_quasi_stiffness[k].0,
            "Nm/deg",
        );
    }
    for d in [
        "ankle_angle_r",
        "ankle_angle_l",
        "lumbar_extension",
        "lumbar_bending",
        "lumbar_rotation",
        "thorax_extension",
    ] {
        if let (Some(x), Some(y)) = (a.peak_moments.get(d), b.peak_moments.get(d)) {
            row(&mut s, &format!("peak |moment| {d}"), *x, *y, "Nm");
        }
    }
    for d in [
        "lumbar_extension",
        "thorax_extension",
        "pelvis_tilt",
        "lumbar_bending",
    ] {
        if let (Some(x), Some(y)) = (a.ranges.get(d), b.ranges.get(d)) {
            row(&mut s, &format!("{d} min"), x.0, y.0, "deg");
            row(&mut s, &format!("{d} max"), x.1, y.1, "deg");
        }
    }
    for (m, f) in &a.peak_muscle_forces {
        if let Some(g) = b.peak_muscle_forces.get(m) {
            row(&mut s, &format!("peak force {m}"), *f, *g, "N");
        }
    }
    s
}

/// Reads `history.csv`.
pub fn read_history(path: &Path) -> Result<Vec<HistoryRow>, String> {
    let text = crate::output::read_input(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || format!("{}:{}: not a history row", path.display(), i + 1);
        if f.len() != 9 {
            return Err(bad());
        }
        let num = |k: usize| f[k].parse::<f64>().map_err(|_| bad());
        rows.push(HistoryRow {
            round: f[0].parse().map_err(|_| bad())?,
            member: f[1].parse().map_err(|_| bad())?,
            generation: f[2].parse().map_err(|_| bad())?,
            evaluations: f[3].parse().map_err(|_| bad())?,
            best: num(4)?,
            generation_best: num(5)?,
            median: num(6)?,
            sigma: num(7)?,
            evals_per_s: num(8)?,
        });
    }
    Ok(rows)
}
