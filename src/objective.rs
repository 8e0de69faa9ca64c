//! The objective (thesis §II-D, methods §5): measures accumulated every step of a simulated rise,
//! then combined into a [`Score`] with its per-term breakdown.
//!
//! Terms: task (pelvis height must reach a minimum by a time and stay), energy (Wang 2012
//! metabolic rate, cubed activation, squared trunk torque), range penalties on DoFs (unnatural
//! joint states, knee overextension), optional foot displacement, and a fall penalty for the
//! simulated time lost when the centre of mass drops below a fraction of its initial height.

use crate::model::{DofKind, Model};
use crate::sim::SimState;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Task: a DoF (pelvis height) must stay at or above `min` from `start_time` on.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// DoF whose value is checked (`pelvis_ty`, m).
    pub dof: String,
    /// Minimum value (m).
    pub min: f64,
    /// From this time on (s).
    pub start_time: f64,
    /// Penalty per m below `min` (absolute part).
    #[serde(default)]
    pub absolute: f64,
    /// Penalty per m² below `min` (squared part).
    #[serde(default)]
    pub squared: f64,
    /// Weight of the term.
    pub weight: f64,
}

/// Energy terms and their weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnergySpec {
    /// Weight of the mean metabolic power per body mass (W/kg, Wang 2012).
    pub metabolic_weight: f64,
    /// Weight of the mean Σ a³ over muscles, divided by the muscle count.
    pub cubed_activation_weight: f64,
    /// Weight of the mean Σ τ² over trunk actuators (Nm²).
    pub trunk_torque_weight: f64,
    /// Slow-twitch fibre ratio r of the Wang model.
    #[serde(default = "default_slow_twitch")]
    pub slow_twitch_ratio: f64,
}

fn default_slow_twitch() -> f64 {
    0.5
}

/// A range penalty (SCONE semantics): per sample p = a·|e| + s·e² with e the distance outside
/// [min, max] (degrees for rotations, m for translations), averaged over the samples of its
/// window [`start_time`, `end_time`]; below `threshold` the term counts 0.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeSpec {
    /// Term name in the breakdown.
    pub name: String,
    /// DoFs penalised (each contributes).
    pub dofs: Vec<String>,
    /// Lower end (deg or m).
    pub min: f64,
    /// Upper end (deg or m).
    pub max: f64,
    /// Absolute penalty a.
    #[serde(default)]
    pub absolute: f64,
    /// Squared penalty s.
    #[serde(default)]
    pub squared: f64,
    /// Weight.
    pub weight: f64,
    /// Results below this count 0.
    #[serde(default)]
    pub threshold: f64,
    /// Active from this time (s).
    #[serde(default)]
    pub start_time: f64,
    /// Active until this time (s); none (the default) is to the end of the simulation. Lets a
    /// term shape one part of the motion only (the seated lean, say) without also charging
    /// what the body does later. Left out of a written scenario when none, so that a scenario
    /// without an end resolves to the same text (and hash) as before the field existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_time: Option<f64>,
}

impl RangeSpec {
    /// Whether the term samples the state at time `t` (s).
    fn active_at(&self, t: f64) -> bool {
        in_window(t, self.start_time, self.end_time)
    }
}

/// Refuses a term window (s) that ends before it starts, naming the `kind` of term and its `name`.
fn check_window(
    kind: &str,
    name: &str,
    start: f64,
    end: Option<f64>,
) -> Result<(), ObjectiveError> {
    match end.filter(|&end| end < start) {
        Some(end) => Err(ObjectiveError(format!(
            "{kind} `{name}`: end_time {end} s is before start_time {start} s"
        ))),
        None => Ok(()),
    }
}

/// The length (s) of a centre-of-mass-over-feet term's window within the simulated duration (at
/// least one step, `dt`, so that an empty window divides by something).
fn com_window(spec: &ComOverFeetSpec, duration: f64, dt: f64) -> f64 {
    (spec.end_time.unwrap_or(duration).min(duration) - spec.start_time).max(dt)
}

/// Whether `t` lies in the window [`start`, `end`] (s) of a term; no end is open-ended.
fn in_window(t: f64, start: f64, end: Option<f64>) -> bool {
    t >= start && end.is_none_or(|end| t <= end)
}

/// A foot kept in place: ∫|y − y(0)| dt / T (vertical) and
/// ∫max(0, ‖(x, z) − (x, z)(0)‖ − allowance) dt / T (horizontal, sliding) of the body's COM
/// position. The allowance lets a term be exactly zero for a foot that stays within it, so the
/// term measures the criterion (no slide beyond 2 cm) rather than creep a friction model with a
/// transition speed always has.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FootSpec {
    /// Body (`calcn_l`).
    pub body: String,
    /// Weight of the vertical displacement (per m).
    pub vertical_weight: f64,
    /// Weight of the horizontal displacement (per m).
    pub horizontal_weight: f64,
    /// Horizontal displacement that is not penalised (m); 0 penalises any.
    #[serde(default)]
    pub horizontal_allowance: f64,
}

