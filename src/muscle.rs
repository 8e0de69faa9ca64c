//! Hill-type muscle–tendon unit: Millard-2012-style equilibrium model with fibre damping, in the
//! polynomial form Hyfydy uses (methods §1). Pure functions plus a small per-muscle state; the
//! simulation calls [`MuscleState::step`] once per time step, allocation-free.
//!
//! Normalised quantities: fibre length l = l_CE/l_opt, fibre velocity v = v_CE/(v_max·l_opt)
//! (lengthening positive), tendon strain ε = (l_T − l_slack)/l_slack, forces as fractions of F_max.

use crate::model::{FibreSolver, Muscle, MuscleDynamics};

/// Normalised tendon force F_T/F_max at strain ε: 260.972·ε² + 7.9706·ε for ε > 0, else 0.
pub fn tendon_force(strain: f64) -> f64 {
    if strain > 0.0 {
        strain * (260.972 * strain + 7.9706)
    } else {
        0.0
    }
}

/// Active force–length multiplier at normalised fibre length l:
/// 1.5·(l−1)³ − 2.75·(l−1)² + 1 on (0.46899, 1.80528), else 0.
pub fn active_force_length(l: f64) -> f64 {
    if l > 0.46899 && l < 1.80528 {
        let x = l - 1.0;
        (1.5 * x - 2.75) * x * x + 1.0
    } else {
        0.0
    }
}

/// Force–velocity multiplier at normalised fibre velocity v (shortening negative).
pub fn force_velocity(v: f64) -> f64 {
    if v <= -1.0 {
        0.0
    } else if v < 0.0 {
        0.227 * (v + 1.0) / (0.227 - v)
    } else {
        (1.6 * v + 0.110) / (0.110 + v)
    }
}

/// Passive fibre force multiplier at normalised fibre length l: 1.08027·(l−1)³ + 1.27368·(l−1)²
/// for l > 1, else 0.
pub fn passive_force_length(l: f64) -> f64 {
    if l > 1.0 {
        let x = l - 1.0;
        (1.08027 * x + 1.27368) * x * x
    } else {
        0.0
    }
}

/// Force-balance residual (fraction of F_max) above which a Newton fibre length is taken as
/// failed and the bracketed search is run instead.
const NEWTON_FALLBACK_RESIDUAL: f64 = 1e-3;

/// Force-balance residual (fraction of F_max) at which Newton stops before its iteration limit:
/// far below any force the model resolves (1 µN for a 1 kN muscle).
const NEWTON_CONVERGED_RESIDUAL: f64 = 1e-9;

/// d f_T / d ε of [`tendon_force`].
fn tendon_force_slope(strain: f64) -> f64 {
    if strain > 0.0 {
        2.0 * 260.972 * strain + 7.9706
    } else {
        0.0
    }
}

/// d f_L / d l of [`active_force_length`].
fn active_force_length_slope(l: f64) -> f64 {
    if l > 0.46899 && l < 1.80528 {
        let x = l - 1.0;
        (4.5 * x - 5.5) * x
    } else {
        0.0
    }
}

/// d f_V / d v of [`force_velocity`].
fn force_velocity_slope(v: f64) -> f64 {
    if v <= -1.0 {
        0.0
    } else if v < 0.0 {
        0.227 * 1.227 / ((0.227 - v) * (0.227 - v))
    } else {
        (1.6 * 0.110 - 0.110) / ((0.110 + v) * (0.110 + v))
    }
}

/// d f_P / d l of [`passive_force_length`].
fn passive_force_length_slope(l: f64) -> f64 {
    if l > 1.0 {
        let x = l - 1.0;
        (3.0 * 1.08027 * x + 2.0 * 1.27368) * x
    } else {
        0.0
    }
}

/// Activation dynamics da/dt = (u − a)·(u·(r_act − r_deact) + r_deact), integrated exactly for a
/// constant excitation over the step (stable for any dt). Returns the new activation.
pub fn activation_step(activation: f64, excitation: f64, dt: f64, md: &MuscleDynamics) -> f64 {
    let rate = excitation * (md.activation_rate - md.deactivation_rate) + md.deactivation_rate;
    excitation + (activation - excitation) * (-rate * dt).exp()
}

