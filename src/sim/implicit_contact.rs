//! Linearly implicit contact (`integration.friction: Implicit`, with `dynamics: Crba`): the
//! Hunt–Crossley normal force and the Hollars friction of every penetrating pair are solved in the
//! same step as the skeleton's velocities, in the manner of Drake's TAMSI solver.
//!
//! With v the step's start velocity, u⁰ = J·v the pairs' point velocities there and u = J·v⁺ at
//! the step's end, each pair's force is linearised, f = f⁰ + G·(u − u⁰), and the step
//! M̃·(v⁺ − v) = dt·(τ + Jᵀ·f) becomes
//!
//! (M̃ − dt·Jᵀ·G·J)·(v⁺ − v) = dt·(τ + Jᵀ·f⁰),
//!
//! τ being every other generalised force of the step (joints, muscles, gravity, bias). The normal
//! part of G is the Hunt–Crossley damping −1.5·c·k·d^{3/2}: that force is linear in the normal
//! velocity, so this part is exact (the depth is the step's start, as for every position force of
//! semi-implicit Euler). The friction is first a damper of its secant slope F_n·μ(s)/s at the start
//! slip and normal force; where any pair's solved friction is off the Hollars law by more than
//! [`FRICTION_TOLERANCE`] of its normal force, a second pass takes one Newton step of the law about
//! the first pass's slip and normal force (a falling μ′ is taken as 0). G is symmetric and
//! negative semi-definite, so the stiffened matrix stays symmetric positive definite. A pair
//! whose solved normal force would pull is released and the system solved once more.
//!
//! Jᵀ·G·J is gathered per contact body: with u_i = P(p_i)·V_b, it is Σ_b Ĵ_bᵀ·K_b·Ĵ_b with
//! K_b = Σ P_iᵀ·G_i·P_i (6 × 6) and Ĵ_b the body's spatial Jacobian. Every DoF on one body's path
//! to the root is an ancestor of every other, so the term keeps the tree's sparsity and the
//! stiffened matrix is factorised as M̃ is, in O(tree) work
//! ([`TreeDynamics::factorise_with_body_terms`]). All buffers are sized once.

use super::dynamics::{TreeDynamics, point_velocity, point_wrench};
use crate::contact::{PairProperties, friction_coefficient};
use rapier3d_f64::na::{Matrix3, Matrix6, Vector3, Vector6};

/// One penetrating contact pair of a step.
#[derive(Debug, Clone, Copy)]
pub struct Pair {
    /// Multibody link the contact body is.
    pub link: usize,
    /// Contact point (m, world).
    pub point: Vector3<f64>,
    /// Unit normal, environment → body.
    pub normal: Vector3<f64>,
    /// Penetration depth (m).
    pub depth: f64,
    /// Sphere radius (m).
    pub radius: f64,
    /// Combined material properties.
    pub props: PairProperties,
}

/// The solver's buffers.
#[derive(Debug, Clone)]
pub struct ImplicitContact {
    /// This step's pairs (filled by the caller).
    pub pairs: Vec<Pair>,
    /// Solved force of each pair in `pairs` (N, world).
    pub forces: Vec<Vector3<f64>>,
    /// Distinct contact links of this step and, per pair, its index among them.
    links: Vec<usize>,
    pair_body: Vec<usize>,
    /// Start spatial velocity V⁰ of each contact body, and the solved V.
    start_body_velocity: Vec<Vector6<f64>>,
    body_velocity: Vec<Vector6<f64>>,
    /// Each pair's point velocity at the last solve (m/s, world), read by the refined
    /// linearisation and the convergence test.
    solved_velocity: Vec<Vector3<f64>>,
    /// Start point velocities u⁰ and, per pair, the linearisation (f⁰, G).
    start_velocity: Vec<Vector3<f64>>,
    linear_force: Vec<Vector3<f64>>,
    slope: Vec<Matrix3<f64>>,
    released: Vec<bool>,
    /// −dt·K_b per contact body: the term the stiffened matrix adds in the body's velocity.
    body_terms: Vec<(usize, Matrix6<f64>)>,
    /// The start generalised velocity v, the other generalised forces τ, and τ + Jᵀ·f⁰ solved
    /// through the stiffened matrix.
    start_generalised: Vec<f64>,
    force: Vec<f64>,
    impulse: Vec<f64>,
}

/// Largest friction error, as a fraction of the pair's normal force, that ends the contact solve
/// after its secant pass.
const FRICTION_TOLERANCE: f64 = 1e-3;

/// μ(s)/s of the Hollars law (1/(m/s)), finite at s = 0: the friction's secant damping per
/// newton of normal force.
fn friction_secant(props: &PairProperties, slip: f64, v_t: f64) -> f64 {
    if slip > 1e-9 * v_t {
        friction_coefficient(props, slip, v_t) / slip
    } else {
        (props.dynamic_friction + 2.0 * (props.static_friction - props.dynamic_friction)) / v_t
            + props.viscous_friction
    }
}

