//! Our own per-step skeleton dynamics on rapier's multibody data (`integration.dynamics: Crba`).
//!
//! Rapier keeps the skeleton: link poses, joint coordinates and the motion subspace of every joint
//! come from its public multibody API (`forward_kinematics`, `body_jacobian`, `apply_displacements`).
//! The dynamics are computed here, in world-frame spatial algebra (Featherstone, *Rigid Body
//! Dynamics Algorithms*, ch. 2, 5 and 6):
//!
//! - the Composite-Rigid-Body mass matrix M, plus the implicit joint damping and spring diagonal
//!   dt·D + dt²·K (M̃);
//! - its tree-sparse LᵀDL factorisation (fill-in only along each DoF's ancestor chain);
//! - Recursive Newton–Euler bias forces (gravity, Coriolis, centrifugal, minus external wrenches);
//! - sparse products with a body's spatial Jacobian, for contact effective masses J·M̃⁻¹·Jᵀ.
//!
//! A spatial motion vector is `[ω; v_O]` (angular velocity; velocity of the body point at the world
//! origin), a spatial force `[n_O; f]` (moment about the world origin; force). Every buffer is sized
//! when the tree is built: nothing here allocates per step.

use rapier3d_f64::na::{Matrix3, Matrix6, Quaternion, UnitQuaternion, Vector3, Vector6};
use rapier3d_f64::prelude::Multibody;

/// Marks "no parent" in the DoF and link parent tables.
const NONE: usize = usize::MAX;

/// `[a]×`, the cross-product matrix of `a`.
fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

fn angular(v: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(v[0], v[1], v[2])
}

fn linear(v: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(v[3], v[4], v[5])
}

fn spatial(a: Vector3<f64>, l: Vector3<f64>) -> Vector6<f64> {
    Vector6::new(a.x, a.y, a.z, l.x, l.y, l.z)
}

/// Motion cross product `v ×ₘ m`: the rate of change of motion vector `m` carried by velocity `v`.
fn cross_motion(v: &Vector6<f64>, m: &Vector6<f64>) -> Vector6<f64> {
    let (w, vo) = (angular(v), linear(v));
    let (ma, ml) = (angular(m), linear(m));
    spatial(w.cross(&ma), w.cross(&ml) + vo.cross(&ma))
}

/// Force cross product `v ×* f`.
fn cross_force(v: &Vector6<f64>, f: &Vector6<f64>) -> Vector6<f64> {
    let (w, vo) = (angular(v), linear(v));
    let (fa, fl) = (angular(f), linear(f));
    spatial(w.cross(&fa) + vo.cross(&fl), w.cross(&fl))
}

/// Spatial inertia about the world origin of a body of mass `m` (kg) with its centre of mass at
/// `c` (m) and rotational inertia `ic` about the centre of mass (kg·m², world axes).
fn spatial_inertia(m: f64, c: &Vector3<f64>, ic: &Matrix3<f64>) -> Matrix6<f64> {
    let cx = skew(c);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(ic + m * cx * cx.transpose()));
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(m * cx));
    out.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(m * cx.transpose()));
    out.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(Matrix3::identity() * m));
    out
}

/// The generalised-velocity row map of a point: `u = P(p)·V` is the velocity of the body point at
/// `p` (m, world) for spatial velocity `V`; `P(p)ᵀ·f = [p × f; f]` is the wrench of force `f` there.
pub fn point_velocity(v: &Vector6<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    linear(v) + angular(v).cross(p)
}

/// The wrench (spatial force about the origin) of force `f` (N) acting at point `p` (m).
pub fn point_wrench(p: &Vector3<f64>, f: &Vector3<f64>) -> Vector6<f64> {
    spatial(p.cross(f), *f)
}

/// The wrench of force `f` (N) at a body's centre of mass `c` plus a pure torque `t` (Nm).
pub fn body_wrench(c: &Vector3<f64>, f: &Vector3<f64>, t: &Vector3<f64>) -> Vector6<f64> {
    spatial(c.cross(f) + t, *f)
}

