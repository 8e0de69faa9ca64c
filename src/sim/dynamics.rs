//! Our own per-step skeleton dynamics on rapier's multibody data (`integration.dynamics: Crba`).
//!
//! Rapier keeps the skeleton: joint coordinates, each joint's transform and motion subspace come
//! from its public multibody API (`apply_displacements`, `MultibodyJoint::body_to_parent`,
//! `MultibodyJoint::jacobian`); the link poses are composed here, without rapier's per-link
//! Jacobians over all DoFs.
//! The dynamics are computed here, in world-frame spatial algebra (Featherstone, *Rigid Body
//! Dynamics Algorithms*, ch. 2, 5 and 6):
//!
//! - the Composite-Rigid-Body mass matrix M, plus the implicit joint damping and spring diagonal
//!   dt·D + dt²·K (M̃);
//! - its tree-sparse LᵀDL factorisation (fill-in only along each DoF's ancestor chain);
//! - Recursive Newton–Euler bias forces (gravity, Coriolis, centrifugal, minus external wrenches);
//! - sparse products with a body's spatial Jacobian, and M̃ plus a body's 6 × 6 contact term
//!   Ĵᵀ·C·Ĵ factorised in the same tree-sparse way (for the implicit contacts).
//!
//! A spatial motion vector is `[ω; v_O]` (angular velocity; velocity of the body point at the world
//! origin), a spatial force `[n_O; f]` (moment about the world origin; force). Every buffer is sized
//! when the tree is built: nothing here allocates per step.

