//! One evaluation: bind a parameter vector to the scenario's controller and prosthesis, simulate
//! the rise from the settled seated state, and score it (on the scenario's model, and on each of
//! its `also_scored_on` models and under its `also_scored_with` and `also_scored_randomly`
//! perturbations, whose scores it combines: their mean or the worst).
//! Deterministic: the same vector always gives the bitwise same score.

use crate::model::{Model, PassiveJoint};
use crate::objective::{End, Measures, Score};
use crate::output::{Table, record_row, trajectory_labels};
use crate::scenario::{Combine, ProsthesisBinding, Scenario};
use crate::sim::Simulation;
use crate::stability::Divergence;

/// Evaluates parameter vectors of one scenario; holds the settled template simulations.
pub struct Evaluator {
    scenario: Scenario,
    template: Settled,
    /// One per `also_scored_on` model, in order.
    also: Vec<Settled>,
    /// The other cases every candidate is scored in, in the order of `Score::also_scored`.
    cases: Vec<Case>,
}

/// A case a candidate is scored in besides its own: an `also_scored_on` model, or an
/// `also_scored_with` perturbation on the scenario's model.
struct Case {
    /// Index into `Evaluator::also`, or `None` for the scenario's model.
    model: Option<usize>,
    /// (parameter index, factor) pairs applied to the candidate (none for another model);
    /// for a redrawn random perturbation, generation 0's.
    factors: Vec<(usize, f64)>,
    /// For an `also_scored_randomly` perturbation, its number k (1..=samples), by which it is
    /// drawn anew each generation where the setting says `redrawn`.
    random_sample: Option<u64>,
    /// What the case is, for messages: the model file or the perturbation.
    name: String,
}

/// A model settled in the chair, cloned by every evaluation on it.
struct Settled {
    simulation: Simulation,
    /// Centre-of-mass height when settled (m), the reference of the fall test.
    initial_com_height: f64,
}

impl Settled {
    fn new(model: std::sync::Arc<crate::model::Model>) -> Self {
        let simulation = Simulation::new(model);
        let initial_com_height = simulation.state().com.y;
        Self {
            simulation,
            initial_com_height,
        }
    }
}

/// Simulated time (s) between two checks of a candidate's score bound against its cutoff.
pub const CUT_CHECK_INTERVAL: f64 = 0.01;

/// Nm/deg → Nm/rad (and Nm·s/deg → Nm·s/rad).
pub const PER_DEG_TO_PER_RAD: f64 = 180.0 / std::f64::consts::PI;

/// The passive joint a candidate gives a prosthetic joint: stiffness (Nm/rad), damping (Nm·s/rad),
/// the damping while the angle decreases and the rest angle (rad), each the model's own where
/// the scenario does not free it (an unfreed decreasing damping: the model's, or the candidate's
/// damping both ways where the model has none).
pub fn prosthesis_joint(b: &ProsthesisBinding, model: &Model, x: &[f64]) -> PassiveJoint {
    let own = &model.passive_joints[b.passive_joint];
    PassiveJoint {
        dof: own.dof,
        stiffness: x[b.stiffness] * PER_DEG_TO_PER_RAD,
        damping: x[b.damping] * PER_DEG_TO_PER_RAD,
        damping_decreasing: b
            .damping_decreasing
            .map_or(own.damping_decreasing, |i| Some(x[i] * PER_DEG_TO_PER_RAD)),
        rest_angle: b.rest_angle.map_or(own.rest_angle, |i| x[i].to_radians()),
    }
}

/// The scenario's model with a candidate's prosthesis written into its passive joints: the model
/// that candidate is simulated with, for reports and exports.
pub fn model_with_prosthesis(s: &Scenario, x: &[f64]) -> Model {
    let mut model = (*s.model).clone();
    for b in &s.prosthesis {
        model.passive_joints[b.passive_joint] = prosthesis_joint(b, &s.model, x);
    }
    model
}