/// The multibody's implicit joint terms at time step `dt` (s) and generalised velocity `velocity`
/// (rapier's order): `extra_diagonal` gets dt·D + dt²·K (+ armature) for M̃, and `force` the
/// generalised force −D·v − K·(q − q₀) − dt·K·v of the joint dampings and springs (rapier's
/// implicit-spring convention: backward Euler at q⁺ = q + dt·v⁺).
pub fn implicit_joint_terms(
    multibody: &Multibody,
    dt: f64,
    velocity: &[f64],
    extra_diagonal: &mut [f64],
    force: &mut [f64],
) {
    let damping = multibody.damping();
    let armature = multibody.armature();
    for link in multibody.links() {
        let joint = link.joint();
        let locked = joint.data.locked_axes.bits();
        let mut k = link.assembly_id();
        for (axis, &coordinate) in joint.coords().iter().enumerate() {
            if (locked >> axis) & 1 != 0 {
                continue;
            }
            let (stiffness, rest) = joint.spring(axis);
            let v = velocity[k];
            extra_diagonal[k] = dt * damping[k] + dt * dt * stiffness + armature[k];
            force[k] = -damping[k] * v - stiffness * (coordinate - rest) - dt * stiffness * v;
            k += 1;
        }
    }
}

/// The multibody as a kinematic tree with the buffers of one step's dynamics.
#[derive(Debug, Clone)]
pub struct TreeDynamics {
    ndofs: usize,
    /// Parent link of each link ([`NONE`] for the root).
    link_parent: Vec<usize>,
    /// First generalised velocity of each link's joint, and how many it has.
    first_dof: Vec<usize>,
    dof_count: Vec<usize>,
    /// DoF parent λ(k): the previous DoF on the path to the root ([`NONE`] at the root).
    dof_parent: Vec<usize>,
    /// Mass (kg) and principal inertia (kg·m², body axes) of each link; zero for a fixed anchor.
    link_mass: Vec<f64>,
    link_principal_inertia: Vec<Vector3<f64>>,
    /// Motion subspace column of each DoF (world frame, about the origin).
    columns: Vec<Vector6<f64>>,
    /// Spatial inertia of each link about the origin.
    inertia: Vec<Matrix6<f64>>,
    /// Centre of mass of each link (m, world).
    com: Vec<Vector3<f64>>,
    /// Spatial velocity of each link.
    velocity: Vec<Vector6<f64>>,
    composite: Vec<Matrix6<f64>>,
    /// Accelerations and forces of the Newton–Euler passes, per link.
    acceleration: Vec<Vector6<f64>>,
    force: Vec<Vector6<f64>>,
    /// M̃ and then its LᵀDL factor, row-major ndofs × ndofs (only tree entries are read).
    factor: Vec<f64>,
    /// The DoFs on each link's path to the root, deepest first.
    link_path: Vec<Vec<usize>>,
    /// 1/D of the factor.
    inverse_diagonal: Vec<f64>,
}

impl TreeDynamics {
    /// The tree of `multibody`; `link_mass[id]` and `link_inertia[id]` are link `id`'s mass (kg)
    /// and principal inertia (kg·m², about its centre of mass, which is its frame origin).
    pub fn new(
        multibody: &Multibody,
        link_mass: Vec<f64>,
        link_inertia: Vec<Vector3<f64>>,
    ) -> Self {
        let n_links = multibody.num_links();
        let ndofs = multibody.ndofs();
        let mut link_parent = vec![NONE; n_links];
        let mut first_dof = vec![0; n_links];
        let mut dof_count = vec![0; n_links];
        for id in 0..n_links {
            let link = multibody.link(id).expect("link ids are dense");
            link_parent[id] = link.parent_id().unwrap_or(NONE);
            assert!(
                link_parent[id] == NONE || link_parent[id] < id,
                "rapier stores a multibody's links parents first"
            );
            first_dof[id] = link.assembly_id();
            dof_count[id] = link.joint().ndofs();
        }
        let mut dof_parent = vec![NONE; ndofs];
        for id in 0..n_links {
            for a in 0..dof_count[id] {
                let k = first_dof[id] + a;
                dof_parent[k] = if a > 0 {
                    k - 1
                } else {
                    // The last DoF of the nearest ancestor link that has any.
                    let mut p = link_parent[id];
                    while p != NONE && dof_count[p] == 0 {
                        p = link_parent[p];
                    }
                    if p == NONE {
                        NONE
                    } else {
                        first_dof[p] + dof_count[p] - 1
                    }
                };
                assert!(dof_parent[k] == NONE || dof_parent[k] < k);
            }
        }
        let link_path = (0..n_links)
            .map(|id| {
                let mut path = Vec::new();
                let mut link = id;
                while link != NONE {
                    path.extend((first_dof[link]..first_dof[link] + dof_count[link]).rev());
                    link = link_parent[link];
                }
                path
            })
            .collect();
        Self {
            link_path,
            ndofs,
            link_parent,
            first_dof,
            dof_count,
            dof_parent,
            link_mass,
            link_principal_inertia: link_inertia,
            columns: vec![Vector6::zeros(); ndofs],
            inertia: vec![Matrix6::zeros(); n_links],
            com: vec![Vector3::zeros(); n_links],
            velocity: vec![Vector6::zeros(); n_links],
            composite: vec![Matrix6::zeros(); n_links],
            acceleration: vec![Vector6::zeros(); n_links],
            force: vec![Vector6::zeros(); n_links],
            factor: vec![0.0; ndofs * ndofs],
            inverse_diagonal: vec![0.0; ndofs],
        }
    }