/// Early termination of hopeless candidates.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GiveUpSpec {
    /// Time of the check (s).
    pub time: f64,
    /// Minimum task-DoF value (pelvis height, m) at that time.
    pub min: f64,
    /// Bodies that must stay down: a candidate that lifts one of them is given up (a search aid,
    /// not a thesis term), so that a motion standing on the other leg stops scoring as a stand
    /// and pays the fall term for the time it loses; none (the default) checks no body.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lifted: Vec<LiftedSpec>,
    /// A sideways band the whole-body centre of mass must stay in (a search aid, not a thesis
    /// term): a candidate whose centre of mass leaves it is given up, so that a rise tipping over
    /// one leg pays the fall term for the time it loses instead of a graded penalty it could
    /// lower by ending sooner; none (the default) checks nothing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub com_sideways: Option<ComSidewaysSpec>,
    /// How far behind the feet the whole-body centre of mass may be (a search aid, not a thesis
    /// term): a candidate whose centre of mass falls further back is given up, so that a rise
    /// that never brings the body over its feet pays the fall term for the time it loses; none
    /// (the default) checks nothing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub com_behind: Option<ComBehindSpec>,
}

/// The fore-aft limit of [`GiveUpSpec::com_behind`]: the candidate is given up once, at or after
/// `start_time`, the whole-body centre of mass is more than `distance` behind (along −x) the
/// mean of the `bodies`' origins at the same step.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComBehindSpec {
    /// Bodies whose origins' mean the centre of mass is measured from (both calcanei: the heels).
    pub bodies: Vec<String>,
    /// The furthest the centre of mass may be behind them (m).
    pub distance: f64,
    /// Checked from this time (s).
    #[serde(default)]
    pub start_time: f64,
}

/// The sideways band of [`GiveUpSpec::com_sideways`]: the candidate is given up once, at or
/// after `start_time`, the whole-body centre of mass is more than `half_width` sideways (along z,
/// the intact side positive) from the mean of the `bodies`' origins at the first step.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComSidewaysSpec {
    /// Bodies whose origins' mean at the first step is the band's centre (both calcanei: the
    /// middle of the feet as the scenario placed them).
    pub bodies: Vec<String>,
    /// Half the band's width (m).
    pub half_width: f64,
    /// Checked from this time (s).
    #[serde(default)]
    pub start_time: f64,
}

/// A body that must stay down (see [`GiveUpSpec::lifted`]): the candidate is given up once,
/// at or after `start_time`, the body's origin is more than `height` above where it was at the
/// first step, or, where `slide` is set, more than `slide` from there horizontally.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiftedSpec {
    /// Body (`calcn_l`, the prosthetic foot).
    pub body: String,
    /// Rise of the body's origin above its first-step height that gives the candidate up (m).
    pub height: f64,
    /// Horizontal distance of the body's origin from its first-step position that gives the
    /// candidate up (m): a foot dragged along the ground is not standing on; none (the default)
    /// checks height only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slide: Option<f64>,
    /// Checked from this time (s).
    #[serde(default)]
    pub start_time: f64,
}

/// How a simulated rise ended.
#[derive(Debug, Clone, PartialEq)]
pub enum End {
    /// It ran the whole duration.
    Complete,
    /// The centre of mass fell; the reason says when.
    Fell(String),
    /// It was given up as hopeless; the reason says when.
    GaveUp(String),
    /// It was stopped because its score could no longer beat a cutoff
    /// ([`Measures::lower_bound`]); the reason says when.
    Cut(String),
}

/// The whole objective as written in a scenario.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectiveSpec {
    /// Simulated time (s).
    pub duration: f64,
    /// A fall: the COM height drops below this fraction of its initial value.
    pub fall_fraction: f64,
    /// Weight of the fall term: weight × fraction of the duration lost.
    pub fall_weight: f64,
    /// Score of a simulation that blows up (finite, worse than any real rise).
    pub failure_score: f64,
    /// The task term.
    pub task: TaskSpec,
    /// Energy terms.
    pub energy: EnergySpec,
    /// Range penalties.
    #[serde(default)]
    pub ranges: Vec<RangeSpec>,
    /// Give up on a candidate whose pelvis is still below a height at a time (saves the rest of
    /// its simulation); the rest of the task window then counts at its current task penalty.
    #[serde(default)]
    pub give_up: Option<GiveUpSpec>,
    /// Foot displacement terms (the thesis's prosthetic-foot measure; also used against sliding).
    #[serde(default)]
    pub foot_displacement: Vec<FootSpec>,
    /// Load left on the seat (a search aid, not a thesis term): rewards unloading the chair
    /// before a candidate can lift off, where the task term is still flat.
    #[serde(default)]
    pub seat_load: Option<SeatLoadSpec>,
    /// Limits on one contact group's share of a summed vertical load (a search aid, not a thesis
    /// term): the prosthetic foot's share of both feet's load, say, so that the intact leg, whose
    /// ankle muscles can move the centre of pressure, carries enough weight to balance.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub load_share: Vec<LoadShareSpec>,
    /// Limits on where the whole-body centre of mass may be, fore-aft, relative to the feet (a
    /// search aid, not a thesis term): a body standing still has its centre of mass over its
    /// feet, and one whose centre of mass stays behind the heels after the rise is falling back,
    /// however slowly. Graded where the fall term only counts the time lost.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub com_over_feet: Vec<ComOverFeetSpec>,
    /// How fast a nudged twin of the simulation runs away from it (a stability term, not a
    /// thesis term): a stand that is an attractor pulls the twin back, an unstable one tuned to
    /// last the horizon lets the difference grow exponentially ([`crate::stability`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub divergence: Option<DivergenceSpec>,
}

