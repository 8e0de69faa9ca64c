//! Robustness of a result: its score and the baseline's criteria when its parameters are
//! perturbed by small random relative amounts. A simulated rise that balances for seconds on
//! delayed reflexes can hang on every parameter (the committed prosthesis result stands at its
//! own values and slides or falls with some of them changed by 0.1 %), and a prosthetics engineer
//! needs to know whether a setting holds within the tolerance a knee or ankle can be set to.
//!
//! Sample `k` multiplies each selected parameter `i` by `1 + spread · ε_ik`, ε ~ N(0, 1)
//! ([`random_factors`], as a scenario's `also_scored_randomly` does, so that sample k here is
//! bit for bit that scenario's perturbation k; bounds are not applied). The deviations ε of a
//! sample depend on the seed and `k` only, so every spread perturbs in the same
//! directions (the spreads differ in size alone) and the result is the same whatever the number
//! of threads.

use crate::analysis::{CRITERIA_HORIZON, STANDING_PELVIS_HEIGHT, criteria, stand_measures};
use crate::evaluate::Evaluator;
use crate::objective::Score;
use crate::output::Table;
use crate::params::{MAX_SPREAD, ParameterSpace, is_valid_spread, random_factors, scaled_into};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// What to perturb and how much.
#[derive(Debug, Clone, PartialEq)]
pub struct Perturbation {
    /// Relative standard deviations of the perturbation (0.001 = 0.1 %), each in (0, 0.1].
    pub spreads: Vec<f64>,
    /// Samples per spread.
    pub samples: usize,
    /// Seed of the deviations.
    pub seed: u64,
    /// Indices of the perturbed parameters, in the scenario's order.
    pub selected: Vec<usize>,
}

impl Perturbation {
    /// A message for no samples, or for the first spread outside (0, 0.1] (a larger one could
    /// turn a factor negative), or for none at all.
    pub fn problem(&self) -> Option<String> {
        if self.samples == 0 {
            return Some("--samples must be at least 1".into());
        }
        if self.spreads.is_empty() {
            return Some("--spread needs at least one value".into());
        }
        self.spreads
            .iter()
            .find(|&&s| !is_valid_spread(s))
            .map(|s| format!("--spread {s}: a spread must be above 0 and at most {MAX_SPREAD}"))
    }
}

/// The parameters a robustness check perturbs: those matching any of `patterns` (`*` = any
/// characters), or every free one (std > 0) when there are none; an error names a pattern that
/// matches no parameter, or says that nothing is left to perturb.
pub fn select(space: &ParameterSpace, patterns: &[String]) -> Result<Vec<usize>, String> {
    let selected = space
        .selected(patterns)
        .map_err(|p| format!("--only `{p}` matches no parameter of the scenario"))?;
    if selected.is_empty() {
        return Err("no parameter to perturb: the scenario has none free (give --only)".into());
    }
    Ok(selected)
}

/// How one simulation came out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Relative spread of its perturbation (0 for the unperturbed reference).
    pub spread: f64,
    /// Sample number within its spread (0 for the reference).
    pub sample: u64,
    /// Score (the scenario's total).
    pub score: f64,
    /// Why the simulation ended early, if it did.
    pub reason: Option<String>,
    /// Simulated time reached (s).
    pub simulated_time: f64,
    /// Whether the baseline's four criteria are met over 0–5 s.
    pub meets_criteria: bool,
    /// Last time the pelvis is at or above 0.88 m (s); `None` if it never is.
    pub standing_until: Option<f64>,
    /// Largest horizontal displacement of each calcaneus within 0–5 s (mm), right then left.
    pub foot_slide_mm: [f64; 2],
    /// First time (s) the pelvis is more than [`DEPARTURE_DISTANCE`] from where it is at that
    /// time in the unperturbed simulation; `None` if it never is while both are recorded (and
    /// for the reference itself).
    pub departs_at: Option<f64>,
    /// Growth rate (1/s) of a nudged twin's distance where the scenario has the `divergence`
    /// term (`objective.divergence`, weight 0 to measure without charging) and the simulation
    /// sampled its window ([`Score::divergence_rate`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub divergence_rate: Option<f64>,
}

/// Distance (m) between a sample's pelvis and the reference's at which the sample has left the
/// reference's motion: 1 cm, far beyond the integrator's own error (0.3 mm between dt 0.25 and
/// 0.125 ms over a rise) and well inside a fall.
pub const DEPARTURE_DISTANCE: f64 = 0.01;

/// The pelvis position (m) per frame of a trajectory, from `pelvis_tx`, `pelvis_ty`, `pelvis_tz`.
pub fn pelvis_path(table: &Table) -> Result<Vec<[f64; 3]>, String> {
    let [x, y, z] =
        ["pelvis_tx", "pelvis_ty", "pelvis_tz"].map(|c| crate::analysis::column(table, c));
    let (x, y, z) = (x?, y?, z?);
    Ok((0..x.len()).map(|i| [x[i], y[i], z[i]]).collect())
}