    /// The generalised velocities of link `id`'s joint.
    fn dofs(&self, id: usize) -> std::ops::Range<usize> {
        self.first_dof[id]..self.first_dof[id] + self.dof_count[id]
    }

    /// Number of generalised velocities.
    pub fn ndofs(&self) -> usize {
        self.ndofs
    }

    /// Reads the configuration of `multibody` (after its `forward_kinematics`): every joint's
    /// motion subspace and every link's spatial inertia, then the link velocities for the
    /// generalised velocities `qdot` (rapier's order).
    pub fn update_kinematics(&mut self, multibody: &Multibody, qdot: &[f64]) {
        for id in 0..self.link_parent.len() {
            let link = multibody.link(id).expect("link ids are dense");
            let pose = link.local_to_world();
            let c = Vector3::new(pose.translation.x, pose.translation.y, pose.translation.z);
            let r = pose.rotation;
            let rot = UnitQuaternion::new_unchecked(Quaternion::new(r.w, r.x, r.y, r.z))
                .to_rotation_matrix()
                .into_inner();
            let ic =
                rot * Matrix3::from_diagonal(&self.link_principal_inertia[id]) * rot.transpose();
            self.inertia[id] = spatial_inertia(self.link_mass[id], &c, &ic);
            self.com[id] = c;
            let jacobian = multibody.body_jacobian(id);
            for a in 0..self.dof_count[id] {
                let k = self.first_dof[id] + a;
                let v = Vector3::new(jacobian[(0, k)], jacobian[(1, k)], jacobian[(2, k)]);
                let w = Vector3::new(jacobian[(3, k)], jacobian[(4, k)], jacobian[(5, k)]);
                // rapier's rows give the centre of mass's velocity; ours the origin point's.
                self.columns[k] = spatial(w, v - w.cross(&c));
            }
        }
        self.update_velocities(qdot);
    }

    /// Link velocities for generalised velocities `qdot`, at the configuration last read.
    pub fn update_velocities(&mut self, qdot: &[f64]) {
        for id in 0..self.link_parent.len() {
            let mut v = match self.link_parent[id] {
                NONE => Vector6::zeros(),
                p => self.velocity[p],
            };
            let dofs = self.dofs(id);
            for (column, q) in self.columns[dofs.clone()].iter().zip(&qdot[dofs]) {
                v += column * *q;
            }
            self.velocity[id] = v;
        }
    }

    /// Angular velocity (rad/s) and centre-of-mass velocity (m/s) of link `id`, world frame.
    pub fn link_twist(&self, id: usize) -> (Vector3<f64>, Vector3<f64>) {
        let v = &self.velocity[id];
        (angular(v), point_velocity(v, &self.com[id]))
    }