/// dμ/ds of the Hollars law (1/(m/s)) at slip speed `slip` > 0.
fn friction_slope(p: &PairProperties, slip: f64, v_t: f64) -> f64 {
    let x = slip / v_t;
    let delta = p.static_friction - p.dynamic_friction;
    let bell = 1.0 + x * x;
    let falling = -4.0 * delta * x / (bell * bell) / v_t;
    p.viscous_friction
        + if x < 1.0 {
            (p.dynamic_friction + 2.0 * delta / bell) / v_t + x * falling
        } else {
            falling
        }
}

/// `P(p)` as a 3 × 6 matrix: the velocity of point `p` for a spatial velocity `[ω; v_O]`.
fn point_map(p: &Vector3<f64>) -> rapier3d_f64::na::Matrix3x6<f64> {
    let mut m = rapier3d_f64::na::Matrix3x6::zeros();
    // u = v_O + ω × p = v_O − [p]×·ω.
    m[(0, 1)] = p.z;
    m[(0, 2)] = -p.y;
    m[(1, 0)] = -p.z;
    m[(1, 2)] = p.x;
    m[(2, 0)] = p.y;
    m[(2, 1)] = -p.x;
    m[(0, 3)] = 1.0;
    m[(1, 4)] = 1.0;
    m[(2, 5)] = 1.0;
    m
}

impl ImplicitContact {
    /// Buffers for up to `max_pairs` pairs on up to `max_bodies` bodies of an `ndofs` tree.
    pub fn new(max_pairs: usize, max_bodies: usize, ndofs: usize) -> Self {
        Self {
            pairs: Vec::with_capacity(max_pairs),
            forces: Vec::with_capacity(max_pairs),
            links: Vec::with_capacity(max_bodies),
            pair_body: Vec::with_capacity(max_pairs),
            start_body_velocity: Vec::with_capacity(max_bodies),
            body_velocity: Vec::with_capacity(max_bodies),
            solved_velocity: Vec::with_capacity(max_pairs),
            start_velocity: Vec::with_capacity(max_pairs),
            linear_force: Vec::with_capacity(max_pairs),
            slope: Vec::with_capacity(max_pairs),
            released: Vec::with_capacity(max_pairs),
            body_terms: Vec::with_capacity(max_bodies),
            start_generalised: vec![0.0; ndofs],
            impulse: vec![0.0; ndofs],
            force: vec![0.0; ndofs],
        }
    }

    /// Solves the step with this step's pairs: `velocity` goes from the start velocity v to v⁺
    /// under the generalised force `force` (τ, N or Nm per DoF: everything but the contacts) and
    /// the pair forces, which are left in `self.forces`. The tree's M̃ must be formed
    /// ([`TreeDynamics::form_mass_matrix`]); its factor is left of the stiffened matrix.
    pub fn solve(
        &mut self,
        tree: &mut TreeDynamics,
        dt: f64,
        v_t: f64,
        force: &[f64],
        velocity: &mut [f64],
    ) {
        let m = self.pairs.len();
        self.forces.clear();
        self.force.copy_from_slice(force);
        self.links.clear();
        self.pair_body.clear();
        for pair in &self.pairs {
            let b = match self.links.iter().position(|&l| l == pair.link) {
                Some(b) => b,
                None => {
                    self.links.push(pair.link);
                    self.links.len() - 1
                }
            };
            self.pair_body.push(b);
        }
        self.start_body_velocity.clear();
        for &link in &self.links {
            self.start_body_velocity
                .push(tree.link_velocity_of(link, velocity));
        }
        self.start_velocity.clear();
        for (i, pair) in self.pairs.iter().enumerate() {
            let v = &self.start_body_velocity[self.pair_body[i]];
            self.start_velocity.push(point_velocity(v, &pair.point));
        }
        self.start_generalised.copy_from_slice(velocity);
        self.released.clear();
        self.released.resize(m, false);
        // First pass: the friction's secant at the start slip and normal force; second: Newton
        // about the solved ones.
        self.linearise(v_t, false);
        self.solve_system(tree, dt, velocity);
        if !self.friction_converged(v_t) {
            self.linearise(v_t, true);
            self.solve_system(tree, dt, velocity);
        }
        // Release every pair that would pull, and solve again, until none does (each round
        // releases at least one pair, so at most m rounds).
        loop {
            let mut release = false;
            for i in 0..m {
                if !self.released[i] && self.forces[i].dot(&self.pairs[i].normal) < 0.0 {
                    self.released[i] = true;
                    release = true;
                }
            }
            if !release {
                break;
            }
            self.linearise(v_t, true);
            self.solve_system(tree, dt, velocity);
        }
    }