impl Evaluator {
    /// Settles the scenario's models once; every evaluation starts from a clone of that state.
    pub fn new(scenario: Scenario) -> Self {
        let template = Settled::new(scenario.model.clone());
        let also = scenario
            .also_models
            .iter()
            .cloned()
            .map(Settled::new)
            .collect();
        let models = scenario
            .spec
            .also_scored_on
            .iter()
            .enumerate()
            .map(|(i, path)| Case {
                model: Some(i),
                factors: Vec::new(),
                random_sample: None,
                name: path.clone(),
            });
        let perturbations = scenario.perturbations.iter().map(|p| Case {
            model: None,
            factors: p.factors.clone(),
            random_sample: p.random_sample,
            name: p.name.clone(),
        });
        let cases = models.chain(perturbations).collect();
        Self {
            scenario,
            template,
            also,
            cases,
        }
    }

    /// The other cases every candidate is scored in, in the order of `Score::also_scored`:
    /// each `also_scored_on` model's file, then each `also_scored_with` perturbation as
    /// `name × factor`.
    pub fn case_names(&self) -> Vec<&str> {
        self.cases.iter().map(|c| c.name.as_str()).collect()
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Score of the parameter vector `x` (random perturbations drawn anew each generation take
    /// generation 0's draws).
    pub fn evaluate(&self, x: &[f64]) -> Score {
        self.run(x, 0, None, None)
    }

    /// Score of `x` in generation `generation` of a run (0: outside a run), or, where a `cutoff`
    /// is given, as soon as its score's lower bound ([`Measures::lower_bound`], checked every
    /// [`CUT_CHECK_INTERVAL`] s) exceeds it, that bound with the reason `cut at …` (a cut
    /// candidate's score is therefore above the cutoff and never above its full score). The
    /// generation matters only to random perturbations drawn anew each generation
    /// (`also_scored_randomly`'s `redrawn`): perturbation k is then random perturbation
    /// generation·samples + k, and generation 0 is [`Self::evaluate`]'s.
    pub fn evaluate_in(&self, x: &[f64], generation: u64, cutoff: Option<f64>) -> Score {
        self.run(x, generation, None, cutoff)
    }

    /// Score and trajectory (a frame every `interval` steps) of `x`.
    pub fn evaluate_recorded(&self, x: &[f64], interval: u64) -> (Score, Table) {
        let mut table = Table {
            labels: trajectory_labels(&self.scenario.model),
            rows: Vec::new(),
        };
        let score = self.run(x, 0, Some((&mut table, interval.max(1))), None);
        (score, table)
    }

    /// The score on the scenario's model (recorded, if asked; its terms, time and friction
    /// reversals are the ones reported), combined with the scores in the other cases (the
    /// `also_scored_on` models, the `also_scored_with` perturbations) as `also_scored_as` says. Scores are never negative, so once the mean's sum so far
    /// exceeds the cutoff times the number of models, or one score the cutoff for the worst,
    /// the score does too and the rest are not simulated; each model's own cutoff is what is
    /// left of that sum, or the cutoff itself for the worst. With no other models this is the
    /// scenario model's score exactly (× 1 and ÷ 1 are exact).
    fn run(
        &self,
        x: &[f64],
        generation: u64,
        recording: Option<(&mut Table, u64)>,
        cutoff: Option<f64>,
    ) -> Score {
        let worst = self.scenario.spec.also_scored_as == Combine::Worst;
        let models = (1 + self.cases.len()) as f64;
        let budget = |sum: f64| {
            if worst {
                cutoff
            } else {
                cutoff.map(|c| c * models - sum)
            }
        };
        let mut score = self.run_on(&self.template, x, recording, budget(0.0));
        let (mut sum, mut max) = (score.total, score.total);
        let mut perturbed = Vec::new();
        for case in &self.cases {
            let name = &case.name;
            if let Some(c) = cutoff {
                let cut = if worst {
                    (max > c).then(|| format!("worst at least {max:.4}"))
                } else {
                    (sum > c * models).then(|| format!("mean at least {:.4}", sum / models))
                };
                if let Some(what) = cut {
                    score.reason.get_or_insert_with(|| {
                        format!("cut before {name}: {what}, above the cutoff {c:.4}")
                    });
                    break;
                }
            }
            let settled = case.model.map_or(&self.template, |i| &self.also[i]);
            let drawn;
            let factors = match (case.random_sample, &self.scenario.spec.also_scored_randomly) {
                (Some(k), Some(r)) if r.redrawn && generation > 0 => {
                    drawn = crate::params::random_factors(
                        &self.scenario.random_selection,
                        r.seed,
                        generation * r.samples + k,
                        r.spread,
                    );
                    &drawn
                }
                _ => &case.factors,
            };
            let candidate = if factors.is_empty() {
                x
            } else {
                crate::params::scaled_into(x, factors, &mut perturbed);
                &perturbed
            };
            let other = self.run_on(settled, candidate, None, budget(sum));
            sum += other.total;
            max = max.max(other.total);
            score.also_scored.push(other.total);
            if score.reason.is_none()
                && let Some(r) = other.reason
            {
                score.reason = Some(format!("on {name}: {r}"));
            }
        }
        score.total = if worst { max } else { sum / models };
        score
    }

    fn run_on(
        &self,
        settled: &Settled,
        x: &[f64],
        mut recording: Option<(&mut Table, u64)>,
        cutoff: Option<f64>,
    ) -> Score {
        let s = &self.scenario;
        let failure = |reason: String, time: f64| Score {
            total: s.spec.objective.failure_score,
            terms: Vec::new(),
            simulated_time: time,
            reason: Some(reason),
            friction_reversals: 0,
            also_scored: Vec::new(),
            divergence_rate: None,
        };
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return failure(
                format!("parameter {} is not finite", s.params.params[i].name),
                0.0,
            );
        }
        let mut sim = settled.simulation.clone();
        for b in &s.prosthesis {
            let joint = prosthesis_joint(b, sim.model(), x);
            sim.set_passive_joint(b.passive_joint, joint);
        }
        let model = sim.model().clone();
        let mut controller = s.layout.bind(&model, x);
        let mut measures = match Measures::new(&s.spec.objective, &model) {
            Ok(m) => m,
            Err(e) => return failure(e.to_string(), 0.0),
        };
        let mut divergence = match s
            .spec
            .objective
            .divergence
            .as_ref()
            .map(|d| Divergence::new(d, &model))
            .transpose()
        {
            Ok(d) => d,
            Err(e) => return failure(e.to_string(), 0.0),
        };
        let mut row = Vec::new();
        if let Some((table, _)) = recording.as_mut() {
            record_row(sim.state(), &mut row);
            table.rows.push(row.clone());
        }
        let dt = model.time_step;
        let steps = (s.spec.objective.duration / dt).round() as u64;
        let check_every = crate::sim::steps_in(CUT_CHECK_INTERVAL, dt);
        let mut end = End::Complete;
        for k in 1..=steps {
            if let Err(e) = sim.step(&mut controller) {
                return failure(e.to_string(), sim.state().time);
            }
            measures.update(&model, sim.state(), dt);
            if let Some(d) = divergence.as_mut() {
                d.after_step(k, &sim, &controller);
            }
            let t = sim.state().time;
            if measures.fallen(sim.state(), settled.initial_com_height) {
                end = End::Fell(format!(
                    "fell at t = {t:.3} s (COM below {} of its initial height)",
                    s.spec.objective.fall_fraction
                ));
            } else if let Some(reason) = measures.hopeless(&model, sim.state()) {
                end = End::GaveUp(reason);
            } else if let Some(c) = cutoff
                && k % check_every == 0
            {
                let bound = measures.lower_bound();
                if bound > c {
                    end = End::Cut(format!(
                        "cut at t = {t:.3} s: score at least {bound:.4}, above the cutoff {c:.4}"
                    ));
                }
            }
            if let Some((table, interval)) = recording.as_mut()
                && (k % *interval == 0 || k == steps || end != End::Complete)
            {
                record_row(sim.state(), &mut row);
                table.rows.push(row.clone());
            }
            if end != End::Complete {
                break;
            }
        }
        let cut = matches!(end, End::Cut(_));
        let mut score = measures.finish(end);
        if let Some(d) = divergence.filter(|_| !cut) {
            let term = d.term();
            score.total += term.weighted;
            score.terms.push(term);
            score.divergence_rate = d.rate();
        }
        score.friction_reversals = sim.friction_reversals();
        if !score.total.is_finite() {
            return failure(
                format!("non-finite score ({})", score.total),
                score.simulated_time,
            );
        }
        // No rise scores worse than a blow-up: the failure score bounds every finite score.
        score.total = score.total.min(s.spec.objective.failure_score);
        score
    }
}
