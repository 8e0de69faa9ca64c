//! The divergence term's twin simulation: is the motion an attractor?
//!
//! A noiseless simulation can be tuned to stay within every criterion for the horizon it is
//! scored over while being unstable, so that any change of 0.1 % ends it (docs/results.md,
//! "Robustness"). This measures that directly: a clone of the simulation, nudged once by a tiny
//! actuator torque, runs beside it, and the growth rate of the distance between the two centres
//! of mass is fitted by least squares to ln d(t). A stable stand pulls the twin back (negative
//! rate); an unstable one lets it run away at its largest Lyapunov exponent. The signal is
//! smooth in the parameters where pass/fail counts under perturbations are not.

use crate::model::Model;
use crate::objective::{DivergenceSpec, ObjectiveError, Term};
use crate::sim::{Controller, SimState, Simulation, steps_in};

/// Period (s) at which the twin's distance is sampled for the fit.
pub const SAMPLE_PERIOD: f64 = 0.01;

/// Name of the divergence term in a score's breakdown.
pub const TERM_NAME: &str = "divergence";

/// A controller that adds `torque` Nm to one actuator on top of another controller's output.
struct Nudged<'a, C> {
    inner: &'a mut C,
    actuator: usize,
    torque: f64,
}

impl<C: Controller> Controller for Nudged<'_, C> {
    fn control(&mut self, state: &SimState, excitations: &mut [f64], torques: &mut [f64]) {
        self.inner.control(state, excitations, torques);
        torques[self.actuator] += self.torque;
    }
}

/// Least-squares slope of y against t, accumulated sample by sample (t measured from the first
/// sample, which keeps the sums well conditioned).
#[derive(Debug, Clone, Default)]
struct SlopeFit {
    origin: Option<f64>,
    n: f64,
    sum_t: f64,
    sum_y: f64,
    sum_tt: f64,
    sum_ty: f64,
}

impl SlopeFit {
    fn add(&mut self, t: f64, y: f64) {
        let t = t - *self.origin.get_or_insert(t);
        self.n += 1.0;
        self.sum_t += t;
        self.sum_y += y;
        self.sum_tt += t * t;
        self.sum_ty += t * y;
    }

    /// The slope, or None with fewer than two distinct times.
    fn slope(&self) -> Option<f64> {
        let denominator = self.n * self.sum_tt - self.sum_t * self.sum_t;
        (self.n >= 2.0 && denominator > 0.0)
            .then(|| (self.n * self.sum_ty - self.sum_t * self.sum_y) / denominator)
    }
}

/// One evaluation's divergence measurement: the resolved spec, the twin (simulation and its own
/// copy of the controller `C`, sensor history and all) once made, and the fit.
pub struct Divergence<C> {
    spec: DivergenceSpec,
    actuator: usize,
    /// The nominal step count at which the twin is cloned.
    nudge_step: u64,
    /// The last nominal step of the fit window (`u64::MAX` without an end), counted as the
    /// evaluator counts a horizon's steps so that a window ending at a horizon samples the same
    /// steps whether or not the simulation goes on.
    end_step: u64,
    sample_every: u64,
    twin: Option<(Simulation, C)>,
    fit: SlopeFit,
    /// The last distance sampled (m).
    distance: Option<f64>,
}