    /// Spatial velocity of link `id` for generalised velocities `qdot` (a sparse product with
    /// the link's Jacobian: only its ancestors' DoFs are read).
    pub fn link_velocity_of(&self, id: usize, qdot: &[f64]) -> Vector6<f64> {
        let mut v = Vector6::zeros();
        let mut link = id;
        while link != NONE {
            let dofs = self.dofs(link);
            for (column, q) in self.columns[dofs.clone()].iter().zip(&qdot[dofs]) {
                v += column * *q;
            }
            link = self.link_parent[link];
        }
        v
    }

    /// Adds the generalised force of wrench `w` acting on link `id` to `tau`: `tau += Jᵀ·w`.
    pub fn add_wrench(&self, id: usize, w: &Vector6<f64>, tau: &mut [f64]) {
        let mut link = id;
        while link != NONE {
            let dofs = self.dofs(link);
            for (t, column) in tau[dofs.clone()].iter_mut().zip(&self.columns[dofs]) {
                *t += column.dot(w);
            }
            link = self.link_parent[link];
        }
    }

    /// Forms M̃ = M + diag(`extra_diagonal`) by the Composite-Rigid-Body algorithm and factorises
    /// it in place as LᵀDL. `extra_diagonal` holds dt·damping + dt²·stiffness (+ armature) per DoF
    /// ([`implicit_joint_terms`]).
    pub fn factorise_mass_matrix(&mut self, extra_diagonal: &[f64]) {
        let n = self.ndofs;
        self.composite.copy_from_slice(&self.inertia);
        for id in (0..self.link_parent.len()).rev() {
            let p = self.link_parent[id];
            if p != NONE {
                let c = self.composite[id];
                self.composite[p] += c;
            }
        }
        let h = &mut self.factor;
        for id in 0..self.link_parent.len() {
            for a in 0..self.dof_count[id] {
                let row = self.first_dof[id] + a;
                let f = self.composite[id] * self.columns[row];
                let mut col = row;
                while col != NONE {
                    let value = f.dot(&self.columns[col]);
                    h[row * n + col] = value;
                    h[col * n + row] = value;
                    col = self.dof_parent[col];
                }
            }
        }
        for k in 0..n {
            h[k * n + k] += extra_diagonal[k];
        }
        // Featherstone's LTDL (RBDA 6.5): H = Lᵀ·D·L, L unit lower triangular, tree sparse.
        for k in (0..n).rev() {
            let inverse = 1.0 / h[k * n + k];
            self.inverse_diagonal[k] = inverse;
            let mut i = self.dof_parent[k];
            while i != NONE {
                let a = h[k * n + i] * inverse;
                let mut j = i;
                while j != NONE {
                    h[i * n + j] -= a * h[k * n + j];
                    j = self.dof_parent[j];
                }
                h[k * n + i] = a;
                i = self.dof_parent[i];
            }
        }
    }

    /// The unfactorised M̃ of the current configuration (row-major), for checks against rapier.
    pub fn mass_matrix(&mut self, extra_diagonal: &[f64]) -> Vec<f64> {
        let n = self.ndofs;
        self.factorise_mass_matrix(extra_diagonal);
        // Rebuild H = Lᵀ D L from the factor (dense; tests only).
        let mut l = vec![0.0; n * n];
        let mut d = vec![0.0; n];
        for k in 0..n {
            l[k * n + k] = 1.0;
            d[k] = self.factor[k * n + k];
            let mut j = self.dof_parent[k];
            while j != NONE {
                l[k * n + j] = self.factor[k * n + j];
                j = self.dof_parent[j];
            }
        }
        let mut h = vec![0.0; n * n];
        for r in 0..n {
            for c in 0..n {
                h[r * n + c] = (0..n).map(|k| l[k * n + r] * d[k] * l[k * n + c]).sum();
            }
        }
        h
    }

    /// Solves M̃·x = b in place with the factor of [`Self::factorise_mass_matrix`].
    pub fn solve(&self, x: &mut [f64]) {
        let n = self.ndofs;
        let h = &self.factor;
        for i in (0..n).rev() {
            let mut j = self.dof_parent[i];
            while j != NONE {
                x[j] -= h[i * n + j] * x[i];
                j = self.dof_parent[j];
            }
        }
        for (i, xi) in x.iter_mut().enumerate() {
            *xi *= self.inverse_diagonal[i];
        }
        for i in 0..n {
            let mut j = self.dof_parent[i];
            while j != NONE {
                x[i] -= h[i * n + j] * x[j];
                j = self.dof_parent[j];
            }
        }
    }

