//! Linearly implicit Hollars friction (model option `integration.friction: Implicit`).
//!
//! Explicit friction uses the slip velocity at the start of the step; for a light, heavily loaded
//! foot its slope c = F_n·μ(v)/v near zero slip times dt over the point's effective mass passes 2
//! and the force flips sign every step (README, "Time step"). Here every loaded contact pair is a
//! damper of its secant slope c_i acting on the *end-of-step* tangential velocity, all pairs of
//! the multibody solved together through their effective inverse mass W = J M⁻¹ Jᵀ:
//!
//! (I + dt·C·P·W·P) f = −C·v_pred,  v_pred = v + Δv_other,
//!
//! with P the tangential projections and Δv_other the velocity change of the last step that the
//! last friction impulse does not explain (the other forces' share, used as the predictor), so
//! that under a steady shear the slip speed equals the explicit law's. Buffers are sized once.

use crate::contact::{PairProperties, friction_coefficient};
use rapier3d_f64::na::{DMatrix, DVector, Isometry3, Matrix3, Vector3};
use rapier3d_f64::prelude::Multibody;

/// One penetrating contact pair's data for a step.
#[derive(Debug, Clone, Copy)]
pub struct Pair {
    /// Model body index.
    pub body: usize,
    /// Contact group it reports to.
    pub group: usize,
    /// Contact point, world (m).
    pub point: Vector3<f64>,
    /// Unit normal (environment → body).
    pub normal: Vector3<f64>,
    /// Normal force (N).
    pub normal_force: f64,
    /// Tangential velocity of the point (m/s).
    pub velocity: Vector3<f64>,
    /// Friction coefficients of the pair.
    pub props: PairProperties,
}

/// The solver's state and buffers.
#[derive(Debug, Clone)]
pub struct ImplicitFriction {
    /// This step's penetrating pairs (filled by the caller; `None`: not in contact).
    pub pairs: Vec<Option<Pair>>,
    /// Friction force of each pair found by the last solve (N).
    pub forces: Vec<Vector3<f64>>,
    previous_velocity: Vec<Option<Vector3<f64>>>,
    /// This step's pairs in contact: index, data and tangential projection I − n nᵀ.
    active: Vec<(usize, Pair, Matrix3<f64>)>,
    jacobian: DMatrix<f64>,
    minv_jt: DMatrix<f64>,
    w: DMatrix<f64>,
    a: DMatrix<f64>,
    rhs: DVector<f64>,
    impulse: DVector<f64>,
    wf: DVector<f64>,
}

impl ImplicitFriction {
    /// Buffers for `n_pairs` pairs in a multibody of `ndofs` generalised velocities.
    pub fn new(n_pairs: usize, ndofs: usize) -> Self {
        let n = 3 * n_pairs;
        Self {
            pairs: vec![None; n_pairs],
            forces: vec![Vector3::zeros(); n_pairs],
            previous_velocity: vec![None; n_pairs],
            active: Vec::with_capacity(n_pairs),
            jacobian: DMatrix::zeros(n, ndofs),
            minv_jt: DMatrix::zeros(ndofs, n),
            w: DMatrix::zeros(n, n),
            a: DMatrix::zeros(n, n),
            rhs: DVector::zeros(n),
            impulse: DVector::zeros(n),
            wf: DVector::zeros(n),
        }
    }

