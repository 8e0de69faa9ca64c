//! Analysis of a simulated rise (thesis §II-F, methods §7), from a trajectory table: events
//! (seat-off, end of motion), phase ratio, degrees of asymmetry, knee quasi-stiffness, peaks,
//! joint ranges, net joint moments and the stiffness and damping of passive (prosthetic) joints.
//! Every function reads data; none reaches into the optimiser.

use crate::model::kinematics::moment_arm;
use crate::model::{JointKind, Model};
use crate::output::Table;
use serde::{Deserialize, Serialize};

/// A column of a table, or an error naming it.
pub fn column(t: &Table, label: &str) -> Result<Vec<f64>, String> {
    t.series(label)
        .ok_or_else(|| format!("the trajectory has no column `{label}`"))
}

/// Vertical ground load (N) of contact group `group` per frame: `<group>_force_y` less the part
/// the chair applied (`<group>_chair_force_y`), so that a foot on the seat's edge or struck
/// against its underside does not count as standing on it. A trajectory written before that
/// column existed is read as all ground.
pub fn ground_load(t: &Table, group: &str) -> Result<Vec<f64>, String> {
    let total = column(t, &format!("{group}_force_y"))?;
    let chair = t.series(&format!("{group}_{}", crate::output::CHAIR_FORCE_COLUMN));
    Ok(match chair {
        Some(chair) => total.iter().zip(&chair).map(|(f, c)| f - c).collect(),
        None => total,
    })
}

/// Seat-off: the first time the seat force falls to zero (≤ `threshold` N) after it carried
/// load and stays there for `hold` s (or to the end of the record), so that a bounce on the
/// seat while the model settles (zero for a few frames, then loaded again) is not taken for
/// leaving it.
pub fn seat_off(time: &[f64], seat_force: &[f64], threshold: f64, hold: f64) -> Option<f64> {
    let loaded = seat_force.iter().position(|&f| f > threshold)?;
    (loaded..time.len())
        .find(|&i| {
            seat_force[i] <= threshold
                && time[i..]
                    .iter()
                    .zip(&seat_force[i..])
                    .take_while(|&(&t, _)| t - time[i] <= hold + 1e-9)
                    .all(|(_, &f)| f <= threshold)
        })
        .map(|i| time[i])
}

/// End of the motion: the first moment the pelvis height reaches `height` (0.93 m) and stays at
/// or above it for `hold` s (0.25 s); the end time is that moment + `hold`.
pub fn end_of_motion(time: &[f64], pelvis_height: &[f64], height: f64, hold: f64) -> Option<f64> {
    let mut start: Option<usize> = None;
    for i in 0..time.len() {
        if pelvis_height[i] >= height {
            let s = *start.get_or_insert(i);
            if time[i] - time[s] >= hold - 1e-9 {
                return Some(time[s] + hold);
            }
        } else {
            start = None;
        }
    }
    None
}

/// Phase ratio P1 = 1 − (t_end − t_seatoff)/(t_end − t_start).
pub fn phase_ratio(t_start: f64, t_seat_off: f64, t_end: f64) -> f64 {
    1.0 - (t_end - t_seat_off) / (t_end - t_start)
}

/// Degree of asymmetry DoA = (S − P)/(S + P)·100 (S sound/dominant side, P prosthetic side).
pub fn degree_of_asymmetry(sound: f64, prosthetic: f64) -> f64 {
    (sound - prosthetic) / (sound + prosthetic) * 100.0
}

/// Least-squares line y = a + b·x; returns (a, b).
pub fn linear_fit(x: &[f64], y: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    (my - slope * mx, slope)
}

/// Indices of the samples with `from ≤ t ≤ to`.
pub fn window(time: &[f64], from: f64, to: f64) -> Vec<usize> {
    (0..time.len())
        .filter(|&i| time[i] >= from - 1e-12 && time[i] <= to + 1e-12)
        .collect()
}

