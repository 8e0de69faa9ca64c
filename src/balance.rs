//! Balance check of a result: does its stand hold past the horizon it was scored over, and does
//! a nudge die out or grow?
//!
//! A search scores a rise over a fixed horizon, so a stand that is a slow fall timed to end just
//! after it meets every criterion (docs/results.md, "Robustness": the committed prosthesis result falls
//! at 5.6 s). This re-simulates the result for longer (`until`, by default twice the horizon),
//! with the scenario's give-up and fall rules, and beside it a twin nudged once by a tiny
//! actuator torque ([`crate::stability`]) whose growth rate is fitted up to the horizon only, so
//! that a fall after it cannot saturate the distance. It reports how long the continued motion
//! stands, where its centre of mass went over the feet, and the rate.

use crate::analysis::{
    FRAME_PERIOD, STANDING_PELVIS_HEIGHT, StandMeasures, column, stand_measures,
};
use crate::evaluate::Evaluator;
use crate::objective::DivergenceSpec;
use crate::scenario::Scenario;
use crate::sim::steps_in;
use serde::{Deserialize, Serialize};

/// Torque (Nm) of the default nudge: in the linear range at 0.125 ms (docs/results.md, "Robustness").
pub const NUDGE_TORQUE: f64 = 1e-3;

/// Seconds after the task's start (the time the pelvis must be standing by) at which the default
/// nudge is given, and again from the nudge to the start of the fit.
pub const NUDGE_DELAY: f64 = 0.5;

/// What a balance check found.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BalanceCheck {
    /// The scenario's horizon (s): the fit window ends there.
    pub horizon: f64,
    /// How far the motion was continued (s).
    pub until: f64,
    /// The nudge and fit window used: the scenario's `objective.divergence` where it has one,
    /// else a [`NUDGE_TORQUE`] nudge on the lumbar extension actuator (or the first) at
    /// [`NUDGE_DELAY`] after the task's start time, fitted from [`NUDGE_DELAY`] later; None
    /// when the model has no torque actuator or the nudge would come after the horizon.
    pub nudge: Option<DivergenceSpec>,
    /// Growth rate of the distance between the two centres of mass (1/s), fitted over the window;
    /// negative: the nudge dies out. None without a nudge or with fewer than two samples.
    pub rate: Option<f64>,
    /// Simulated time of the continued motion (s): `until`, or when it fell or was given up.
    pub simulated: f64,
    /// Why it stopped before `until` (fell, given up), if it did.
    pub stopped: Option<String>,
    /// How the continued motion stands: the interval at [`STANDING_PELVIS_HEIGHT`] and more.
    pub stand: StandMeasures,
    /// Centre of mass minus the calcanei's mean position in the last frame (m): fore-aft x
    /// (positive forward), sideways z (positive to the right).
    pub com_over_feet_at_end: [f64; 2],
    /// Whether the model has prosthetic (passive) joints, on the left: names the sides.
    pub prosthesis: bool,
}

impl BalanceCheck {
    /// Whether the continued motion still stands at `until`.
    pub fn holds(&self) -> bool {
        self.stopped.is_none() && self.stand.standing_at_end
    }

    /// Where the centre of mass went, in words: the larger of its fore-aft and sideways offsets
    /// from the feet in the last frame, the sides named intact and prosthetic on a prosthesis
    /// model.
    pub fn direction(&self) -> &'static str {
        let [x, z] = self.com_over_feet_at_end;
        match (x.abs() >= z.abs(), x >= 0.0, z >= 0.0, self.prosthesis) {
            (true, true, ..) => "forward",
            (true, false, ..) => "backward",
            (false, _, true, true) => "to the right (intact) side",
            (false, _, false, true) => "to the left (prosthetic) side",
            (false, _, true, false) => "to the right",
            (false, _, false, false) => "to the left",
        }
    }

    /// The time constant of the growth (s): e-folding for a positive rate, decay for a negative
    /// one.
    pub fn time_constant(&self) -> Option<f64> {
        self.rate.filter(|r| *r != 0.0).map(|r| 1.0 / r.abs())
    }
}

/// The nudge a balance check gives `s`: see [`BalanceCheck::nudge`].
pub fn nudge_for(s: &Scenario) -> Option<DivergenceSpec> {
    let objective = &s.spec.objective;
    let horizon = objective.duration;
    if let Some(d) = &objective.divergence {
        return (d.start_time < horizon).then(|| DivergenceSpec {
            end_time: Some(horizon),
            weight: 0.0,
            ..d.clone()
        });
    }
    let model = &s.model;
    let dof_name = |a: &crate::model::Actuator| model.dofs[a.dof].name.clone();
    let actuator = model
        .actuators
        .iter()
        .map(dof_name)
        .find(|n| n == "lumbar_extension")
        .or_else(|| model.actuators.first().map(dof_name))?;
    let nudge_time = objective.task.start_time.max(0.0) + NUDGE_DELAY;
    let start_time = nudge_time + NUDGE_DELAY;
    (start_time < horizon).then_some(DivergenceSpec {
        nudge_time,
        actuator,
        torque: NUDGE_TORQUE,
        start_time,
        end_time: Some(horizon),
        max_rate: 0.0,
        weight: 0.0,
    })
}

/// Continues `x`'s motion in `s` (its own model only: no `also_scored_on` models or
/// perturbations) to `until` s with the nudged twin beside it; `until` must be after the
/// scenario's horizon.
pub fn check_balance(s: &Scenario, x: &[f64], until: f64) -> Result<BalanceCheck, String> {
    let horizon = s.spec.objective.duration;
    if !(until.is_finite() && until > horizon) {
        return Err(format!(
            "a balance check continues the motion past the horizon ({horizon} s): {until} s is not after it"
        ));
    }
    let nudge = nudge_for(s);
    let mut continued = s.clone();
    continued.spec.objective.duration = until;
    continued.spec.objective.divergence = nudge.clone();
    continued.spec.also_scored_on.clear();
    continued.also_models.clear();
    continued.perturbations.clear();
    let interval = steps_in(FRAME_PERIOD, s.model.time_step);
    let (score, table) = Evaluator::new(continued).evaluate_recorded(x, interval);
    if score.terms.is_empty() {
        return Err(format!(
            "the motion could not be continued: {}",
            score.reason.unwrap_or_default()
        ));
    }
    let rate = score.divergence_rate;
    let stand = stand_measures(&table, STANDING_PELVIS_HEIGHT)?;
    let last = |label: &str| column(&table, label).map(|c| c.last().copied().unwrap_or(0.0));
    let feet = |axis: &str| -> Result<f64, String> {
        Ok(0.5 * (last(&format!("calcn_r_{axis}"))? + last(&format!("calcn_l_{axis}"))?))
    };
    Ok(BalanceCheck {
        horizon,
        until,
        nudge,
        rate,
        simulated: score.simulated_time,
        stopped: score.reason,
        stand,
        com_over_feet_at_end: [last("com_x")? - feet("x")?, last("com_z")? - feet("z")?],
        prosthesis: !s.model.passive_joints.is_empty(),
    })
}
