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
//! so (I − dt·G·W)·f = f*, solved here in the spatial velocities V_b of the contact bodies (six
//! unknowns a body instead of three a pair): with u_i = P(p_i)·V_b, the wrench on body c is
//! w_c = w⁰_c + K_c·V_c (K_c = Σ P_iᵀ·G_i·P_i), and (I − dt·Λ·K)·V = V* + dt·Λ·w⁰. G holds the normal damping −1.5·c·k·d^{3/2} (the Hunt–Crossley force
//! is linear in the normal velocity, so this part is exact; the depth is the step's start, as for
//! every position force of semi-implicit Euler) and the friction as a damper of its secant slope
//! F_n·μ(s)/s acting on the end-of-step slip. The system is solved, the secant
//! slopes and normal forces refreshed from the solution and solved again; a pair whose solved
//! normal force would pull is released and the system solved once more.
//!
//! W is formed per contact body: with M̃ = Lᵀ·D·L, Λ_ab = Ĵ_a·M̃⁻¹·Ĵ_bᵀ = Y_aᵀ·D⁻¹·Y_b from the
//! half-solves Y_b = L⁻ᵀ·Ĵ_bᵀ (each touching only the body's path to the root; Ĵ_b the body's
//! spatial Jacobian). All buffers are sized once.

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
    /// Half-solves Y_b = L⁻ᵀ·Ĵ_bᵀ, ndofs spatial rows per contact body.
    half_solves: Vec<Vector6<f64>>,
    /// Λ_ab blocks, `links.len()²`.
    lambda: Vec<Matrix6<f64>>,
    /// Free spatial velocity V* of each contact body, and the solved V.
    free_body_velocity: Vec<Vector6<f64>>,
    body_velocity: Vec<Vector6<f64>>,
    /// Free point velocities u* and, per pair, the linearisation (f*, G).
    free_velocity: Vec<Vector3<f64>>,
    linear_force: Vec<Vector3<f64>>,
    slope: Vec<Matrix3<f64>>,
    released: Vec<bool>,
    /// K_c = Σ P_iᵀ·G_i·P_i and w⁰_c = Σ P_iᵀ·(f*_i − G_i·u*_i) per contact body.
    body_stiffness: Vec<Matrix6<f64>>,
    body_base_wrench: Vec<Vector6<f64>>,
    /// The dense system A·x = b (6·bodies square, row-major).
    a: Vec<f64>,
    b: Vec<f64>,
    /// The contacts' generalised force, then M̃⁻¹ of it.
    generalised: Vec<f64>,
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
        let size = 6 * max_bodies;
        Self {
            pairs: Vec::with_capacity(max_pairs),
            forces: Vec::with_capacity(max_pairs),
            links: Vec::with_capacity(max_bodies),
            pair_body: Vec::with_capacity(max_pairs),
            half_solves: vec![Vector6::zeros(); max_bodies * ndofs],
            lambda: vec![Matrix6::zeros(); max_bodies * max_bodies],
            free_body_velocity: Vec::with_capacity(max_bodies),
            body_velocity: Vec::with_capacity(max_bodies),
            free_velocity: Vec::with_capacity(max_pairs),
            linear_force: Vec::with_capacity(max_pairs),
            slope: Vec::with_capacity(max_pairs),
            released: Vec::with_capacity(max_pairs),
            body_stiffness: vec![Matrix6::zeros(); max_bodies],
            body_base_wrench: vec![Vector6::zeros(); max_bodies],
            a: vec![0.0; size * size],
            b: vec![0.0; size],
            generalised: vec![0.0; ndofs],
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
        // Λ_ab = Ĵ_a·M̃⁻¹·Ĵ_bᵀ = Y_aᵀ·D⁻¹·Y_b from the half-solves Y_b = L⁻ᵀ·Ĵ_bᵀ.
        for (b, &link) in self.links.iter().enumerate() {
            tree.half_solve_jacobian(link, &mut self.half_solves[b * n..(b + 1) * n]);
        }
        for (a, &link_a) in self.links.iter().enumerate() {
            for (b, &link_b) in self.links.iter().enumerate().skip(a) {
                let block = tree.inverse_mass_block(
                    link_a,
                    &self.half_solves[a * n..(a + 1) * n],
                    link_b,
                    &self.half_solves[b * n..(b + 1) * n],
                );
                self.lambda[a * nb + b] = block;
                self.lambda[b * nb + a] = block.transpose();
            }
        }
        self.free_body_velocity.clear();
        for &link in &self.links {
            self.free_body_velocity
                .push(tree.link_velocity_of(link, velocity));
        }
        self.free_velocity.clear();
        for (i, pair) in self.pairs.iter().enumerate() {
            let v = &self.free_body_velocity[self.pair_body[i]];
            self.free_velocity.push(point_velocity(v, &pair.point));
        }
        self.released.clear();
        self.released.resize(m, false);
        // First pass: the friction's secant at the free slip and normal force; second: at the
        // solved ones.
        self.linearise(v_t, false);
        self.solve_system(dt);
        self.linearise(v_t, true);
        self.solve_system(dt);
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
            self.solve_system(dt);
        }
        // v⁺ = v* + dt·M̃⁻¹·Σ Jᵀ·f.
        let impulse = &mut self.generalised[..n];
        impulse.fill(0.0);
        for (pair, f) in self.pairs.iter().zip(&self.forces) {
            tree.add_wrench(pair.link, &point_wrench(&pair.point, f), impulse);
        }
        tree.solve(impulse);
        for (v, x) in velocity.iter_mut().zip(impulse.iter()) {
            *v += dt * x;
        }
    }

    /// Sets each pair's linearisation (f*, G) about its free velocity. The friction's secant slope
    /// F_n·μ(s)/s is taken, with `refine`, at the last solve's slip and normal force, else at the
    /// free velocity's.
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
            let u = self.free_velocity[i];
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
                let v = &self.body_velocity[self.pair_body[i]];
                (
                    point_velocity(v, &pair.point),
                    self.forces[i].dot(&n).max(0.0),
                )
            } else {
                (u, f_n)
            };
            let slip = (end - n * end.dot(&n)).norm();
            let damping = load * friction_secant(&pair.props, slip, v_t);
            let tangential = Matrix3::identity() - n * n.transpose();
            self.linear_force.push(n * f_n - tangential * u * damping);
            self.slope
                .push(n * n.transpose() * normal_slope - tangential * damping);
        }
    }

    /// Solves (I − dt·Λ·K)·V = V* + dt·Λ·w⁰ for the contact bodies' velocities by Gaussian
    /// elimination with partial pivoting, then the pair forces f = f* + G·(P·V − u*).
    fn solve_system(&mut self, dt: f64) {
        let nb = self.links.len();
        let size = 6 * nb;
        let (stiffness, base) = (&mut self.body_stiffness, &mut self.body_base_wrench);
        stiffness[..nb].fill(Matrix6::zeros());
        base[..nb].fill(Vector6::zeros());
        for (i, pair) in self.pairs.iter().enumerate() {
            let b = self.pair_body[i];
            let p = point_map(&pair.point);
            let g = &self.slope[i];
            stiffness[b] += p.transpose() * g * p;
            base[b] += p.transpose() * (self.linear_force[i] - g * self.free_velocity[i]);
        }
        let a = &mut self.a[..size * size];
        let rhs = &mut self.b[..size];
        for r in 0..nb {
            let mut right = self.free_body_velocity[r];
            for c in 0..nb {
                let lambda = &self.lambda[r * nb + c];
                right += lambda * base[c] * dt;
                let mut block = -(lambda * stiffness[c]) * dt;
                if r == c {
                    block += Matrix6::identity();
                }
                for i in 0..6 {
                    for j in 0..6 {
                        a[(6 * r + i) * size + 6 * c + j] = block[(i, j)];
                    }
                }
            }
            rhs[6 * r..6 * r + 6].copy_from_slice(right.as_slice());
        }
        gaussian_elimination(a, rhs, size);
        self.body_velocity.clear();
        for b in 0..nb {
            self.body_velocity
                .push(Vector6::from_column_slice(&rhs[6 * b..6 * b + 6]));
        }
        self.forces.clear();
        for (i, pair) in self.pairs.iter().enumerate() {
            let u = point_velocity(&self.body_velocity[self.pair_body[i]], &pair.point);
            self.forces
                .push(self.linear_force[i] + self.slope[i] * (u - self.free_velocity[i]));
        }
    }
}