/// Maximum of `values` over the given indices (−∞ when empty).
pub fn peak(values: &[f64], idx: &[usize]) -> f64 {
    idx.iter()
        .map(|&i| values[i])
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Mean of `values` over the given indices (0 when empty).
pub fn mean(values: &[f64], idx: &[usize]) -> f64 {
    idx.iter().map(|&i| values[i]).sum::<f64>() / idx.len().max(1) as f64
}

/// Maximum absolute value over the given indices.
pub fn peak_abs(values: &[f64], idx: &[usize]) -> f64 {
    idx.iter().map(|&i| values[i].abs()).fold(0.0, f64::max)
}

/// Knee quasi-stiffness (Nm/deg): slope of the linear fit of knee moment (Nm) against knee angle
/// (deg) over the given samples; also returns the intercept for plotting.
pub fn quasi_stiffness(angle_rad: &[f64], moment: &[f64], idx: &[usize]) -> (f64, f64) {
    let x: Vec<f64> = idx.iter().map(|&i| angle_rad[i].to_degrees()).collect();
    let y: Vec<f64> = idx.iter().map(|&i| moment[i]).collect();
    let (a, b) = linear_fit(&x, &y);
    (b, a)
}

/// Net joint moment (Nm) about every DoF in every frame: muscle force × moment arm (from the
/// model's geometry at the recorded pose) plus ligament, actuator and passive torques and the
/// joint's viscous damping (−c·q̇, lumbar and thorax). Columns `<dof>.moment`; translations get
/// the net muscle force along them (N).
pub fn net_joint_moments(model: &Model, t: &Table) -> Result<Table, String> {
    let dofs: Vec<usize> = (0..model.dofs.len()).collect();
    let q_cols: Vec<usize> = model
        .dofs
        .iter()
        .map(|d| t.column(&d.name).ok_or(format!("no column `{}`", d.name)))
        .collect::<Result<_, _>>()?;
    let f_cols: Vec<usize> = model
        .muscles
        .iter()
        .map(|m| {
            t.column(&format!("{}.force", m.name))
                .ok_or(format!("no column `{}.force`", m.name))
        })
        .collect::<Result<_, _>>()?;
    let extra: Vec<Vec<usize>> = model
        .dofs
        .iter()
        .map(|d| {
            ["limit_torque", "actuator_torque", "passive_torque"]
                .iter()
                .filter_map(|k| t.column(&format!("{}.{k}", d.name)))
                .collect()
        })
        .collect();
    let damped: Vec<(usize, f64, usize)> = model
        .dofs
        .iter()
        .enumerate()
        .filter(|(_, d)| d.damping > 0.0 && model.joints[d.joint].kind != JointKind::Free)
        .map(|(i, d)| {
            t.column(&format!("{}_speed", d.name))
                .map(|c| (i, d.damping, c))
                .ok_or(format!("no column `{}_speed`", d.name))
        })
        .collect::<Result<_, _>>()?;
    let crossing: Vec<Vec<usize>> = (0..model.muscles.len())
        .map(|m| model.muscle_dofs(m))
        .collect();
    let mut labels = vec!["time".to_string()];
    labels.extend(model.dofs.iter().map(|d| format!("{}.moment", d.name)));
    let mut rows = Vec::with_capacity(t.rows.len());
    for row in &t.rows {
        let q: Vec<f64> = q_cols.iter().map(|&c| row[c]).collect();
        let mut m = vec![0.0; dofs.len()];
        for (mi, ds) in crossing.iter().enumerate() {
            let f = row[f_cols[mi]];
            if f == 0.0 {
                continue;
            }
            for &d in ds {
                m[d] += f * moment_arm(model, mi, d, &q);
            }
        }
        for (d, cols) in extra.iter().enumerate() {
            m[d] += cols.iter().map(|&c| row[c]).sum::<f64>();
        }
        for &(d, damping, c) in &damped {
            m[d] -= damping * row[c];
        }
        let mut out = vec![row[0]];
        out.extend(m);
        rows.push(out);
    }
    Ok(Table { labels, rows })
}

/// Stiffness and damping of a passive joint as recovered from a trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PassiveJointFit {
    /// DoF the joint acts on.
    pub dof: String,
    /// Stiffness k (Nm/rad).
    pub stiffness: f64,
    /// Damping c (Nm·s/rad): both ways, or while the angle increases where
    /// `damping_decreasing` is fitted.
    pub damping: f64,
    /// Damping while the angle decreases (Nm·s/rad), fitted apart for a joint whose model damps
    /// the two directions differently (a hydraulic knee); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damping_decreasing: Option<f64>,
    /// Rest angle q₀ the fit assumed (rad; the model's, not fitted).
    #[serde(default)]
    pub rest_angle: f64,
}