/// The time (from `time`, s) of the first frame at which `path` is more than `distance` (m)
/// from `reference`, frame by frame over the frames both have; `None` if there is none.
pub fn departure(
    time: &[f64],
    reference: &[[f64; 3]],
    path: &[[f64; 3]],
    distance: f64,
) -> Option<f64> {
    reference
        .iter()
        .zip(path)
        .zip(time)
        .find(|((a, b), _)| {
            let d: f64 = a.iter().zip(b.iter()).map(|(p, q)| (p - q) * (p - q)).sum();
            d.sqrt() > distance
        })
        .map(|(_, &t)| t)
}

/// The outcome of a simulation from its score and recorded trajectory.
pub fn outcome(
    spread: f64,
    sample: u64,
    score: &Score,
    table: &Table,
    departs_at: Option<f64>,
) -> Result<Outcome, String> {
    let c = criteria(table, CRITERIA_HORIZON)?;
    let stand = stand_measures(table, STANDING_PELVIS_HEIGHT)?;
    Ok(Outcome {
        spread,
        sample,
        score: score.total,
        reason: score.reason.clone(),
        simulated_time: score.simulated_time,
        meets_criteria: c.all_met(),
        standing_until: stand.standing.map(|(_, to)| to),
        foot_slide_mm: c.foot_slide.map(|d| d * 1e3),
        departs_at,
        divergence_rate: score.divergence_rate,
    })
}

/// The unperturbed reference (first) and every sample of every spread (spread by spread), each
/// simulated with a trajectory frame every `interval` steps and compared with the reference's
/// pelvis path ([`departure`]); the samples run in parallel on rayon's threads, after the
/// reference, and `done` is called after each simulation.
pub fn run(
    evaluator: &Evaluator,
    x: &[f64],
    p: &Perturbation,
    interval: u64,
    done: &(dyn Fn() + Sync),
) -> Result<Vec<Outcome>, String> {
    let (score, table) = evaluator.evaluate_recorded(x, interval);
    done();
    let time = crate::analysis::column(&table, "time")?;
    let reference_path = pelvis_path(&table)?;
    let reference = outcome(0.0, 0, &score, &table, None)?;
    let jobs: Vec<(f64, u64)> = p
        .spreads
        .iter()
        .flat_map(|&s| (1..=p.samples as u64).map(move |k| (s, k)))
        .collect();
    let samples: Vec<Outcome> = jobs
        .par_iter()
        .map(|&(spread, sample)| {
            let mut y = Vec::new();
            scaled_into(
                x,
                &random_factors(&p.selected, p.seed, sample, spread),
                &mut y,
            );
            let (score, table) = evaluator.evaluate_recorded(&y, interval);
            done();
            let path = pelvis_path(&table)?;
            let departs = departure(&time, &reference_path, &path, DEPARTURE_DISTANCE);
            outcome(spread, sample, &score, &table, departs)
        })
        .collect::<Result<_, String>>()?;
    Ok(std::iter::once(reference).chain(samples).collect())
}

/// Quantile `q` (0–1) of sorted values, interpolated linearly between ranks.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Summary of one spread's samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpreadSummary {
    /// Relative spread.
    pub spread: f64,
    /// Number of samples.
    pub samples: usize,
    /// How many meet the baseline's criteria.
    pub meeting_criteria: usize,
    /// How many are still standing (pelvis ≥ 0.88 m) in their last frame at the full horizon.
    pub standing_at_end: usize,
    /// Lowest, lower quartile, median, upper quartile and highest score.
    pub score_quantiles: [f64; 5],
    /// How many leave the reference's motion ([`Outcome::departs_at`]).
    pub departing: usize,
    /// Median time (s) at which those leave it; `None` if none does.
    pub median_departure: Option<f64>,
    /// Median divergence rate (1/s) of the samples that have one ([`Outcome::divergence_rate`]);
    /// `None` if none has.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub median_divergence_rate: Option<f64>,
}

/// One summary per spread, in the order of `spreads`, of the outcomes with that spread.
pub fn summarise(outcomes: &[Outcome], spreads: &[f64], duration: f64) -> Vec<SpreadSummary> {
    spreads
        .iter()
        .map(|&spread| {
            let of: Vec<&Outcome> = outcomes
                .iter()
                .filter(|o| o.sample > 0 && o.spread == spread)
                .collect();
            let mut scores: Vec<f64> = of.iter().map(|o| o.score).collect();
            scores.sort_by(f64::total_cmp);
            let mut departures: Vec<f64> = of.iter().filter_map(|o| o.departs_at).collect();
            departures.sort_by(f64::total_cmp);
            let mut rates: Vec<f64> = of.iter().filter_map(|o| o.divergence_rate).collect();
            rates.sort_by(f64::total_cmp);
            SpreadSummary {
                spread,
                samples: of.len(),
                meeting_criteria: of.iter().filter(|o| o.meets_criteria).count(),
                standing_at_end: of
                    .iter()
                    .filter(|o| {
                        o.simulated_time >= duration - 1e-9
                            && o.standing_until
                                .is_some_and(|t| t >= o.simulated_time - 1e-9)
                    })
                    .count(),
                score_quantiles: [0.0, 0.25, 0.5, 0.75, 1.0].map(|q| quantile(&scores, q)),
                departing: departures.len(),
                median_departure: (!departures.is_empty()).then(|| quantile(&departures, 0.5)),
                median_divergence_rate: (!rates.is_empty()).then(|| quantile(&rates, 0.5)),
            }
        })
        .collect()
}