/// The divergence term. At `nudge_time` the simulation is cloned into a twin whose actuator
/// `actuator` gets `torque` Nm more for one time step; both then run in lockstep, and every
/// [`crate::stability::SAMPLE_PERIOD`] s from `start_time` on the distance d (m) between their
/// whole-body centres of mass is sampled. The value is the least-squares slope of ln d against
/// time (1/s): the twin's growth rate, negative where the motion pulls a disturbed body back.
/// Charged: `weight` × max(0, value − `max_rate`). Fewer than two samples (a candidate that
/// ended first, which the fall term charges) give 0.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DivergenceSpec {
    /// When the twin is made and nudged (s).
    pub nudge_time: f64,
    /// The DoF of the torque actuator nudged (`lumbar_extension`).
    pub actuator: String,
    /// The extra torque for that one step (Nm; not zero). Small enough to keep the twin in the
    /// linear range: 1e-3 Nm for 0.125 ms moves the centre of mass by nanometres.
    pub torque: f64,
    /// Start of the window over which the growth rate is fitted (s; not before `nudge_time`).
    pub start_time: f64,
    /// End of that window (s; after `start_time`): the twin is dropped there. None: the window
    /// ends with the simulation. A balance check that continues a motion past its horizon fits
    /// the rate up to the horizon, before a fall can saturate the distance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_time: Option<f64>,
    /// Growth rate not charged (1/s).
    #[serde(default)]
    pub max_rate: f64,
    /// Weight (per 1/s above `max_rate`).
    pub weight: f64,
}

/// A centre-of-mass-over-feet term: per sample, e = the fore-aft (x) distance (m) of the
/// whole-body centre of mass outside [r + `min`, r + `max`], where r is the mean x of the
/// centres of mass of `bodies` (the feet: `calcn_r`, `calcn_l`), plus, where `lateral` is set,
/// its sideways (z) distance beyond `lateral` from their mean z; with `reference_at_start`, r
/// and the mean z are the bodies' at the first step. The value is ∫e dt over
/// [`start_time`, `end_time`] divided by the window's length; after an early end (fall, give-up)
/// the rest of the window counts at the last sample's e, so that falling sooner cannot escape
/// the term.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComOverFeetSpec {
    /// Term name in the breakdown.
    pub name: String,
    /// Bodies whose mean centre-of-mass x is the reference (the feet).
    pub bodies: Vec<String>,
    /// Least x of the centre of mass ahead of the reference that is not charged (m).
    pub min: f64,
    /// Largest x of the centre of mass ahead of the reference that is not charged (m).
    pub max: f64,
    /// Half-width (m) of the sideways band about the bodies' mean z that is not charged; none
    /// (the default) charges fore-aft only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lateral: Option<f64>,
    /// Weight (per m of mean distance outside the band).
    pub weight: f64,
    /// Measure from the bodies' mean centre of mass at the first step (the feet where the
    /// scenario placed them) instead of where they are now, so that a lifted foot moved under
    /// the centre of mass cannot shrink the term; false (the default) follows the bodies.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reference_at_start: bool,
    /// Active from this time (s).
    #[serde(default)]
    pub start_time: f64,
    /// Active until this time (s); none (the default) is to the end of the simulation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_time: Option<f64>,
}

/// A load-share term: per sample, e = max(0, F_group / ΣF_of − `max`) with F the vertical forces
/// (N) of contact groups (all of a group's contacts, the chair's included, as the committed
/// searches that used it were scored), averaged over the samples of [`start_time`, `end_time`].
/// A sample whose summed load is below `min_load` (a fraction of body weight: airborne or
/// fallen) counts 0.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadShareSpec {
    /// Term name in the breakdown.
    pub name: String,
    /// Contact group whose share is limited (`foot_l`).
    pub group: String,
    /// Contact groups whose summed vertical force is the whole; must include `group`. Each
    /// group's force is its ground load: what the chair applies to it (a foot on the seat's edge)
    /// is left out, as the analysis's intact share leaves it out.
    pub of: Vec<String>,
    /// Largest share (0-1) that is not charged.
    pub max: f64,
    /// Weight (per unit of share above `max`).
    pub weight: f64,
    /// Summed load (fraction of body weight) below which a sample counts 0.
    #[serde(default = "default_min_load")]
    pub min_load: f64,
    /// Active from this time (s).
    #[serde(default)]
    pub start_time: f64,
    /// Active until this time (s); none (the default) is to the end of the simulation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_time: Option<f64>,
}

fn default_min_load() -> f64 {
    0.5
}

impl LoadShareSpec {
    /// Whether the term samples the state at time `t` (s).
    fn active_at(&self, t: f64) -> bool {
        in_window(t, self.start_time, self.end_time)
    }
}

/// The seat-load term: mean vertical force of a contact group as a fraction of body weight from
/// `start_time` to the end; after an early end the rest counts at the last load.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeatLoadSpec {
    /// Contact group of the seat (`seat`).
    pub group: String,
    /// Start of the window (s).
    pub start_time: f64,
    /// Weight (per body weight).
    pub weight: f64,
}

/// One term of a score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Term {
    /// Term name.
    pub name: String,
    /// Unweighted result.
    pub value: f64,
    /// Weighted contribution to the total.
    pub weighted: f64,
}