/// Solves a·x = rhs in place (`a` row-major `size` × `size`; x into `rhs`) by Gaussian elimination
/// with partial pivoting.
fn gaussian_elimination(a: &mut [f64], rhs: &mut [f64], size: usize) {
    for col in 0..size {
        let pivot = (col..size)
            .max_by(|&x, &y| a[x * size + col].abs().total_cmp(&a[y * size + col].abs()))
            .unwrap_or(col);
        if pivot != col {
            let (upper, lower) = a.split_at_mut(pivot * size);
            upper[col * size..(col + 1) * size].swap_with_slice(&mut lower[..size]);
            rhs.swap(col, pivot);
        }
        let (upper, lower) = a.split_at_mut((col + 1) * size);
        let pivot_row = &upper[col * size + col..(col + 1) * size];
        let diagonal = pivot_row[0];
        let (rhs_upper, rhs_lower) = rhs.split_at_mut(col + 1);
        let pivot_rhs = rhs_upper[col];
        for (row, r) in lower.chunks_exact_mut(size).zip(rhs_lower.iter_mut()) {
            let row = &mut row[col..];
            let factor = row[0] / diagonal;
            if factor != 0.0 {
                for (x, p) in row.iter_mut().zip(pivot_row) {
                    *x -= factor * p;
                }
                *r -= factor * pivot_rhs;
            }
        }
    }
    for row in (0..size).rev() {
        let coefficients = &a[row * size..(row + 1) * size];
        let tail: f64 = coefficients[row + 1..]
            .iter()
            .zip(&rhs[row + 1..])
            .map(|(c, x)| c * x)
            .sum();
        rhs[row] = (rhs[row] - tail) / coefficients[row];
    }
}