/// The outcomes as CSV, one row per simulation (the reference first).
pub fn csv(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "spread,sample,score,meets_criteria,standing_until_s,departs_at_s,simulated_time_s,\
         slide_r_mm,slide_l_mm,reason,divergence_rate_per_s\n",
    );
    for o in outcomes {
        let _ = writeln!(
            s,
            "{:?},{},{:?},{},{},{},{:?},{:.3},{:.3},\"{}\",{}",
            o.spread,
            o.sample,
            o.score,
            o.meets_criteria,
            o.standing_until.map_or(String::new(), |t| format!("{t:?}")),
            o.departs_at.map_or(String::new(), |t| format!("{t:?}")),
            o.simulated_time,
            o.foot_slide_mm[0],
            o.foot_slide_mm[1],
            o.reason.as_deref().unwrap_or("").replace('"', "'"),
            o.divergence_rate
                .map_or(String::new(), |r| format!("{r:?}"))
        );
    }
    s
}

/// Two panels against log₁₀ of the spread: the share of samples that meet the criteria, and
/// the score's quartiles beside the reference's score.
pub fn svg(summaries: &[SpreadSummary], reference: f64) -> String {
    use crate::svg::{Chart, Series, grid};
    let x: Vec<f64> = summaries.iter().map(|s| s.spread.log10()).collect();
    let series = |name: &str, y: Vec<f64>, dashed: bool| Series {
        name: name.into(),
        x: x.clone(),
        y,
        dashed,
    };
    let share = Chart {
        title: "samples meeting the baseline criteria".into(),
        x_label: "log10 relative spread".into(),
        y_label: "share".into(),
        series: vec![series(
            "meeting the criteria",
            summaries
                .iter()
                .map(|s| s.meeting_criteria as f64 / s.samples.max(1) as f64)
                .collect(),
            false,
        )],
        markers: Vec::new(),
    };
    let quartile = |k: usize| summaries.iter().map(|s| s.score_quantiles[k]).collect();
    let scores = Chart {
        title: "score".into(),
        x_label: "log10 relative spread".into(),
        y_label: "score".into(),
        series: vec![
            series("median", quartile(2), false),
            series("lower quartile", quartile(1), true),
            series("upper quartile", quartile(3), true),
            series("unperturbed", vec![reference; summaries.len()], true),
        ],
        markers: Vec::new(),
    };
    grid(&[share, scores], 2)
}

/// What `sts-opt robustness` writes to `robustness.json` and prints with `--json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Number of parameters perturbed.
    pub perturbed: usize,
    /// Seed of the deviations.
    pub seed: u64,
    /// The unperturbed simulation.
    pub reference: Outcome,
    /// One summary per spread.
    pub spreads: Vec<SpreadSummary>,
}

/// The summary as the table `sts-opt robustness` prints.
pub fn summary_text(s: &Summary) -> String {
    let r = &s.reference;
    let rated = s.spreads.iter().any(|m| m.median_divergence_rate.is_some());
    let mut text = format!(
        "unperturbed: score {:?}, criteria {}{}; {} parameters perturbed, seed {}\n\
         spread     samples  meet criteria  standing at end  leave the motion (median s)  \
         score min / q1 / median / q3 / max{}\n",
        r.score,
        if r.meets_criteria { "met" } else { "not met" },
        r.divergence_rate
            .map_or(String::new(), |r| format!(", divergence rate {r:.3}/s")),
        s.perturbed,
        s.seed,
        if rated { "  median rate (1/s)" } else { "" }
    );
    for m in &s.spreads {
        let q = m.score_quantiles;
        let rate = match (rated, m.median_divergence_rate) {
            (false, _) => String::new(),
            (true, Some(r)) => format!("  {r:.3}"),
            (true, None) => "  —".to_string(),
        };
        let _ = writeln!(
            text,
            "{:<10} {:>7}  {:>13}  {:>15}  {:>27}  {:.2} / {:.2} / {:.2} / {:.2} / {:.2}{rate}",
            format!("{}%", m.spread * 100.0),
            m.samples,
            m.meeting_criteria,
            m.standing_at_end,
            format!(
                "{}{}",
                m.departing,
                m.median_departure
                    .map_or(String::new(), |t| format!(" ({t:.2})"))
            ),
            q[0],
            q[1],
            q[2],
            q[3],
            q[4]
        );
    }
    text
}