/// Least-squares fit of τ = −k (q − q₀) − c q̇ to each passive joint's recorded torque
/// (`<dof>.passive_torque`; rest angle q₀ from the model): the stiffness and damping the
/// trajectory was simulated with, read back from the motion rather than from a parameter file.
/// A joint whose model damps the two directions differently gets a damping for each, c while
/// q̇ ≥ 0 and another while q̇ < 0. A joint that did not move enough to separate them (or, with
/// two dampings, did not move both ways) is left out.
pub fn passive_joint_fits(model: &Model, t: &Table) -> Result<Vec<PassiveJointFit>, String> {
    let mut fits = Vec::new();
    for pj in &model.passive_joints {
        let name = &model.dofs[pj.dof].name;
        let tau = column(t, &format!("{name}.passive_torque"))?;
        let q = column(t, name)?;
        let qd = column(t, &format!("{name}_speed"))?;
        let spring = |i: usize| -(q[i] - pj.rest_angle);
        let fit = if pj.damping_decreasing.is_some() {
            least_squares(&tau, |i| {
                let (increasing, decreasing) = if qd[i] >= 0.0 {
                    (-qd[i], 0.0)
                } else {
                    (0.0, -qd[i])
                };
                [spring(i), increasing, decreasing]
            })
            .map(|[k, c, c_decreasing]| (k, c, Some(c_decreasing)))
        } else {
            least_squares(&tau, |i| [spring(i), -qd[i]]).map(|[k, c]| (k, c, None))
        };
        if let Some((stiffness, damping, damping_decreasing)) = fit {
            fits.push(PassiveJointFit {
                dof: name.clone(),
                stiffness,
                damping,
                damping_decreasing,
                rest_angle: pj.rest_angle,
            });
        }
    }
    Ok(fits)
}

/// The coefficients x minimising Σᵢ (yᵢ − regressors(i)·x)², from the normal equations; `None`
/// where they are singular (a determinant below 1e-9 of their diagonal's product: the columns
/// cannot be told apart).
fn least_squares<const N: usize>(
    y: &[f64],
    regressors: impl Fn(usize) -> [f64; N],
) -> Option<[f64; N]> {
    use rapier3d_f64::na::{DMatrix, DVector};
    let mut normal = DMatrix::<f64>::zeros(N, N);
    let mut rhs = DVector::<f64>::zeros(N);
    for (i, &yi) in y.iter().enumerate() {
        let r = regressors(i);
        for j in 0..N {
            for k in 0..N {
                normal[(j, k)] += r[j] * r[k];
            }
            rhs[j] += r[j] * yi;
        }
    }
    if normal.determinant().abs() <= 1e-9 * normal.diagonal().product() {
        return None;
    }
    let x = normal.lu().solve(&rhs)?;
    Some(std::array::from_fn(|j| x[j]))
}

/// Pelvis height (m) that counts as standing: the baseline criterion "pelvis at 0.88 m by 1.5 s".
pub const STANDING_PELVIS_HEIGHT: f64 = 0.88;

/// Time (s) between the recorded frames a report, a run's final report, a robustness check and a
/// balance check analyse: 100 Hz.
pub const FRAME_PERIOD: f64 = 0.01;

/// How long and how well a rise stands, read from a trajectory (right = intact side): the
/// numbers that tell a balance from a slow fall, printed by `eval`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StandMeasures {
    /// Pelvis height taken as standing (m).
    pub height: f64,
    /// First and last time the pelvis is at or above `height` (s); `None` if it never is.
    pub standing: Option<(f64, f64)>,
    /// Whether the pelvis is still at or above `height` in the last frame.
    pub standing_at_end: bool,
    /// Share of the summed vertical ground load of the feet ([`ground_load`]) carried by the
    /// intact (right) foot between the first and last standing times (0–1; 0.5 is symmetric).
    pub intact_share: Option<f64>,
    /// Largest forward distance of the whole-body COM ahead of the intact calcaneus between the
    /// first and last standing times (m, negative = behind the heel), and when (s).
    pub com_ahead_of_intact_heel: Option<(f64, f64)>,
    /// Pelvis tilt and list at the last frame (rad, OpenSim signs).
    pub final_pelvis_tilt_list: (f64, f64),
}

