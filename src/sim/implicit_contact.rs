//! Linearly implicit contact (`integration.friction: Implicit`, with `dynamics: Crba`): the
//! Hunt–Crossley normal force and the Hollars friction of every penetrating pair are solved in the
//! same step as the skeleton's velocities, in the manner of Drake's TAMSI solver.
//!
//! With u = J·v⁺ the pairs' end-of-step point velocities and u* = J·v* their velocities under
//! every other force of the step (the step's own free velocity, not the last step's), each pair's
//! force is linearised about u*:
//!
//! f = f* + G·(u − u*),  u = u* + dt·W·f,  W = J·M̃⁻¹·Jᵀ,
//!
//! so (I − dt·G·W)·f = f*. G holds the normal damping and the stiffness made implicit through the
//! end-of-step depth (−1.5·c·k·d^{3/2} − dt·1.5·k·√d·(1 + 1.5·c·ḋ)) and the friction as a damper of
//! its secant slope F_n·μ(s)/s acting on the end-of-step slip. The system is solved, the secant
//! slopes and normal forces refreshed from the solution and solved again; a pair whose solved
//! normal force would pull is released and the system solved once more.
//!
//! W is formed per contact body: Φ_b = M̃⁻¹·Ĵ_bᵀ (six sparse solves, Ĵ_b the body's spatial
//! Jacobian), Λ_ab = Ĵ_a·Φ_b, and W_ij = P(p_i)·Λ·P(p_j)ᵀ for points p_i, p_j. All buffers are sized
//! once.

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
    /// Φ_b columns: `links.len() × 6` vectors of ndofs.
    phi: Vec<f64>,
    /// Λ_ab blocks, `links.len()²`.
    lambda: Vec<Matrix6<f64>>,
    /// Free point velocities u* and, per pair, the linearisation (f*, G).
    free_velocity: Vec<Vector3<f64>>,
    linear_force: Vec<Vector3<f64>>,
    slope: Vec<Matrix3<f64>>,
    released: Vec<bool>,
    /// The dense system A·f = b (3m × 3m, row-major) and its solution.
    a: Vec<f64>,
    b: Vec<f64>,
    w: Vec<Matrix3<f64>>,
    /// End-of-step point velocities the friction's secant is taken at.
    end_velocity: Vec<Vector3<f64>>,
}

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

impl ImplicitContact {
    /// Buffers for up to `max_pairs` pairs on up to `max_bodies` bodies of an `ndofs` tree.
    pub fn new(max_pairs: usize, max_bodies: usize, ndofs: usize) -> Self {
        let m = 3 * max_pairs;
        Self {
            pairs: Vec::with_capacity(max_pairs),
            forces: Vec::with_capacity(max_pairs),
            links: Vec::with_capacity(max_bodies),
            pair_body: Vec::with_capacity(max_pairs),
            phi: vec![0.0; max_bodies * 6 * ndofs],
            lambda: vec![Matrix6::zeros(); max_bodies * max_bodies],
            free_velocity: Vec::with_capacity(max_pairs),
            linear_force: Vec::with_capacity(max_pairs),
            slope: Vec::with_capacity(max_pairs),
            released: Vec::with_capacity(max_pairs),
            a: vec![0.0; m * m],
            b: vec![0.0; m],
            w: Vec::with_capacity(max_pairs * max_pairs),
            end_velocity: Vec::with_capacity(max_pairs),
        }
    }

    /// Solves this step's pair forces into `self.forces` and adds dt·M̃⁻¹·Jᵀ·f to `velocity`,
    /// the free generalised velocity v* (the tree's factor must be of this step's M̃).
    pub fn solve(&mut self, tree: &TreeDynamics, dt: f64, v_t: f64, velocity: &mut [f64]) {
        let n = tree.ndofs();
        let m = self.pairs.len();
        self.forces.clear();
        if m == 0 {
            return;
        }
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
        let nb = self.links.len();
        // Φ_b = M̃⁻¹ Ĵ_bᵀ, column e the response to a unit wrench along spatial axis e.
        for (b, &link) in self.links.iter().enumerate() {
            for e in 0..6 {
                let column = &mut self.phi[(b * 6 + e) * n..(b * 6 + e + 1) * n];
                column.fill(0.0);
                let mut unit = Vector6::zeros();
                unit[e] = 1.0;
                tree.add_wrench(link, &unit, column);
                tree.solve(column);
            }
        }
        for (a, &link) in self.links.iter().enumerate() {
            for b in 0..nb {
                let mut block = Matrix6::zeros();
                for e in 0..6 {
                    let column = &self.phi[(b * 6 + e) * n..(b * 6 + e + 1) * n];
                    block.set_column(e, &tree.link_velocity_of(link, column));
                }
                self.lambda[a * nb + b] = block;
            }
        }
        // W_ij = P(p_i)·Λ·P(p_j)ᵀ, column c the point velocity for a unit force along axis c.
        self.w.clear();
        for i in 0..m {
            for j in 0..m {
                let block = &self.lambda[self.pair_body[i] * nb + self.pair_body[j]];
                let (pi, pj) = (self.pairs[i].point, self.pairs[j].point);
                let mut wij = Matrix3::zeros();
                for c in 0..3 {
                    let mut unit = Vector3::zeros();
                    unit[c] = 1.0;
                    let response = block * point_wrench(&pj, &unit);
                    wij.set_column(c, &point_velocity(&response, &pi));
                }
                self.w.push(wij);
            }
        }
        self.free_velocity.clear();
        for (i, pair) in self.pairs.iter().enumerate() {
            let v = tree.link_velocity_of(self.links[self.pair_body[i]], velocity);
            self.free_velocity.push(point_velocity(&v, &pair.point));
        }
        self.released.clear();
        self.released.resize(m, false);
        // First pass: the friction's secant at the free slip and normal force.
        self.end_velocity.clear();
        self.end_velocity.extend_from_slice(&self.free_velocity);
        self.linearise(dt, v_t, false);
        self.solve_system(dt);
        // Second pass: the secant at the solved slip and normal force.
        self.update_end_velocity(dt);
        self.linearise(dt, v_t, true);
        self.solve_system(dt);
        let mut release = false;
        for i in 0..m {
            if !self.released[i] && self.forces[i].dot(&self.pairs[i].normal) < 0.0 {
                self.released[i] = true;
                release = true;
            }
        }
        if release {
            self.linearise(dt, v_t, true);
            self.solve_system(dt);
        }
        // v⁺ = v* + dt Σ_b Φ_b w_b.
        for b in 0..nb {
            let mut wrench = Vector6::zeros();
            for i in (0..m).filter(|&i| self.pair_body[i] == b) {
                wrench += point_wrench(&self.pairs[i].point, &self.forces[i]);
            }
            for e in 0..6 {
                let column = &self.phi[(b * 6 + e) * n..(b * 6 + e + 1) * n];
                for (v, c) in velocity.iter_mut().zip(column) {
                    *v += dt * wrench[e] * c;
                }
            }
        }
    }