/// A simulated rise's score, lower is better.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Sum of the weighted terms (or the failure score), combined with `also_scored` where a
    /// scenario scores on several models or under perturbations.
    pub total: f64,
    /// Per-term breakdown.
    pub terms: Vec<Term>,
    /// Simulated time reached (s).
    pub simulated_time: f64,
    /// Why the simulation ended early, if it did (fall or failure).
    pub reason: Option<String>,
    /// Friction-force reversals between consecutive steps ([`crate::sim::Simulation::friction_reversals`]):
    /// a numerical-health figure, not a term; a rise whose feet chatter is not to be trusted.
    #[serde(default)]
    pub friction_reversals: u64,
    /// Totals on the scenario's `also_scored_on` models, then under its `also_scored_with`
    /// perturbations, in their order; `total` then combines the scenario model's own total (the
    /// sum of `terms`) with these as `also_scored_as` says (their mean or the worst). Shorter
    /// than the list when the candidate was cut before the last.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub also_scored: Vec<f64>,
    /// Growth rate (1/s) of the nudged twin's distance ([`crate::stability::Divergence::rate`])
    /// where the scenario charges it and the motion lasted into the fit window long enough for
    /// one; the `divergence` term counts 0 without it, so the term cannot tell "no rate" apart.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub divergence_rate: Option<f64>,
}

/// A resolved range term.
#[derive(Debug, Clone)]
struct Range {
    spec: RangeSpec,
    dofs: Vec<usize>,
    /// Factor from model units to the range's units (180/π for rotations).
    scale: Vec<f64>,
    sum: f64,
    samples: f64,
}

/// Per-step accumulation of all measures.
#[derive(Debug, Clone)]
pub struct Measures {
    spec: ObjectiveSpec,
    task_dof: usize,
    ranges: Vec<Range>,
    feet: Vec<Foot>,
    lifted: Vec<Lifted>,
    com_sideways: Option<ComSideways>,
    com_behind: Option<ComBehind>,
    seat: Option<SeatLoad>,
    shares: Vec<LoadShare>,
    com_terms: Vec<ComOverFeet>,
    muscle_mass: Vec<f64>,
    body_mass: f64,
    task_sum: f64,
    task_samples: f64,
    metabolic: f64,
    cubed: f64,
    trunk: f64,
    time: f64,
    steps: f64,
    last_task_penalty: f64,
    current_task_penalty: f64,
}

/// A resolved seat-load term and its accumulators.
#[derive(Debug, Clone)]
struct SeatLoad {
    group: usize,
    body_weight: f64,
    sum: f64,
    last: f64,
}

/// A resolved load-share term and its accumulators.
#[derive(Debug, Clone)]
struct LoadShare {
    group: usize,
    of: Vec<usize>,
    min_load: f64,
    sum: f64,
    samples: f64,
}

/// A resolved centre-of-mass-over-feet term and its accumulators.
#[derive(Debug, Clone)]
struct ComOverFeet {
    bodies: Vec<usize>,
    /// The bodies' mean centre of mass (m) at the first step, where the term measures from it.
    start: Option<nalgebra::Vector3<f64>>,
    /// ∫e dt (m·s) over the samples so far.
    integral: f64,
    /// The last step's e (m), taken in the window or not: what the rest of the window counts
    /// at after an early end.
    last: f64,
}

/// A resolved give-up-when-lifted check.
#[derive(Debug, Clone)]
struct Lifted {
    body: usize,
    height: f64,
    slide: Option<f64>,
    start_time: f64,
    /// The body origin's position (m) at the first step.
    start: Option<Vector3<f64>>,
}

impl Lifted {
    /// What the body, its origin now at `position` (m), has done that gives the candidate up, if
    /// anything: "lifted more than h m" or "slid more than s m".
    fn breach(&self, position: Vector3<f64>) -> Option<String> {
        let d = position - self.start?;
        if d.y > self.height {
            return Some(format!("lifted more than {} m", self.height));
        }
        self.slide
            .filter(|&s| d.x.hypot(d.z) > s)
            .map(|s| format!("slid more than {s} m"))
    }
}

/// A resolved sideways band (see [`GiveUpSpec::com_sideways`]).
#[derive(Debug, Clone)]
struct ComSideways {
    bodies: Vec<usize>,
    half_width: f64,
    start_time: f64,
    /// The band's centre (m, z) from the bodies' origins at the first step.
    centre: Option<f64>,
}

/// A resolved fore-aft limit (see [`GiveUpSpec::com_behind`]).
#[derive(Debug, Clone)]
struct ComBehind {
    bodies: Vec<usize>,
    distance: f64,
    start_time: f64,
}

/// A resolved foot-displacement term and its accumulators.
#[derive(Debug, Clone)]
struct Foot {
    body: usize,
    name: String,
    vertical_weight: f64,
    horizontal_weight: f64,
    horizontal_allowance: f64,
    start: Option<(f64, f64, f64)>,
    vertical: f64,
    horizontal: f64,
}

/// A problem resolving the objective against a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("objective: {0}")]
pub struct ObjectiveError(pub String);

/// The mean of a term's per-sample penalties (0 for a term that took no sample).
fn sample_mean(sum: f64, samples: f64) -> f64 {
    if samples > 0.0 { sum / samples } else { 0.0 }
}

fn range_penalty(e: f64, absolute: f64, squared: f64) -> f64 {
    absolute * e.abs() + squared * e * e
}