/// Everything known about a muscle after a step (SI units).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MuscleOutput {
    /// Neural excitation u in [u_min, 1].
    pub excitation: f64,
    /// Activation a.
    pub activation: f64,
    /// Fibre length l_CE in m.
    pub fibre_length: f64,
    /// Fibre velocity v_CE in m/s (lengthening positive).
    pub fibre_velocity: f64,
    /// Muscle–tendon length in m.
    pub mtu_length: f64,
    /// Muscle–tendon lengthening velocity in m/s.
    pub mtu_velocity: f64,
    /// Tendon (= MTU) force in N.
    pub force: f64,
    /// Active contractile fibre force a·f_L·f_V·F_max in N (for the metabolic model).
    pub active_fibre_force: f64,
    /// Active force–length multiplier at this fibre length.
    pub force_length: f64,
}

/// Geometry-independent constants of one muscle, precomputed.
#[derive(Debug, Clone, Copy)]
pub struct MuscleParams {
    /// F_max in N.
    pub max_force: f64,
    /// l_opt in m.
    pub optimal_length: f64,
    /// Tendon slack length in m.
    pub slack_length: f64,
    /// Fibre height h = l_opt·sin α_opt (constant with pennation), m.
    pub fibre_height: f64,
    /// v_max·l_opt in m/s.
    pub velocity_scale: f64,
    /// Fibre damping β.
    pub damping: f64,
    /// Rigid tendon.
    pub rigid_tendon: bool,
    /// How [`MuscleState::step`] finds an elastic-tendon fibre length.
    pub fibre_solver: FibreSolver,
}

impl MuscleParams {
    /// Constants of a model muscle.
    pub fn new(m: &Muscle, md: &MuscleDynamics) -> Self {
        Self {
            max_force: m.max_isometric_force,
            optimal_length: m.optimal_fibre_length,
            slack_length: m.tendon_slack_length,
            fibre_height: m.optimal_fibre_length * m.pennation_angle.sin(),
            velocity_scale: md.max_contraction_velocity * m.optimal_fibre_length,
            damping: md.fibre_damping,
            rigid_tendon: m.tendon_slack_length
                < md.rigid_tendon_below_ratio * m.optimal_fibre_length,
            fibre_solver: FibreSolver::Bracketed,
        }
    }

    /// Shortest admissible fibre length (pennation below about 84°), m.
    fn min_fibre_length(&self) -> f64 {
        (self.fibre_height / 0.995).max(0.05 * self.optimal_length)
    }

    /// cos α for fibre length `l_ce` (m).
    pub fn cos_pennation(&self, l_ce: f64) -> f64 {
        let s = self.fibre_height / l_ce;
        (1.0 - s * s).max(0.0).sqrt()
    }

    /// Fibre force along the fibre (N) and the active part, at length `l_ce` (m), velocity
    /// `v_ce` (m/s) and activation `a`.
    pub fn fibre_force(&self, a: f64, l_ce: f64, v_ce: f64) -> (f64, f64) {
        let l = l_ce / self.optimal_length;
        let v = v_ce / self.velocity_scale;
        let active = a * active_force_length(l) * force_velocity(v);
        let total = active + passive_force_length(l) + self.damping * v;
        (self.max_force * total, self.max_force * active)
    }

    /// Tendon force (N) when the MTU has length `l_mtu` and the fibre `l_ce`.
    pub fn tendon_force_at(&self, l_mtu: f64, l_ce: f64) -> f64 {
        let l_t = l_mtu - l_ce * self.cos_pennation(l_ce);
        self.max_force * tendon_force((l_t - self.slack_length) / self.slack_length)
    }

    /// MTU force (N) in static equilibrium (v_CE = 0) at MTU length `l_mtu` (m) and activation
    /// `a`: with `a = 0`, the passive force a pose alone stretches the muscle to, before anything
    /// moves.
    pub fn static_force(&self, a: f64, l_mtu: f64) -> f64 {
        let l_ce = MuscleState::equilibrium(self, a, l_mtu).fibre_length;
        self.mtu_force(a, l_mtu, l_ce, 0.0).0
    }