/// Checks `spec` against `model` and returns the index of its actuator: the actuator must exist,
/// the torque be finite and not zero, the window start no sooner than the nudge and end after it
/// starts. Scenario loading calls it to refuse a bad spec before any simulation.
pub fn check_divergence(spec: &DivergenceSpec, model: &Model) -> Result<usize, ObjectiveError> {
    let problem = |what: String| Err(ObjectiveError(format!("divergence: {what}")));
    let Some(actuator) = model
        .dof_index(&spec.actuator)
        .and_then(|d| model.actuators.iter().position(|a| a.dof == d))
    else {
        return problem(format!("no torque actuator on DoF `{}`", spec.actuator));
    };
    if !spec.torque.is_finite() || spec.torque == 0.0 {
        return problem(format!(
            "torque {} Nm nudges nothing (give a small non-zero torque)",
            spec.torque
        ));
    }
    let ordered = spec.nudge_time >= 0.0 && spec.start_time >= spec.nudge_time;
    if !ordered {
        return problem(format!(
            "start_time {} s must not be before nudge_time {} s (≥ 0)",
            spec.start_time, spec.nudge_time
        ));
    }
    if let Some(end) = spec
        .end_time
        .filter(|&end| end.is_nan() || end <= spec.start_time)
    {
        return problem(format!(
            "end_time {end} s must be after start_time {} s",
            spec.start_time
        ));
    }
    Ok(actuator)
}

impl<C: Controller + Clone> Divergence<C> {
    /// Resolves `spec` against `model` ([`check_divergence`]; the model's time step sets the
    /// nudge's step, the first at the earliest).
    pub fn new(spec: &DivergenceSpec, model: &Model) -> Result<Self, ObjectiveError> {
        let actuator = check_divergence(spec, model)?;
        let dt = model.time_step;
        Ok(Self {
            spec: spec.clone(),
            actuator,
            nudge_step: ((spec.nudge_time / dt).round() as u64).max(1),
            end_step: spec
                .end_time
                .map_or(u64::MAX, |end| (end / dt).round() as u64),
            sample_every: steps_in(SAMPLE_PERIOD, dt),
            twin: None,
            fit: SlopeFit::default(),
            distance: None,
        })
    }

    /// Called after the nominal simulation's step number `step` (1-based, as
    /// [`Simulation::steps`]) with its controller: makes the twin at the nudge step, then
    /// advances it by one step (nudged on its first) and samples the distance. A twin whose
    /// simulation fails, or that passes the window's end, is dropped; the fit keeps what it
    /// sampled.
    pub fn after_step(&mut self, step: u64, nominal: &Simulation, controller: &C) {
        if step == self.nudge_step {
            self.twin = Some((nominal.clone(), controller.clone()));
            return;
        }
        if step > self.end_step {
            self.twin = None;
        }
        let Some((sim, twin_controller)) = self.twin.as_mut() else {
            return;
        };
        let stepped = if step == self.nudge_step + 1 {
            sim.step(&mut Nudged {
                inner: twin_controller,
                actuator: self.actuator,
                torque: self.spec.torque,
            })
        } else {
            sim.step(twin_controller)
        };
        if stepped.is_err() {
            self.twin = None;
            return;
        }
        let t = nominal.state().time;
        if (step - self.nudge_step).is_multiple_of(self.sample_every) && t >= self.spec.start_time {
            let d = (sim.state().com - nominal.state().com).norm();
            if d > 0.0 {
                self.fit.add(t, d.ln());
                self.distance = Some(d);
            }
        }
    }

    /// The fitted growth rate (1/s), or None with fewer than two samples.
    pub fn rate(&self) -> Option<f64> {
        self.fit.slope()
    }

    /// The last distance sampled between the two centres of mass (m): in the linear range it
    /// scales with the nudge's torque.
    pub fn distance(&self) -> Option<f64> {
        self.distance
    }

    /// The divergence term: the growth rate (0 without one) and its charge.
    pub fn term(&self) -> Term {
        let value = self.rate().unwrap_or(0.0);
        Term {
            name: TERM_NAME.to_string(),
            value,
            weighted: self.spec.weight * (value - self.spec.max_rate).max(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::SlopeFit;

    #[test]
    fn slope_fit_recovers_an_exponential_rate() {
        let mut fit = SlopeFit::default();
        assert_eq!(fit.slope(), None);
        for k in 0..50 {
            let t = 2.0 + 0.01 * k as f64;
            fit.add(t, (1e-9 * (1.7 * t).exp()).ln());
        }
        assert!((fit.slope().unwrap() - 1.7).abs() < 1e-9);
    }
}