/// Wang et al. (2012) metabolic rate (W) of the muscles in `state`, plus the basal 1.51 W/kg.
pub fn metabolic_rate(
    model: &Model,
    state: &SimState,
    muscle_mass: &[f64],
    slow_twitch: f64,
    body_mass: f64,
) -> f64 {
    use std::f64::consts::FRAC_PI_2;
    let r = slow_twitch;
    let mut total = 1.51 * body_mass;
    for (i, out) in state.muscles.iter().enumerate() {
        let (u, a) = (out.excitation, out.activation);
        let f_a =
            40.0 * r * (FRAC_PI_2 * u).sin() + 133.0 * (1.0 - r) * (1.0 - (FRAC_PI_2 * u).cos());
        let f_m =
            74.0 * r * (FRAC_PI_2 * a).sin() + 111.0 * (1.0 - r) * (1.0 - (FRAC_PI_2 * a).cos());
        let l = out.fibre_length / model.muscles[i].optimal_fibre_length;
        let g = if l < 0.5 {
            0.5
        } else if l < 1.0 {
            l
        } else if l < 1.5 {
            -2.0 * l + 3.0
        } else {
            0.0
        };
        let v = out.fibre_velocity;
        let m = muscle_mass[i];
        total += m * f_a
            + m * g * f_m
            + (-0.25 * out.force * v).max(0.0)
            + (-out.active_fibre_force * v).max(0.0);
    }
    total
}

impl Measures {
    /// Resolves DoF and body names against the model.
    pub fn new(spec: &ObjectiveSpec, model: &Model) -> Result<Self, ObjectiveError> {
        let dof = |n: &str| {
            model
                .dof_index(n)
                .ok_or_else(|| ObjectiveError(format!("unknown DoF `{n}`")))
        };
        let task_dof = dof(&spec.task.dof)?;
        let mut ranges = Vec::new();
        for r in &spec.ranges {
            if r.min > r.max {
                return Err(ObjectiveError(format!(
                    "range `{}`: min {} > max {}",
                    r.name, r.min, r.max
                )));
            }
            check_window("range", &r.name, r.start_time, r.end_time)?;
            let dofs = r
                .dofs
                .iter()
                .map(|d| dof(d))
                .collect::<Result<Vec<_>, _>>()?;
            let scale = dofs
                .iter()
                .map(|&d| {
                    if model.dofs[d].kind == DofKind::Rotation {
                        180.0 / std::f64::consts::PI
                    } else {
                        1.0
                    }
                })
                .collect();
            ranges.push(Range {
                spec: r.clone(),
                dofs,
                scale,
                sum: 0.0,
                samples: 0.0,
            });
        }
        let feet = spec
            .foot_displacement
            .iter()
            .map(|f| {
                Ok(Foot {
                    body: model.body_index(&f.body).ok_or_else(|| {
                        ObjectiveError(format!("foot_displacement: unknown body `{}`", f.body))
                    })?,
                    name: f.body.clone(),
                    vertical_weight: f.vertical_weight,
                    horizontal_weight: f.horizontal_weight,
                    horizontal_allowance: f.horizontal_allowance,
                    start: None,
                    vertical: 0.0,
                    horizontal: 0.0,
                })
            })
            .collect::<Result<Vec<_>, ObjectiveError>>()?;
        let lifted = spec
            .give_up
            .iter()
            .flat_map(|g| &g.lifted)
            .map(|l| {
                for (what, value) in [("height", Some(l.height)), ("slide", l.slide)] {
                    if let Some(v) = value.filter(|v| !(v.is_finite() && *v > 0.0)) {
                        return Err(ObjectiveError(format!(
                            "give_up.lifted `{}`: {what} {v} m must be above 0",
                            l.body
                        )));
                    }
                }
                Ok(Lifted {
                    body: give_up_bodies(model, "lifted", std::slice::from_ref(&l.body))?[0],
                    height: l.height,
                    slide: l.slide,
                    start_time: l.start_time,
                    start: None,
                })
            })
            .collect::<Result<Vec<_>, ObjectiveError>>()?;
        let com_sideways = spec
            .give_up
            .as_ref()
            .and_then(|g| g.com_sideways.as_ref())
            .map(|c| {
                if !(c.half_width.is_finite() && c.half_width > 0.0) {
                    return Err(ObjectiveError(format!(
                        "give_up.com_sideways: half_width {} m must be above 0",
                        c.half_width
                    )));
                }
                Ok(ComSideways {
                    bodies: give_up_bodies(model, "com_sideways", &c.bodies)?,
                    half_width: c.half_width,
                    start_time: c.start_time,
                    centre: None,
                })
            })
            .transpose()?;
        let com_behind = spec
            .give_up
            .as_ref()
            .and_then(|g| g.com_behind.as_ref())
            .map(|c| {
                if !(c.distance.is_finite() && c.distance >= 0.0) {
                    return Err(ObjectiveError(format!(
                        "give_up.com_behind: distance {} m must be 0 or more",
                        c.distance
                    )));
                }
                Ok(ComBehind {
                    bodies: give_up_bodies(model, "com_behind", &c.bodies)?,
                    distance: c.distance,
                    start_time: c.start_time,
                })
            })
            .transpose()?;
        let seat = spec
            .seat_load
            .as_ref()
            .map(|sl| {
                Ok(SeatLoad {
                    group: model.contact_group_index(&sl.group).ok_or_else(|| {
                        ObjectiveError(format!("seat_load: unknown contact group `{}`", sl.group))
                    })?,
                    body_weight: model.weight(),
                    sum: 0.0,
                    last: 0.0,
                })
            })
            .transpose()?;
        let group = |term: &str, g: &str| {
            model.contact_group_index(g).ok_or_else(|| {
                ObjectiveError(format!("load_share `{term}`: unknown contact group `{g}`"))
            })
        };
        let mut shares = Vec::new();
        for ls in &spec.load_share {
            if !ls.of.contains(&ls.group) {
                return Err(ObjectiveError(format!(
                    "load_share `{}`: `of` {:?} does not include its group `{}`",
                    ls.name, ls.of, ls.group
                )));
            }
            check_window("load_share", &ls.name, ls.start_time, ls.end_time)?;
            shares.push(LoadShare {
                group: group(&ls.name, &ls.group)?,
                of: ls
                    .of
                    .iter()
                    .map(|g| group(&ls.name, g))
                    .collect::<Result<_, _>>()?,
                min_load: ls.min_load * model.weight(),
                sum: 0.0,
                samples: 0.0,
            });
        }
        let mut com_terms = Vec::new();
        for c in &spec.com_over_feet {
            if c.min > c.max {
                return Err(ObjectiveError(format!(
                    "com_over_feet `{}`: min {} > max {}",
                    c.name, c.min, c.max
                )));
            }
            if let Some(half) = c.lateral.filter(|&half| half < 0.0) {
                return Err(ObjectiveError(format!(
                    "com_over_feet `{}`: lateral half-width {half} is negative",
                    c.name
                )));
            }
            if c.bodies.is_empty() {
                return Err(ObjectiveError(format!(
                    "com_over_feet `{}`: no bodies to measure from",
                    c.name
                )));
            }
            check_window("com_over_feet", &c.name, c.start_time, c.end_time)?;
            com_terms.push(ComOverFeet {
                bodies: c
                    .bodies
                    .iter()
                    .map(|b| {
                        model.body_index(b).ok_or_else(|| {
                            ObjectiveError(format!(
                                "com_over_feet `{}`: unknown body `{b}`",
                                c.name
                            ))
                        })
                    })
                    .collect::<Result<_, _>>()?,
                start: None,
                integral: 0.0,
                last: 0.0,
            });
        }
        let md = &model.muscle_dynamics;
        let muscle_mass = model
            .muscles
            .iter()
            .map(|m| {
                m.max_isometric_force / md.specific_tension
                    * md.tissue_density
                    * m.optimal_fibre_length
            })
            .collect();
        Ok(Self {
            spec: spec.clone(),
            task_dof,
            ranges,
            feet,
            lifted,
            com_sideways,
            com_behind,
            seat,
            shares,
            com_terms,
            muscle_mass,
            body_mass: model.total_mass(),
            task_sum: 0.0,
            task_samples: 0.0,
            metabolic: 0.0,
            cubed: 0.0,
            trunk: 0.0,
            time: 0.0,
            steps: 0.0,
            last_task_penalty: 0.0,
            current_task_penalty: 0.0,
        })
    }