    /// The force the MTU pulls with (N) and the fibre's active force (N) at MTU length `l_mtu`
    /// (m), fibre length `l_ce` (m) and fibre velocity `v_ce` (m/s): a rigid tendon transmits the
    /// fibre force along the line of pull (never pushing), an elastic one its own force.
    fn mtu_force(&self, a: f64, l_mtu: f64, l_ce: f64, v_ce: f64) -> (f64, f64) {
        let (fibre, active) = self.fibre_force(a, l_ce, v_ce);
        let force = if self.rigid_tendon {
            (fibre * self.cos_pennation(l_ce)).max(0.0)
        } else {
            self.tendon_force_at(l_mtu, l_ce)
        };
        (force, active)
    }

    /// Backward-Euler fibre length (m) at MTU length `l_mtu` (m) and activation `a` by
    /// `iterations` Newton steps on the force balance F_T(l) = F_M(l, (l − l_prev)/dt)·cos α(l)
    /// (`previous`: l_prev, m), starting from `start` (m), with the analytic slope and every
    /// iterate kept inside the feasible fibre lengths.
    fn newton_length(
        &self,
        a: f64,
        l_mtu: f64,
        previous: f64,
        start: f64,
        dt: f64,
        iterations: usize,
    ) -> f64 {
        let min = self.min_fibre_length();
        let max = (l_mtu * l_mtu + self.fibre_height * self.fibre_height)
            .sqrt()
            .max(min * 1.001);
        let (lo, vs, h2) = (
            self.optimal_length,
            self.velocity_scale,
            self.fibre_height * self.fibre_height,
        );
        let residual_and_slope = |l: f64| {
            let cos = self.cos_pennation(l);
            let strain = (l_mtu - l * cos - self.slack_length) / self.slack_length;
            let (norm_l, norm_v) = (l / lo, (l - previous) / (dt * vs));
            let (f_l, f_v) = (active_force_length(norm_l), force_velocity(norm_v));
            let fibre = a * f_l * f_v + passive_force_length(norm_l) + self.damping * norm_v;
            let residual = tendon_force(strain) - fibre * cos;
            let tendon_slope = -tendon_force_slope(strain) / (self.slack_length * cos);
            let fibre_slope = a * active_force_length_slope(norm_l) * f_v / lo
                + a * f_l * force_velocity_slope(norm_v) / (dt * vs)
                + passive_force_length_slope(norm_l) / lo
                + self.damping / (dt * vs);
            let slope = tendon_slope - fibre_slope * cos - fibre * h2 / (l * l * l * cos);
            (residual, slope)
        };
        let mut l = start.clamp(min, max);
        let mut residual = f64::INFINITY;
        for _ in 0..iterations {
            let slope;
            (residual, slope) = residual_and_slope(l);
            if residual.abs() <= NEWTON_CONVERGED_RESIDUAL {
                return l;
            }
            if slope >= 0.0 || !slope.is_finite() {
                break;
            }
            l = (l - residual / slope).clamp(min, max);
            residual = f64::INFINITY;
        }
        if residual.is_infinite() {
            residual = residual_and_slope(l).0;
        }
        // Far from equilibrium (a kink of the curves, a bound): the bracketed search instead.
        if residual.abs() > NEWTON_FALLBACK_RESIDUAL {
            return self.equilibrium_length(a, l_mtu, Some(previous), |l| (l - previous) / dt);
        }
        l
    }

    fn equilibrium_length(
        &self,
        a: f64,
        l_mtu: f64,
        guess: Option<f64>,
        velocity_of: impl Fn(f64) -> f64,
    ) -> f64 {
        let residual = |l: f64| {
            let (f_m, _) = self.fibre_force(a, l, velocity_of(l));
            self.tendon_force_at(l_mtu, l) - f_m * self.cos_pennation(l)
        };
        let min = self.min_fibre_length();
        let max = (l_mtu * l_mtu + self.fibre_height * self.fibre_height)
            .sqrt()
            .max(min * 1.001);
        // A narrow bracket around the previous solution usually holds the root (fibres move
        // well under 1 % of l_opt per millisecond); otherwise fall back to the full range.
        let mut bracket = None;
        if let Some(g) = guess {
            let half = 0.01 * self.optimal_length;
            let (lo, hi) = ((g - half).max(min), (g + half).min(max));
            let (r_lo, r_hi) = (residual(lo), residual(hi));
            if r_lo > 0.0 && r_hi < 0.0 {
                bracket = Some((lo, hi, r_lo, r_hi));
            }
        }
        let (mut lo, mut hi, mut r_lo, mut r_hi) = match bracket {
            Some(b) => b,
            None => {
                let (r_lo, r_hi) = (residual(min), residual(max));
                if r_lo <= 0.0 {
                    return min;
                }
                if r_hi >= 0.0 {
                    return max;
                }
                (min, max, r_lo, r_hi)
            }
        };
        let mut side = 0i8;
        let tolerance = 1e-9 * self.optimal_length;
        let force_tolerance = 1e-9 * self.max_force;
        for _ in 0..100 {
            let l = (lo * r_hi - hi * r_lo) / (r_hi - r_lo);
            let r = residual(l);
            if r > 0.0 {
                lo = l;
                r_lo = r;
                if side == 1 {
                    r_hi *= 0.5;
                }
                side = 1;
            } else {
                hi = l;
                r_hi = r;
                if side == -1 {
                    r_lo *= 0.5;
                }
                side = -1;
            }
            if hi - lo < tolerance || r.abs() < force_tolerance {
                return l;
            }
        }
        0.5 * (lo + hi)
    }
}