    /// Writes into `y[k]` (one spatial row per DoF) the half-solve Y = L⁻ᵀ·Ĵᵀ of link `id`'s
    /// spatial Jacobian Ĵ (row k of Y is a 6-vector: the k-th entry for each unit wrench). Only the
    /// link's path to the root is written, so that Ĵ_a·M̃⁻¹·Ĵ_bᵀ = Y_aᵀ·D⁻¹·Y_b over the common
    /// path ([`Self::inverse_mass_block`]).
    pub fn half_solve_jacobian(&self, id: usize, y: &mut [Vector6<f64>]) {
        let n = self.ndofs;
        let h = &self.factor;
        let path = &self.link_path[id];
        for &k in path {
            y[k] = self.columns[k];
        }
        for &i in path {
            let yi = y[i];
            let mut j = self.dof_parent[i];
            while j != NONE {
                y[j] -= yi * h[i * n + j];
                j = self.dof_parent[j];
            }
        }
    }

    /// Λ_ab = Ĵ_a·M̃⁻¹·Ĵ_bᵀ (6 × 6) from the half-solves of links `a` and `b`
    /// ([`Self::half_solve_jacobian`]): the coupling of a wrench on `b` to `a`'s acceleration.
    pub fn inverse_mass_block(
        &self,
        a: usize,
        ya: &[Vector6<f64>],
        b: usize,
        yb: &[Vector6<f64>],
    ) -> Matrix6<f64> {
        // Paths run deepest first, so the common ancestors are a common tail.
        let (pa, pb) = (&self.link_path[a], &self.link_path[b]);
        let (mut i, mut j) = (pa.len(), pb.len());
        while i > 0 && j > 0 && pa[i - 1] == pb[j - 1] {
            i -= 1;
            j -= 1;
        }
        let mut block = Matrix6::zeros();
        for &k in &pa[i..] {
            block += ya[k] * (yb[k] * self.inverse_diagonal[k]).transpose();
        }
        block
    }

    /// Recursive Newton–Euler: writes into `tau` the generalised force C(q, q̇)·q̇ + g(q) − Jᵀ·w
    /// that zero acceleration needs, at the last read configuration and velocities, under
    /// gravity `gravity` (m/s², world) with external wrench `wrenches[id]` on each link.
    pub fn bias_forces(
        &mut self,
        gravity: &Vector3<f64>,
        wrenches: &[Vector6<f64>],
        tau: &mut [f64],
    ) {
        let base = spatial(Vector3::zeros(), -gravity);
        for (id, wrench) in wrenches.iter().enumerate() {
            let v = self.velocity[id];
            let a = match self.link_parent[id] {
                NONE => {
                    // A free root's columns [e; c×e] turn with its centre of mass c:
                    // d/dt (S)·q̇ = [0; ċ × ω].
                    let (w, vc) = self.link_twist(id);
                    base + spatial(Vector3::zeros(), vc.cross(&w))
                }
                p => {
                    // Columns fixed in the parent (or, for a hinge, in both): Ṡ = v_parent ×ₘ S.
                    let joint = v - self.velocity[p];
                    self.acceleration[p] + cross_motion(&self.velocity[p], &joint)
                }
            };
            self.acceleration[id] = a;
            let inertia = &self.inertia[id];
            self.force[id] = inertia * a + cross_force(&v, &(inertia * v)) - wrench;
        }
        for id in (0..self.link_parent.len()).rev() {
            let f = self.force[id];
            let dofs = self.dofs(id);
            for (t, column) in tau[dofs.clone()].iter_mut().zip(&self.columns[dofs]) {
                *t = column.dot(&f);
            }
            let p = self.link_parent[id];
            if p != NONE {
                self.force[p] += f;
            }
        }
    }

    /// Centre of mass of link `id` (m, world) at the last read configuration.
    pub fn link_com(&self, id: usize) -> Vector3<f64> {
        self.com[id]
    }
}