    /// Accumulates one step's state (`dt` s after the previous one).
    pub fn update(&mut self, model: &Model, state: &SimState, dt: f64) {
        let t = state.time;
        self.time = t;
        self.steps += 1.0;
        let e = (self.spec.task.min - state.q[self.task_dof]).max(0.0);
        self.current_task_penalty =
            range_penalty(e, self.spec.task.absolute, self.spec.task.squared);
        if t >= self.spec.task.start_time {
            self.last_task_penalty = self.current_task_penalty;
            self.task_sum += self.last_task_penalty;
            self.task_samples += 1.0;
        }
        for r in &mut self.ranges {
            if !r.spec.active_at(t) {
                continue;
            }
            let mut p = 0.0;
            for (&d, &s) in r.dofs.iter().zip(&r.scale) {
                let v = state.q[d] * s;
                let e = if v < r.spec.min {
                    v - r.spec.min
                } else if v > r.spec.max {
                    v - r.spec.max
                } else {
                    0.0
                };
                p += range_penalty(e, r.spec.absolute, r.spec.squared);
            }
            r.sum += p;
            r.samples += 1.0;
        }
        self.metabolic += metabolic_rate(
            model,
            state,
            &self.muscle_mass,
            self.spec.energy.slow_twitch_ratio,
            self.body_mass,
        ) * dt;
        let n = state.muscles.len().max(1) as f64;
        self.cubed += state
            .muscles
            .iter()
            .map(|m| m.activation.powi(3))
            .sum::<f64>()
            / n
            * dt;
        self.trunk += state.actuator_torques.iter().map(|t| t * t).sum::<f64>() * dt;
        if let (Some(seat), Some(spec)) = (&mut self.seat, &self.spec.seat_load) {
            seat.last = state.contacts[seat.group].force.y.max(0.0) / seat.body_weight;
            if t >= spec.start_time {
                seat.sum += seat.last * dt;
            }
        }
        for (ls, spec) in self.shares.iter_mut().zip(&self.spec.load_share) {
            if !spec.active_at(t) {
                continue;
            }
            let load = |g: usize| {
                let c = &state.contacts[g];
                (c.force.y - c.chair_force.y).max(0.0)
            };
            let whole: f64 = ls.of.iter().map(|&g| load(g)).sum();
            if whole >= ls.min_load {
                ls.sum += (load(ls.group) / whole - spec.max).max(0.0);
            }
            ls.samples += 1.0;
        }
        for (c, spec) in self.com_terms.iter_mut().zip(&self.spec.com_over_feet) {
            let (mut offset, _) = state.com_relative_to(&c.bodies);
            if spec.reference_at_start {
                let start = *c.start.get_or_insert(state.com - offset);
                offset = state.com - start;
            }
            let ahead = offset.x;
            let sideways = spec
                .lateral
                .map_or(0.0, |half| (offset.z.abs() - half).max(0.0));
            c.last = (spec.min - ahead).max(0.0) + (ahead - spec.max).max(0.0) + sideways;
            if in_window(t, spec.start_time, spec.end_time) {
                c.integral += c.last * dt;
            }
        }
        for f in &mut self.feet {
            let p = state.body_poses[f.body].translation.vector;
            let (x0, y0, z0) = *f.start.get_or_insert((p.x, p.y, p.z));
            f.vertical += (p.y - y0).abs() * dt;
            f.horizontal += ((p.x - x0).hypot(p.z - z0) - f.horizontal_allowance).max(0.0) * dt;
        }
        for l in &mut self.lifted {
            l.start
                .get_or_insert(state.body_poses[l.body].translation.vector);
        }
        if let Some(c) = self.com_sideways.as_mut().filter(|c| c.centre.is_none()) {
            c.centre = Some((state.com - state.com_relative_to(&c.bodies).0).z);
        }
    }