use rapier3d_f64::math::Pose;
use rapier3d_f64::na::{Isometry3, Matrix3, Matrix6, Quaternion, UnitQuaternion, Vector3, Vector6};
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
    /// Mass (kg) and principal inertia (kg·m², body axes) of each link; zero for a fixed anchor.
    link_mass: Vec<f64>,
    link_principal_inertia: Vec<Vector3<f64>>,
    /// Motion subspace column of each DoF (world frame, about the origin).
    columns: Vec<Vector6<f64>>,
    /// Pose of each link (centre of mass and axes, world).
    pose: Vec<Pose>,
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
    /// Each DoF's ancestors, nearest first: `ancestors[row_start[k]..row_start[k + 1]]`. A
    /// tree-sparse matrix is kept in the same layout: its diagonal, and per DoF k one row of the
    /// entries (k, j) for its ancestors j, contiguous.
    ancestors: Vec<usize>,
    row_start: Vec<usize>,
    /// M̃ (diagonal and ancestor rows).
    mass_diagonal: Vec<f64>,
    mass_rows: Vec<f64>,
    /// The LᵀDL factor of M̃, or of M̃ plus contact terms: D and the rows of L.
    factor_diagonal: Vec<f64>,
    factor_rows: Vec<f64>,
    /// The deepest DoF on each link's path to the root ([`NONE`] for a link with none).
    link_dof: Vec<usize>,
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
        // The deepest DoF on each link's path to the root: the link's last, or its nearest
        // ancestor's (links come parents first, so a parent's is known before its children's).
        let mut link_dof = vec![NONE; n_links];
        for id in 0..n_links {
            link_dof[id] = if dof_count[id] > 0 {
                first_dof[id] + dof_count[id] - 1
            } else {
                match link_parent[id] {
                    NONE => NONE,
                    p => link_dof[p],
                }
            };
        }
        let mut dof_parent = vec![NONE; ndofs];
        for id in 0..n_links {
            for a in 0..dof_count[id] {
                let k = first_dof[id] + a;
                dof_parent[k] = match (a, link_parent[id]) {
                    (0, NONE) => NONE,
                    (0, p) => link_dof[p],
                    _ => k - 1,
                };
                assert!(dof_parent[k] == NONE || dof_parent[k] < k);
            }
        }
        let mut ancestors = Vec::new();
        let mut row_start = vec![0];
        for k in 0..ndofs {
            let mut j = dof_parent[k];
            while j != NONE {
                ancestors.push(j);
                j = dof_parent[j];
            }
            row_start.push(ancestors.len());
        }
        Self {
            link_dof,
            ndofs,
            link_parent,
            first_dof,
            dof_count,
            link_mass,
            link_principal_inertia: link_inertia,
            columns: vec![Vector6::zeros(); ndofs],
            pose: vec![Pose::IDENTITY; n_links],
            inertia: vec![Matrix6::zeros(); n_links],
            com: vec![Vector3::zeros(); n_links],
            velocity: vec![Vector6::zeros(); n_links],
            composite: vec![Matrix6::zeros(); n_links],
            acceleration: vec![Vector6::zeros(); n_links],
            force: vec![Vector6::zeros(); n_links],
            mass_diagonal: vec![0.0; ndofs],
            mass_rows: vec![0.0; ancestors.len()],
            factor_diagonal: vec![0.0; ndofs],
            factor_rows: vec![0.0; ancestors.len()],
            ancestors,
            row_start,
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

    /// Forward kinematics of `multibody`'s joint coordinates: every link's pose (parent's pose
    /// times rapier's joint transform `body_to_parent`), its spatial inertia, and every joint's
    /// motion subspace (rapier's joint Jacobian, moved to the world origin), then the link
    /// velocities for the generalised velocities `qdot` (rapier's order). Only each joint's own
    /// columns are formed: no per-link Jacobian over all DoFs.
    pub fn update_kinematics(&mut self, multibody: &Multibody, qdot: &[f64]) {
        for id in 0..self.link_parent.len() {
            let joint = multibody.link(id).expect("link ids are dense").joint();
            let parent = match self.link_parent[id] {
                NONE => Pose::IDENTITY,
                p => self.pose[p],
            };
            let pose = parent * joint.body_to_parent();
            self.pose[id] = pose;
            let c = super::world::to_na(pose.translation);
            let r = pose.rotation;
            let rot = UnitQuaternion::new_unchecked(Quaternion::new(r.w, r.x, r.y, r.z))
                .to_rotation_matrix()
                .into_inner();
            let ic =
                rot * Matrix3::from_diagonal(&self.link_principal_inertia[id]) * rot.transpose();
            self.inertia[id] = spatial_inertia(self.link_mass[id], &c, &ic);
            self.com[id] = c;
            let ndofs = self.dof_count[id];
            if ndofs == 0 {
                continue;
            }
            // Rows 0–2: the joint's linear velocity per coordinate, rows 3–5 its angular
            // velocity (world axes), taken at the joint's anchor on the link; rapier takes a
            // root's at its centre of mass.
            let mut joint_jacobian = Matrix6::zeros();
            joint.jacobian(
                &(parent.rotation * joint.data.local_frame1.rotation),
                &mut joint_jacobian.columns_mut(0, ndofs),
            );
            let anchor = if self.link_parent[id] == NONE {
                c
            } else {
                super::world::to_na(pose * joint.data.local_frame2.translation)
            };
            for a in 0..ndofs {
                let column = joint_jacobian.column(a);
                let v = Vector3::new(column[0], column[1], column[2]);
                let w = Vector3::new(column[3], column[4], column[5]);
                self.columns[self.first_dof[id] + a] = spatial(w, v - w.cross(&anchor));
            }
        }
        self.update_velocities(qdot);
    }

    /// Pose of link `id` (its centre of mass and axes, world) from the last
    /// [`Self::update_kinematics`].
    pub fn link_pose(&self, id: usize) -> Isometry3<f64> {
        super::world::pose_to_na(&self.pose[id])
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

    /// Forms and keeps M̃ = M + diag(`extra_diagonal`) by the Composite-Rigid-Body algorithm.
    /// `extra_diagonal` holds dt·damping + dt²·stiffness (+ armature) per DoF
    /// ([`implicit_joint_terms`]). [`Self::factorise_with_body_terms`] factorises it.
    pub fn form_mass_matrix(&mut self, extra_diagonal: &[f64]) {
        self.composite.copy_from_slice(&self.inertia);
        for id in (0..self.link_parent.len()).rev() {
            let p = self.link_parent[id];
            if p != NONE {
                let c = self.composite[id];
                self.composite[p] += c;
            }
        }
        for id in 0..self.link_parent.len() {
            for a in 0..self.dof_count[id] {
                let k = self.first_dof[id] + a;
                let f = self.composite[id] * self.columns[k];
                self.mass_diagonal[k] = f.dot(&self.columns[k]) + extra_diagonal[k];
                let rows = self.row_start[k]..self.row_start[k + 1];
                for (value, &j) in self.mass_rows[rows.clone()]
                    .iter_mut()
                    .zip(&self.ancestors[rows])
                {
                    *value = f.dot(&self.columns[j]);
                }
            }
        }
    }

    /// Factorises M̃ + Σ Ĵ_bᵀ·C_b·Ĵ_b, the kept M̃ of [`Self::form_mass_matrix`] plus a
    /// symmetric 6 × 6 term C_b in the spatial velocity of each listed link b (for contacts solved
    /// implicitly, C_b = −dt·∂w_b/∂V_b). Each term touches only the link's path to the root, whose
    /// DoFs are all ancestors of one another, so the factor keeps the tree's sparsity.
    pub fn factorise_with_body_terms(&mut self, terms: &[(usize, Matrix6<f64>)]) {
        self.factor_diagonal.copy_from_slice(&self.mass_diagonal);
        self.factor_rows.copy_from_slice(&self.mass_rows);
        for (link, term) in terms {
            let deepest = self.link_dof[*link];
            if deepest == NONE {
                continue;
            }
            // The path: the deepest DoF, then its ancestors; each one's own ancestors are the
            // rest of the path, which is exactly its row.
            let rest = &self.ancestors[self.row_start[deepest]..self.row_start[deepest + 1]];
            for k in std::iter::once(deepest).chain(rest.iter().copied()) {
                let t = term * self.columns[k];
                self.factor_diagonal[k] += self.columns[k].dot(&t);
                let row = self.row_start[k]..self.row_start[k + 1];
                for (value, &j) in self.factor_rows[row.clone()]
                    .iter_mut()
                    .zip(&self.ancestors[row])
                {
                    *value += self.columns[j].dot(&t);
                }
            }
        }
        self.factorise_in_place();
    }

    /// Featherstone's LTDL (RBDA 6.5) of the factor in place: H = Lᵀ·D·L, L unit lower triangular
    /// and tree sparse. Row k's ancestors after its t-th are the ancestors of that t-th one, so
    /// every update is a contiguous run of one row into another.
    fn factorise_in_place(&mut self) {
        let n = self.ndofs;
        for k in (0..n).rev() {
            let inverse = 1.0 / self.factor_diagonal[k];
            self.inverse_diagonal[k] = inverse;
            let start = self.row_start[k];
            let depth = self.row_start[k + 1] - start;
            // Ancestors have smaller indices, so their rows lie before row k.
            let (earlier, rest) = self.factor_rows.split_at_mut(start);
            let row_k = &mut rest[..depth];
            let ancestors = &self.ancestors[start..start + depth];
            for (t, &i) in ancestors.iter().enumerate() {
                let value = row_k[t];
                let a = value * inverse;
                self.factor_diagonal[i] -= a * value;
                // Row i holds exactly the ancestors after t: depth − t − 1 entries.
                let len = depth - t - 1;
                let first = self.row_start[i];
                let row_i = &mut earlier[first..first + len];
                let source = &row_k[t + 1..t + 1 + len];
                for s in 0..len {
                    row_i[s] -= a * source[s];
                }
                row_k[t] = a;
            }
        }
    }

    /// The unfactorised M̃ of the current configuration (row-major), rebuilt from its factor, for
    /// checks against rapier.
    pub fn mass_matrix(&mut self, extra_diagonal: &[f64]) -> Vec<f64> {
        let n = self.ndofs;
        self.form_mass_matrix(extra_diagonal);
        self.factorise_with_body_terms(&[]);
        // Rebuild H = Lᵀ D L from the factor (dense; tests only).
        let mut l = vec![0.0; n * n];
        for k in 0..n {
            l[k * n + k] = 1.0;
            for t in self.row_start[k]..self.row_start[k + 1] {
                l[k * n + self.ancestors[t]] = self.factor_rows[t];
            }
        }
        let d = &self.factor_diagonal;
        let mut h = vec![0.0; n * n];
        for r in 0..n {
            for c in 0..n {
                h[r * n + c] = (0..n).map(|k| l[k * n + r] * d[k] * l[k * n + c]).sum();
            }
        }
        h
    }

    /// Solves M̃·x = b in place (or with the contact terms) with the factor of
    /// [`Self::factorise_with_body_terms`].
    pub fn solve(&self, x: &mut [f64]) {
        let n = self.ndofs;
        for i in (0..n).rev() {
            let xi = x[i];
            let rows = self.row_start[i]..self.row_start[i + 1];
            for (&l, &j) in self.factor_rows[rows.clone()]
                .iter()
                .zip(&self.ancestors[rows])
            {
                x[j] -= l * xi;
            }
        }
        for (xi, d) in x.iter_mut().zip(&self.inverse_diagonal) {
            *xi *= d;
        }
        for i in 0..n {
            let rows = self.row_start[i]..self.row_start[i + 1];
            let mut sum = 0.0;
            for (&l, &j) in self.factor_rows[rows.clone()]
                .iter()
                .zip(&self.ancestors[rows])
            {
                sum += l * x[j];
            }
            x[i] -= sum;
        }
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