    /// Solves this step's friction forces into `self.forces`. `links[b]` is the multibody link
    /// of model body `b`, `poses[b]` its pose (frame origin = centre of mass, world).
    pub fn solve(
        &mut self,
        multibody: &Multibody,
        links: &[usize],
        poses: &[Isometry3<f64>],
        dt: f64,
        transition_velocity: f64,
    ) {
        self.active.clear();
        self.active
            .extend(self.pairs.iter().enumerate().filter_map(|(i, p)| {
                p.map(|p| (i, p, Matrix3::identity() - p.normal * p.normal.transpose()))
            }));
        for (previous, pair) in self.previous_velocity.iter_mut().zip(&self.pairs) {
            if pair.is_none() {
                *previous = None;
            }
        }
        let m = 3 * self.active.len();
        if m == 0 {
            self.forces.fill(Vector3::zeros());
            return;
        }
        let ndofs = self.jacobian.ncols();
        // Point jacobians of the active pairs: v_point = (J_lin + J_ang × r) q̇.
        for (row, (_, p, _)) in self.active.iter().enumerate() {
            let j = multibody.body_jacobian(links[p.body]);
            let r = p.point - poses[p.body].translation.vector;
            for col in 0..ndofs {
                let lin = Vector3::new(j[(0, col)], j[(1, col)], j[(2, col)]);
                let ang = Vector3::new(j[(3, col)], j[(4, col)], j[(5, col)]);
                let v = lin + ang.cross(&r);
                for k in 0..3 {
                    self.jacobian[(3 * row + k, col)] = v[k];
                    self.minv_jt[(col, 3 * row + k)] = v[k];
                }
            }
        }
        let mut minv_jt = self.minv_jt.columns_mut(0, m);
        multibody.inv_augmented_mass().solve_mut(&mut minv_jt);
        let jac = self.jacobian.rows(0, m);
        let mut w = self.w.view_mut((0, 0), (m, m));
        w.gemm(1.0, &jac, &self.minv_jt.columns(0, m), 0.0);
        // Velocity changes the last friction impulses explain, per active pair.
        for (row, &(i, _, _)) in self.active.iter().enumerate() {
            for k in 0..3 {
                self.impulse[3 * row + k] = dt * self.forces[i][k];
            }
        }
        let mut wf = self.wf.rows_mut(0, m);
        wf.gemv(
            1.0,
            &self.w.view((0, 0), (m, m)),
            &self.impulse.rows(0, m),
            0.0,
        );
        let mut a = self.a.view_mut((0, 0), (m, m));
        a.fill(0.0);
        for (row, &(i, p, proj_i)) in self.active.iter().enumerate() {
            let other = self.previous_velocity[i].map_or(Vector3::zeros(), |prev| {
                let explained =
                    Vector3::new(self.wf[3 * row], self.wf[3 * row + 1], self.wf[3 * row + 2]);
                proj_i * ((p.velocity - prev) - explained)
            });
            self.previous_velocity[i] = Some(p.velocity);
            let predicted = proj_i * (p.velocity + other);
            // Secant slope of the Hollars law at the predicted slip (its limit at zero slip).
            let slip = predicted.norm().max(1e-9);
            let c =
                p.normal_force * friction_coefficient(&p.props, slip, transition_velocity) / slip;
            for (col_pair, &(_, _, proj_j)) in self.active.iter().enumerate() {
                let block = self
                    .w
                    .fixed_view::<3, 3>(3 * row, 3 * col_pair)
                    .into_owned();
                let coupled = proj_i * block * proj_j * (dt * c);
                for r in 0..3 {
                    for col in 0..3 {
                        a[(3 * row + r, 3 * col_pair + col)] += coupled[(r, col)];
                    }
                }
            }
            for k in 0..3 {
                a[(3 * row + k, 3 * row + k)] += 1.0;
                self.rhs[3 * row + k] = -c * predicted[k];
            }
        }
        solve_in_place(&mut self.a, &mut self.rhs, m);
        self.forces.fill(Vector3::zeros());
        for (row, &(i, _, _)) in self.active.iter().enumerate() {
            self.forces[i] = Vector3::new(
                self.rhs[3 * row],
                self.rhs[3 * row + 1],
                self.rhs[3 * row + 2],
            );
        }
    }
}

/// Gaussian elimination with partial pivoting on the leading `n`×`n` block: overwrites the first
/// `n` entries of `b` with the solution of `a x = b` (`a` is destroyed). Allocation-free.
fn solve_in_place(a: &mut DMatrix<f64>, b: &mut DVector<f64>, n: usize) {
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&x, &y| a[(x, col)].abs().total_cmp(&a[(y, col)].abs()))
            .unwrap_or(col);
        if pivot != col {
            a.swap_rows(pivot, col);
            b.swap_rows(pivot, col);
        }
        let d = a[(col, col)];
        if d.abs() < 1e-300 {
            continue;
        }
        for row in col + 1..n {
            let factor = a[(row, col)] / d;
            if factor == 0.0 {
                continue;
            }
            for k in col..n {
                a[(row, k)] -= factor * a[(col, k)];
            }
            b[row] -= factor * b[col];
        }
    }
    for col in (0..n).rev() {
        let d = a[(col, col)];
        let mut v = b[col];
        for k in col + 1..n {
            v -= a[(col, k)] * b[k];
        }
        b[col] = if d.abs() < 1e-300 { 0.0 } else { v / d };
    }
}