    /// A lower bound of the final score, from the state so far: every term's accumulated penalty
    /// divided by the most samples (or seconds) it can still be averaged over. Penalties are never
    /// negative, so whatever happens next (standing, falling, being given up) the score can only
    /// be at least this. Allocation-free; used to stop candidates that cannot beat a cutoff.
    pub fn lower_bound(&self) -> f64 {
        let mut total = 0.0;
        self.visit_bounds(|_, value, weight| total += value * weight);
        total
    }

    /// Calls `f(name, lower bound of the term's value, weight)` for every term (see
    /// [`Self::lower_bound`]).
    fn visit_bounds(&self, mut f: impl FnMut(std::fmt::Arguments, f64, f64)) {
        let s = &self.spec;
        let duration = s.duration;
        let dt = if self.steps > 0.0 {
            self.time / self.steps
        } else {
            return;
        };
        // At most this many samples fall in [start, end] (one spare for rounding).
        let samples_between = |start: f64, end: f64| {
            ((end.min(duration) - start.max(0.0)).max(0.0) / dt).ceil() + 1.0
        };
        let samples_after = |start: f64| samples_between(start, duration);
        f(
            format_args!("task"),
            self.task_sum / samples_after(s.task.start_time),
            s.task.weight,
        );
        let per_body = duration * self.body_mass;
        f(
            format_args!("metabolic"),
            self.metabolic / per_body,
            s.energy.metabolic_weight,
        );
        f(
            format_args!("cubed_activation"),
            self.cubed / duration,
            s.energy.cubed_activation_weight,
        );
        f(
            format_args!("trunk_torque"),
            self.trunk / duration,
            s.energy.trunk_torque_weight,
        );
        // A windowed term's sum over the most samples its window can hold.
        let window_mean = |sum: f64, start: f64, end: Option<f64>| {
            sum / samples_between(start, end.unwrap_or(duration))
        };
        for r in &self.ranges {
            let mean = window_mean(r.sum, r.spec.start_time, r.spec.end_time);
            let value = if mean < r.spec.threshold { 0.0 } else { mean };
            f(format_args!("{}", r.spec.name), value, r.spec.weight);
        }
        for foot in &self.feet {
            f(
                format_args!("foot_vertical_{}", foot.name),
                foot.vertical / duration,
                foot.vertical_weight,
            );
            f(
                format_args!("foot_horizontal_{}", foot.name),
                foot.horizontal / duration,
                foot.horizontal_weight,
            );
        }
        if let (Some(seat), Some(spec)) = (&self.seat, &s.seat_load) {
            let window = (duration - spec.start_time).max(dt);
            f(format_args!("seat_load"), seat.sum / window, spec.weight);
        }
        for (ls, spec) in self.shares.iter().zip(&s.load_share) {
            let value = window_mean(ls.sum, spec.start_time, spec.end_time);
            f(format_args!("{}", spec.name), value, spec.weight);
        }
        for (c, spec) in self.com_terms.iter().zip(&s.com_over_feet) {
            let window = com_window(spec, duration, dt);
            f(
                format_args!("{}", spec.name),
                c.integral / window,
                spec.weight,
            );
        }
        f(format_args!("fall"), 0.0, s.fall_weight);
    }

    /// Why the candidate should be given up, if it should: at or after the give-up time with the
    /// task DoF still below the give-up minimum, with a body that must stay down lifted or slid
    /// (see [`GiveUpSpec::lifted`]), with the centre of mass out of its sideways band (see
    /// [`GiveUpSpec::com_sideways`]) or too far behind the feet (see [`GiveUpSpec::com_behind`]).
    /// Allocates only for the reason of a candidate given up.
    pub fn hopeless(&self, model: &Model, state: &SimState) -> Option<String> {
        let g = self.spec.give_up.as_ref()?;
        if state.time >= g.time && state.q[self.task_dof] < g.min {
            return Some(format!(
                "given up at t = {:.3} s (pelvis still below the give-up height)",
                state.time
            ));
        }
        let lifted = self
            .lifted
            .iter()
            .filter(|l| state.time >= l.start_time)
            .find_map(|l| {
                l.breach(state.body_poses[l.body].translation.vector)
                    .map(|what| {
                        format!(
                            "given up at t = {:.3} s ({} {what})",
                            state.time, model.bodies[l.body].name
                        )
                    })
            });
        lifted
            .or_else(|| {
                let c = self.com_sideways.as_ref()?;
                let sideways = state.com.z - c.centre?;
                (state.time >= c.start_time && sideways.abs() > c.half_width).then(|| {
                    format!(
                        "given up at t = {:.3} s (centre of mass {sideways:.3} m sideways, beyond \
                         {} m)",
                        state.time, c.half_width
                    )
                })
            })
            .or_else(|| {
                let c = self.com_behind.as_ref()?;
                let behind = -state.com_relative_to(&c.bodies).0.x;
                (state.time >= c.start_time && behind > c.distance).then(|| {
                    format!(
                        "given up at t = {:.3} s (centre of mass {behind:.3} m behind the feet, \
                         beyond {} m)",
                        state.time, c.distance
                    )
                })
            })
    }