    /// Whether every pair's solved friction is the Hollars law's at its solved slip and normal
    /// force to within [`FRICTION_TOLERANCE`] of that force, so that a Newton pass would not
    /// change the step.
    fn friction_converged(&self, v_t: f64) -> bool {
        self.pairs.iter().enumerate().all(|(i, pair)| {
            if self.released[i] {
                return true;
            }
            let n = pair.normal;
            let load = self.forces[i].dot(&n).max(0.0);
            let u = self.solved_velocity[i];
            let slip_velocity = u - n * u.dot(&n);
            let law =
                -slip_velocity * (load * friction_secant(&pair.props, slip_velocity.norm(), v_t));
            let solved = self.forces[i] - n * self.forces[i].dot(&n);
            (solved - law).norm() <= FRICTION_TOLERANCE * load
        })
    }

    /// Sets each pair's linearisation (f⁰, G) about its start velocity u⁰. The friction is, without
    /// `refine`, the secant damper F_n·μ(s)/s at the start slip and normal force; with `refine`,
    /// the Hollars law's tangent at the last solve's slip and normal force.
    fn linearise(&mut self, v_t: f64, refine: bool) {
        self.linear_force.clear();
        self.slope.clear();
        for i in 0..self.pairs.len() {
            let pair = &self.pairs[i];
            let n = pair.normal;
            if self.released[i] {
                self.linear_force.push(Vector3::zeros());
                self.slope.push(Matrix3::zeros());
                continue;
            }
            let u = self.start_velocity[i];
            let un = u.dot(&n);
            let k = 4.0 / 3.0 * pair.radius.sqrt() * pair.props.stiffness;
            let d = pair.depth;
            let elastic = k * d * d.sqrt();
            let c = pair.props.dissipation;
            let factor = 1.0 - 1.5 * c * un;
            // Linear in u_n: exact at the end-of-step velocity; the depth stays the step's start
            // (semi-implicit Euler, as every other position force).
            let (f_n, normal_slope) = if factor > 0.0 {
                (elastic * factor, -1.5 * c * elastic)
            } else {
                (0.0, 0.0)
            };
            let (end, load) = if refine {
                (self.solved_velocity[i], self.forces[i].dot(&n).max(0.0))
            } else {
                (u, f_n)
            };
            let tangential = Matrix3::identity() - n * n.transpose();
            let slip_velocity = tangential * end;
            let slip = slip_velocity.norm();
            let secant = load * friction_secant(&pair.props, slip, v_t);
            if refine && slip > 1e-9 * v_t {
                // Newton on the Hollars law about the solved slip: f_t = −F_n·μ(s)·ŝ, whose
                // slope is −F_n·(μ'(s)·ŝŝᵀ + μ(s)/s·(T − ŝŝᵀ)); a falling μ' is taken as 0 so
                // that the stiffened matrix stays positive definite.
                let direction = slip_velocity / slip;
                let along = direction * direction.transpose();
                let rising = load * friction_slope(&pair.props, slip, v_t).max(0.0);
                let friction_slope_matrix = -(along * rising + (tangential - along) * secant);
                let at_end = -slip_velocity * secant;
                self.linear_force
                    .push(n * f_n + at_end + friction_slope_matrix * (u - end));
                self.slope
                    .push(n * n.transpose() * normal_slope + friction_slope_matrix);
            } else {
                self.linear_force.push(n * f_n - tangential * u * secant);
                self.slope
                    .push(n * n.transpose() * normal_slope - tangential * secant);
            }
        }
    }

    /// Solves (M̃ − dt·Jᵀ·G·J)·(v⁺ − v) = dt·(τ + Jᵀ·f⁰) into `velocity`, then the pair forces
    /// f = f⁰ + G·(P·V − u⁰) at the solved body velocities V.
    fn solve_system(&mut self, tree: &mut TreeDynamics, dt: f64, velocity: &mut [f64]) {
        self.body_terms.clear();
        for &link in &self.links {
            self.body_terms.push((link, Matrix6::zeros()));
        }
        let impulse = &mut self.impulse;
        impulse.copy_from_slice(&self.force);
        for (i, pair) in self.pairs.iter().enumerate() {
            let p = point_map(&pair.point);
            self.body_terms[self.pair_body[i]].1 -= p.transpose() * (self.slope[i] * dt) * p;
            tree.add_wrench(
                pair.link,
                &point_wrench(&pair.point, &self.linear_force[i]),
                impulse,
            );
        }
        tree.factorise_with_body_terms(&self.body_terms);
        tree.solve(impulse);
        for ((v, start), x) in velocity
            .iter_mut()
            .zip(&self.start_generalised)
            .zip(impulse.iter())
        {
            *v = start + dt * x;
        }
        self.body_velocity.clear();
        for &link in &self.links {
            self.body_velocity
                .push(tree.link_velocity_of(link, velocity));
        }
        self.forces.clear();
        self.solved_velocity.clear();
        for (i, pair) in self.pairs.iter().enumerate() {
            let u = point_velocity(&self.body_velocity[self.pair_body[i]], &pair.point);
            self.forces
                .push(self.linear_force[i] + self.slope[i] * (u - self.start_velocity[i]));
            self.solved_velocity.push(u);
        }
    }
}