/// Standing measures of a trajectory with columns `time`, `pelvis_ty`, `pelvis_tilt`,
/// `pelvis_list`, `com_x`, `calcn_r_x`, `foot_r_force_y` and `foot_l_force_y` (and, where
/// recorded, the feet's `chair_force_y`, see [`ground_load`]).
pub fn stand_measures(t: &Table, height: f64) -> Result<StandMeasures, String> {
    let time = column(t, "time")?;
    let ty = column(t, "pelvis_ty")?;
    let (com, heel) = (column(t, "com_x")?, column(t, "calcn_r_x")?);
    let (right, left) = (ground_load(t, "foot_r")?, ground_load(t, "foot_l")?);
    let (tilt, list) = (column(t, "pelvis_tilt")?, column(t, "pelvis_list")?);
    let first = ty.iter().position(|&y| y >= height);
    let last = ty.iter().rposition(|&y| y >= height);
    let (intact_share, com_ahead_of_intact_heel, standing) = match (first, last) {
        (Some(a), Some(b)) => {
            let (r, l): (f64, f64) = (a..=b)
                .map(|i| (right[i], left[i]))
                .fold((0.0, 0.0), |(sr, sl), (r, l)| (sr + r, sl + l));
            let share = (r + l > 0.0).then(|| r / (r + l));
            let ahead = (a..=b).map(|i| (com[i] - heel[i], time[i])).fold(
                (f64::NEG_INFINITY, time[a]),
                |m, v| if v.0 > m.0 { v } else { m },
            );
            (share, Some(ahead), Some((time[a], time[b])))
        }
        _ => (None, None, None),
    };
    Ok(StandMeasures {
        height,
        standing,
        standing_at_end: ty.last().is_some_and(|&y| y >= height),
        intact_share,
        com_ahead_of_intact_heel,
        final_pelvis_tilt_list: (
            tilt.last().copied().unwrap_or(0.0),
            list.last().copied().unwrap_or(0.0),
        ),
    })
}

/// The standing measures as the indented lines `eval` prints.
pub fn stand_text(m: &StandMeasures) -> String {
    let Some((from, to)) = m.standing else {
        return format!(
            "  never standing (pelvis below {} m throughout)\n",
            m.height
        );
    };
    let mut s = format!(
        "  standing (pelvis >= {} m) from {from:.3} to {to:.3} s{}\n",
        m.height,
        if m.standing_at_end {
            ", still standing at the end"
        } else {
            ", then down"
        }
    );
    if let Some(share) = m.intact_share {
        s += &format!(
            "  intact foot carries {share:.3} of the feet's vertical ground load over that time\n"
        );
    }
    if let Some((ahead, at)) = m.com_ahead_of_intact_heel {
        s += &format!(
            "  COM at most {:.3} m {} the intact calcaneus (at {at:.3} s)\n",
            ahead.abs(),
            if ahead >= 0.0 { "ahead of" } else { "behind" }
        );
    }
    let (tilt, list) = m.final_pelvis_tilt_list;
    s += &format!(
        "  pelvis at the end: tilt {:.1} deg, list {:.1} deg\n",
        tilt.to_degrees(),
        list.to_degrees()
    );
    s
}

/// How long (s) a rise must balance for the baseline's criteria: "balanced to 5 s". The criteria
/// are judged over the first this many seconds whatever the record's length, so that a longer
/// horizon (the main job scores 5.5 s) neither hides nor adds a failure.
pub const CRITERIA_HORIZON: f64 = 5.0;

/// Latest time (s) by which the pelvis must reach [`STANDING_PELVIS_HEIGHT`].
pub const CRITERIA_RISE_BY: f64 = 1.5;

/// Largest horizontal displacement (m) of a calcaneus from its start that is not sliding.
pub const CRITERIA_MAX_SLIDE: f64 = 0.02;

/// The figures the baseline's criteria test, read over the first `horizon` seconds of a
/// trajectory (right = intact side, then left).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Criteria {
    /// The window's end (s).
    pub horizon: f64,
    /// Time of the record's last frame (s): before the horizon for a rise given up or fallen.
    pub record_end: f64,
    /// First time the pelvis is at or above [`STANDING_PELVIS_HEIGHT`] (s).
    pub reached_standing: Option<f64>,
    /// Mean pelvis height over the window's last 0.5 s (m); `None` if the record ends before
    /// the horizon.
    pub pelvis_height_at_horizon: Option<f64>,
    /// Vertical ground load ([`ground_load`]) on each foot at the horizon (N), right then left;
    /// `None` if the record ends before it.
    pub foot_load_at_horizon: Option<[f64; 2]>,
    /// Largest horizontal displacement of each calcaneus from its start within the window (m).
    pub foot_slide: [f64; 2],
}

impl Criteria {
    /// Whether the record reaches the horizon.
    pub fn recorded_to_horizon(&self) -> bool {
        reaches(self.record_end, self.horizon)
    }

