//! Open-loop controllers: constant excitations and excitation tables, with optional trunk torques.
//! (The reflex controller builds on the same [`Controller`] trait.)

use crate::model::Model;
use crate::sim::{Controller, SimState};

/// Every muscle at one constant excitation, all actuator torques zero.
#[derive(Debug, Clone)]
pub struct ConstantExcitation {
    /// Excitation for each muscle.
    pub excitations: Vec<f64>,
}

impl ConstantExcitation {
    /// All muscles at `value`.
    pub fn uniform(model: &Model, value: f64) -> Self {
        Self {
            excitations: vec![value; model.muscles.len()],
        }
    }
}

impl Controller for ConstantExcitation {
    fn control(&mut self, _state: &SimState, excitations: &mut [f64], torques: &mut [f64]) {
        excitations.copy_from_slice(&self.excitations);
        torques.fill(0.0);
    }
}

/// Excitations and actuator torques as piecewise-linear functions of time (a table with a time
/// column); channels not in the table stay at `default_excitation` (muscles) or 0 (torques).
#[derive(Debug, Clone)]
pub struct ExcitationTable {
    /// Sample times in s, increasing.
    pub times: Vec<f64>,
    /// For each muscle, its column in `values` (None: default).
    pub muscle_columns: Vec<Option<usize>>,
    /// For each actuator, its column in `values` (None: zero torque).
    pub actuator_columns: Vec<Option<usize>>,
    /// Rows of values, one per time.
    pub values: Vec<Vec<f64>>,
    /// Excitation of muscles not in the table.
    pub default_excitation: f64,
}

impl ExcitationTable {
    fn sample(&self, column: usize, t: f64) -> f64 {
        let k = self.times.partition_point(|&x| x <= t);
        if k == 0 {
            return self.values[0][column];
        }
        if k >= self.times.len() {
            return self.values[self.times.len() - 1][column];
        }
        let (t0, t1) = (self.times[k - 1], self.times[k]);
        let w = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
        self.values[k - 1][column] * (1.0 - w) + self.values[k][column] * w
    }
}

impl Controller for ExcitationTable {
    fn control(&mut self, state: &SimState, excitations: &mut [f64], torques: &mut [f64]) {
        for (e, col) in excitations.iter_mut().zip(&self.muscle_columns) {
            *e = col.map_or(self.default_excitation, |c| self.sample(c, state.time));
        }
        for (t, col) in torques.iter_mut().zip(&self.actuator_columns) {
            *t = col.map_or(0.0, |c| self.sample(c, state.time));
        }
    }
}