/// The state a muscle carries between steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MuscleState {
    /// Activation a.
    pub activation: f64,
    /// Fibre length l_CE in m.
    pub fibre_length: f64,
    /// Fibre lengthening velocity of the last step in m/s (the Newton solver's start is the
    /// length extrapolated with it).
    pub fibre_velocity: f64,
}

impl MuscleState {
    /// Static equilibrium (v_CE = 0) at MTU length `l_mtu` and activation `a` (SCONE's initial state).
    pub fn equilibrium(p: &MuscleParams, a: f64, l_mtu: f64) -> Self {
        let fibre_length = if p.rigid_tendon {
            rigid_fibre_length(p, l_mtu)
        } else {
            p.equilibrium_length(a, l_mtu, None, |_| 0.0)
        };
        Self {
            activation: a,
            fibre_length,
            fibre_velocity: 0.0,
        }
    }

    /// Advances the muscle over one step of `dt` s: activation from excitation `u`, then the fibre
    /// length at the end of the step by backward Euler on the equilibrium F_T = F_M·cos α, with the
    /// MTU length extrapolated to the end of the step. Returns the outputs at the end of the step;
    /// `force` is what the muscle pulls with during the step.
    pub fn step(
        &mut self,
        p: &MuscleParams,
        md: &MuscleDynamics,
        u: f64,
        l_mtu: f64,
        v_mtu: f64,
        dt: f64,
    ) -> MuscleOutput {
        let u = u.clamp(md.min_excitation, 1.0);
        self.activation = activation_step(self.activation, u, dt, md);
        let a = self.activation;
        let l_end = l_mtu + v_mtu * dt;
        let (l_ce, v_ce) = if p.rigid_tendon {
            let l_ce = rigid_fibre_length(p, l_end);
            (l_ce, v_mtu * p.cos_pennation(l_ce))
        } else {
            let previous = self.fibre_length;
            let l_ce = match p.fibre_solver {
                FibreSolver::Bracketed => {
                    p.equilibrium_length(a, l_end, Some(previous), |l| (l - previous) / dt)
                }
                FibreSolver::Newton { iterations } => p.newton_length(
                    a,
                    l_end,
                    previous,
                    previous + self.fibre_velocity * dt,
                    dt,
                    iterations,
                ),
            };
            (l_ce, (l_ce - previous) / dt)
        };
        let (force, active) = p.mtu_force(a, l_end, l_ce, v_ce);
        self.fibre_length = l_ce;
        self.fibre_velocity = v_ce;
        MuscleOutput {
            excitation: u,
            activation: a,
            fibre_length: l_ce,
            fibre_velocity: v_ce,
            mtu_length: l_end,
            mtu_velocity: v_mtu,
            force,
            active_fibre_force: active,
            force_length: active_force_length(l_ce / p.optimal_length),
        }
    }
}

/// Fibre length (m) of a rigid-tendon muscle: the fibre spans what the tendon leaves, at constant
/// fibre height.
fn rigid_fibre_length(p: &MuscleParams, l_mtu: f64) -> f64 {
    let along = (l_mtu - p.slack_length).max(0.0);
    (along * along + p.fibre_height * p.fibre_height)
        .sqrt()
        .max(p.min_fibre_length())
}