    /// The four criteria, each with whether it is met.
    pub fn met(&self) -> [(&'static str, bool); 4] {
        [
            (
                "pelvis at 0.88 m by 1.5 s",
                self.reached_standing
                    .is_some_and(|t| t <= CRITERIA_RISE_BY + 1e-9),
            ),
            (
                "balanced to the horizon (recorded that long, pelvis ≥ 0.88 m over its last 0.5 s)",
                self.pelvis_height_at_horizon
                    .is_some_and(|h| h >= STANDING_PELVIS_HEIGHT),
            ),
            (
                "both feet on the ground at the horizon",
                self.foot_load_at_horizon
                    .is_some_and(|loads| loads.iter().all(|&f| f > 0.0)),
            ),
            (
                "no foot slides more than 2 cm",
                self.foot_slide.iter().all(|&d| d <= CRITERIA_MAX_SLIDE),
            ),
        ]
    }

    /// Whether every criterion is met.
    pub fn all_met(&self) -> bool {
        self.met().iter().all(|(_, ok)| *ok)
    }
}

/// Whether a record ending at `record_end` (s) reaches `horizon` (s), to rounding.
fn reaches(record_end: f64, horizon: f64) -> bool {
    record_end >= horizon - 1e-9
}

/// Largest horizontal distance (m) of the `side` (`r`, `l`) calcaneus from its first frame over
/// the frames `idx`, from the columns `calcn_<side>_x` and `calcn_<side>_z`.
pub fn calcaneus_slide(t: &Table, side: &str, idx: &[usize]) -> Result<f64, String> {
    let (x, z) = (
        column(t, &format!("calcn_{side}_x"))?,
        column(t, &format!("calcn_{side}_z"))?,
    );
    Ok(idx
        .iter()
        .map(|&i| (x[i] - x[0]).hypot(z[i] - z[0]))
        .fold(0.0, f64::max))
}

/// The criteria figures of a trajectory with columns `time`, `pelvis_ty`, `calcn_{r,l}_{x,z}`
/// and the feet's forces ([`ground_load`]), over `0 ≤ t ≤ horizon` (s).
pub fn criteria(t: &Table, horizon: f64) -> Result<Criteria, String> {
    let time = column(t, "time")?;
    let ty = column(t, "pelvis_ty")?;
    let start = time.first().copied().unwrap_or(0.0);
    let record_end = time.last().copied().unwrap_or(0.0);
    let recorded = reaches(record_end, horizon);
    let within = window(&time, start, horizon);
    let at_horizon = within.last().copied().filter(|_| recorded);
    let mut loads = [0.0; 2];
    let mut foot_slide = [0.0; 2];
    for (k, side) in ["r", "l"].iter().enumerate() {
        let load = ground_load(t, &format!("foot_{side}"))?;
        loads[k] = at_horizon.map_or(0.0, |i| load[i]);
        foot_slide[k] = calcaneus_slide(t, side, &within)?;
    }
    Ok(Criteria {
        horizon,
        record_end,
        reached_standing: within
            .iter()
            .find(|&&i| ty[i] >= STANDING_PELVIS_HEIGHT)
            .map(|&i| time[i]),
        pelvis_height_at_horizon: recorded
            .then(|| mean(&ty, &window(&time, horizon - 0.5, horizon))),
        foot_load_at_horizon: recorded.then_some(loads),
        foot_slide,
    })
}

/// The criteria's figures in one phrase, for `eval` and the report.
pub fn criteria_figures(c: &Criteria) -> String {
    let reach = c
        .reached_standing
        .map_or("the pelvis never at 0.88 m".to_string(), |t| {
            format!("the pelvis at 0.88 m at {t:.3} s")
        });
    let standing = match (c.pelvis_height_at_horizon, c.foot_load_at_horizon) {
        (Some(h), Some([right, left])) => format!(
            "{h:.3} m over {:.1}–{:.1} s, vertical load right / left {right:.0} / {left:.0} N at \
             {:.1} s",
            c.horizon - 0.5,
            c.horizon,
            c.horizon
        ),
        _ => format!("the record ends at {:.3} s", c.record_end),
    };
    format!(
        "{reach}, {standing}, slides {:.1} / {:.1} mm",
        c.foot_slide[0] * 1e3,
        c.foot_slide[1] * 1e3
    )
}

/// The criteria as the indented line `eval` prints: the figures, then which are not met.
pub fn criteria_text(c: &Criteria) -> String {
    let failed: Vec<&str> = c
        .met()
        .iter()
        .filter(|(_, ok)| !ok)
        .map(|(name, _)| *name)
        .collect();
    format!(
        "  baseline criteria over 0–{:.1} s ({}): {}\n",
        c.horizon,
        criteria_figures(c),
        if failed.is_empty() {
            "all met".to_string()
        } else {
            format!("not met: {}", failed.join("; "))
        }
    )
}