    /// Whether the COM has fallen below the fall fraction of `initial_com_height`.
    pub fn fallen(&self, state: &SimState, initial_com_height: f64) -> bool {
        state.com.y < self.spec.fall_fraction * initial_com_height
    }

    /// The score. After a fall the lost part of the task window counts at the full task penalty
    /// (pelvis on the ground); after giving up, at the task penalty of the last state. Both pay
    /// the fall term for the fraction of time lost: a candidate that will not stand must not
    /// escape the terms it would have accumulated standing (sliding, standing height) by being
    /// stopped early.
    pub fn finish(self, end: End) -> Score {
        if let End::Cut(reason) = end {
            let mut terms = Vec::new();
            self.visit_bounds(|name, value, weight| {
                terms.push(Term {
                    name: name.to_string(),
                    value,
                    weighted: value * weight,
                })
            });
            return Score {
                total: terms.iter().map(|t| t.weighted).sum(),
                terms,
                simulated_time: self.time,
                reason: Some(reason),
                friction_reversals: 0,
                also_scored: Vec::new(),
                divergence_rate: None,
            };
        }
        let s = &self.spec;
        let duration = s.duration;
        let lost = (duration - self.time).max(0.0);
        let mut terms = Vec::new();
        let mut push = |name: &str, value: f64, weight: f64| {
            terms.push(Term {
                name: name.to_string(),
                value,
                weighted: value * weight,
            });
        };
        let dt = if self.steps > 0.0 {
            self.time / self.steps
        } else {
            0.0
        };
        let window = (duration - s.task.start_time).max(dt);
        let lost_in_window = lost.min(window);
        let fallen_penalty = range_penalty(s.task.min, s.task.absolute, s.task.squared);
        let task_value = if end != End::Complete {
            let penalty_after = match end {
                End::Fell(_) => self.last_task_penalty.max(fallen_penalty),
                _ => self.current_task_penalty,
            };
            (self.task_sum * dt + penalty_after * lost_in_window) / window
        } else if self.task_samples > 0.0 {
            self.task_sum / self.task_samples
        } else {
            0.0
        };
        push("task", task_value, s.task.weight);
        let simulated = self.time.max(dt);
        push(
            "metabolic",
            self.metabolic / simulated / self.body_mass,
            s.energy.metabolic_weight,
        );
        push(
            "cubed_activation",
            self.cubed / simulated,
            s.energy.cubed_activation_weight,
        );
        push(
            "trunk_torque",
            self.trunk / simulated,
            s.energy.trunk_torque_weight,
        );
        for r in &self.ranges {
            let mean = sample_mean(r.sum, r.samples);
            let value = if mean < r.spec.threshold { 0.0 } else { mean };
            push(&r.spec.name, value, r.spec.weight);
        }
        for f in &self.feet {
            push(
                &format!("foot_vertical_{}", f.name),
                f.vertical / duration,
                f.vertical_weight,
            );
            push(
                &format!("foot_horizontal_{}", f.name),
                f.horizontal / duration,
                f.horizontal_weight,
            );
        }
        if let (Some(seat), Some(spec)) = (&self.seat, &s.seat_load) {
            let window = (duration - spec.start_time).max(dt);
            let lost = (duration - self.time.max(spec.start_time)).max(0.0);
            push(
                "seat_load",
                (seat.sum + seat.last * lost) / window,
                spec.weight,
            );
        }
        for (ls, spec) in self.shares.iter().zip(&s.load_share) {
            push(&spec.name, sample_mean(ls.sum, ls.samples), spec.weight);
        }
        for (c, spec) in self.com_terms.iter().zip(&s.com_over_feet) {
            let end = spec.end_time.unwrap_or(duration).min(duration);
            let lost = (end - self.time.max(spec.start_time)).max(0.0);
            push(
                &spec.name,
                (c.integral + c.last * lost) / com_window(spec, duration, dt),
                spec.weight,
            );
        }
        push(
            "fall",
            if end != End::Complete {
                lost / duration
            } else {
                0.0
            },
            s.fall_weight,
        );
        let total = terms.iter().map(|t| t.weighted).sum();
        let reason = match end {
            End::Complete => None,
            End::Fell(r) | End::GaveUp(r) | End::Cut(r) => Some(r),
        };
        Score {
            total,
            terms,
            simulated_time: self.time,
            reason,
            friction_reversals: 0,
            also_scored: Vec::new(),
            divergence_rate: None,
        }
    }
}

/// The model's indices of a give-up rule's bodies (`rule` names the rule in messages): refuses
/// an empty list and names an unknown body.
fn give_up_bodies(
    model: &Model,
    rule: &str,
    names: &[String],
) -> Result<Vec<usize>, ObjectiveError> {
    if names.is_empty() {
        return Err(ObjectiveError(format!(
            "give_up.{rule}: no bodies to measure the centre of mass from"
        )));
    }
    names
        .iter()
        .map(|b| {
            model
                .body_index(b)
                .ok_or_else(|| ObjectiveError(format!("give_up.{rule}: unknown body `{b}`")))
        })
        .collect()
}