    /// End-of-step point velocities of the last solve: u = u* + dt·W·f.
    fn update_end_velocity(&mut self, dt: f64) {
        let m = self.pairs.len();
        for i in 0..m {
            let mut u = self.free_velocity[i];
            for j in 0..m {
                u += self.w[i * m + j] * self.forces[j] * dt;
            }
            self.end_velocity[i] = u;
        }
    }

    /// Sets each pair's linearisation (f*, G) about its free velocity. The friction's secant slope
    /// F_n·μ(s)/s is taken at `end_velocity`'s slip and, with `refine`, at the last solve's normal
    /// force (else at the free velocity's).
    fn linearise(&mut self, dt: f64, v_t: f64, refine: bool) {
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
            let u = self.free_velocity[i];
            let un = u.dot(&n);
            let k = 4.0 / 3.0 * pair.radius.sqrt() * pair.props.stiffness;
            let d = pair.depth;
            let elastic = k * d * d.sqrt();
            let c = pair.props.dissipation;
            let factor = 1.0 - 1.5 * c * un;
            let (f_n, normal_slope) = if factor > 0.0 {
                // F(δ − dt·u_n, u_n) to first order about u*.
                let stiffness = 1.5 * k * d.sqrt() * factor;
                let f = elastic * factor - dt * stiffness * un;
                if f > 0.0 {
                    (f, -1.5 * c * elastic - dt * stiffness)
                } else {
                    (0.0, 0.0)
                }
            } else {
                (0.0, 0.0)
            };
            let end = self.end_velocity[i];
            let slip = (end - n * end.dot(&n)).norm();
            let load = if refine {
                self.forces[i].dot(&n).max(0.0)
            } else {
                f_n
            };
            let damping = load * friction_secant(&pair.props, slip, v_t);
            let tangential = Matrix3::identity() - n * n.transpose();
            self.linear_force
                .push(n * f_n - tangential * u * damping);
            self.slope
                .push(n * n.transpose() * normal_slope - tangential * damping);
        }
    }

    /// Solves (I − dt·G·W)·f = f* into `self.forces` by Gaussian elimination with partial
    /// pivoting.
    fn solve_system(&mut self, dt: f64) {
        let m = self.pairs.len();
        let size = 3 * m;
        let a = &mut self.a[..size * size];
        let b = &mut self.b[..size];
        for i in 0..m {
            for j in 0..m {
                let mut block = -(self.slope[i] * self.w[i * m + j]) * dt;
                if i == j {
                    block += Matrix3::identity();
                }
                for r in 0..3 {
                    for c in 0..3 {
                        a[(3 * i + r) * size + 3 * j + c] = block[(r, c)];
                    }
                }
            }
            b[3 * i..3 * i + 3].copy_from_slice(self.linear_force[i].as_slice());
        }
        for col in 0..size {
            let pivot = (col..size)
                .max_by(|&x, &y| a[x * size + col].abs().total_cmp(&a[y * size + col].abs()))
                .unwrap_or(col);
            if pivot != col {
                for c in 0..size {
                    a.swap(col * size + c, pivot * size + c);
                }
                b.swap(col, pivot);
            }
            let diagonal = a[col * size + col];
            for row in col + 1..size {
                let factor = a[row * size + col] / diagonal;
                if factor != 0.0 {
                    for c in col..size {
                        a[row * size + c] -= factor * a[col * size + c];
                    }
                    b[row] -= factor * b[col];
                }
            }
        }
        for row in (0..size).rev() {
            let mut sum = b[row];
            for c in row + 1..size {
                sum -= a[row * size + c] * b[c];
            }
            b[row] = sum / a[row * size + row];
        }
        self.forces.clear();
        for i in 0..m {
            self.forces
                .push(Vector3::new(b[3 * i], b[3 * i + 1], b[3 * i + 2]));
        }
    }
}
