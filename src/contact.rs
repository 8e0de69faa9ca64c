//! Hunt–Crossley contact with Hollars friction (methods §2), written by hand rather than with rapier
//! colliders so that stiffness is physical (N/m^1.5), static and dynamic friction differ, and the
//! applied force is exactly the reported ground reaction.

use crate::model::{Chair, Material};
use rapier3d_f64::na::Vector3;

/// Combined properties of a contact pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairProperties {
    /// Elastic stiffness E in N/m² (k_HC = 4/3·√r·E).
    pub stiffness: f64,
    /// Dissipation c in s/m.
    pub dissipation: f64,
    /// Static friction μ_s.
    pub static_friction: f64,
    /// Dynamic friction μ_d.
    pub dynamic_friction: f64,
    /// Viscous friction μ_v in s/m.
    pub viscous_friction: f64,
}

impl PairProperties {
    /// Combines two materials: k = k1k2/(k1+k2), c = (c1+c2)/2, μ = √(μ1μ2).
    pub fn combine(a: &Material, b: &Material) -> Self {
        Self {
            stiffness: a.stiffness * b.stiffness / (a.stiffness + b.stiffness),
            dissipation: 0.5 * (a.dissipation + b.dissipation),
            static_friction: (a.static_friction * b.static_friction).sqrt(),
            dynamic_friction: (a.dynamic_friction * b.dynamic_friction).sqrt(),
            viscous_friction: (a.viscous_friction * b.viscous_friction).sqrt(),
        }
    }
}

/// Hunt–Crossley normal force (N) for a sphere of radius `radius` (m) penetrating `depth` (m) at
/// penetration rate `depth_rate` (m/s, positive when penetrating further):
/// F_n = (4/3)·√r·E·d^{3/2}·(1 + 1.5·c·ḋ), never negative.
pub fn normal_force(p: &PairProperties, radius: f64, depth: f64, depth_rate: f64) -> f64 {
    if depth <= 0.0 {
        return 0.0;
    }
    let k = 4.0 / 3.0 * radius.sqrt() * p.stiffness;
    (k * depth * depth.sqrt() * (1.0 + 1.5 * p.dissipation * depth_rate)).max(0.0)
}

/// Hollars friction coefficient at slip speed `slip` (m/s) with transition speed `v_t`:
/// min(v_s/v_t, 1)·(μ_d + 2(μ_s − μ_d)/(1 + (v_s/v_t)²)) + μ_v·v_s.
/// It is 0 at rest, μ_s at v_s = v_t and tends to μ_d for v_s ≫ v_t.
pub fn friction_coefficient(p: &PairProperties, slip: f64, v_t: f64) -> f64 {
    let x = slip / v_t;
    x.min(1.0)
        * (p.dynamic_friction + 2.0 * (p.static_friction - p.dynamic_friction) / (1.0 + x * x))
        + p.viscous_friction * slip
}

/// Penetration of a sphere into an environment object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Penetration {
    /// Depth in m (positive = overlapping).
    pub depth: f64,
    /// Unit normal pointing from the environment towards the sphere.
    pub normal: Vector3<f64>,
    /// Contact point in world coordinates: midway through the overlap.
    pub point: Vector3<f64>,
}

/// Sphere (centre, radius) against the ground plane y = 0.
pub fn sphere_ground(centre: &Vector3<f64>, radius: f64) -> Option<Penetration> {
    let depth = radius - centre.y;
    (depth > 0.0).then(|| Penetration {
        depth,
        normal: Vector3::y(),
        point: Vector3::new(centre.x, -0.5 * depth, centre.z),
    })
}

/// Sphere against an axis-aligned box: the closest box point gives the normal; a centre inside the
/// box is pushed out through the nearest face.
pub fn sphere_box(centre: &Vector3<f64>, radius: f64, chair: &Chair) -> Option<Penetration> {
    let local = centre - chair.centre;
    let h = chair.half_extents;
    let clamped = Vector3::new(
        local.x.clamp(-h.x, h.x),
        local.y.clamp(-h.y, h.y),
        local.z.clamp(-h.z, h.z),
    );
    let offset = local - clamped;
    let dist = offset.norm();
    let (depth, normal) = if dist > 1e-12 {
        (radius - dist, offset / dist)
    } else {
        // Inside: leave through the face with the least overlap.
        let gaps = [
            h.x - local.x.abs(),
            h.y - local.y.abs(),
            h.z - local.z.abs(),
        ];
        let axis = (0..3)
            .min_by(|&a, &b| gaps[a].total_cmp(&gaps[b]))
            .unwrap_or(1);
        let mut n = Vector3::zeros();
        n[axis] = local[axis].signum();
        (radius + gaps[axis], n)
    };
    (depth > 0.0).then(|| Penetration {
        depth,
        normal,
        point: centre - normal * (radius - 0.5 * depth),
    })
}

/// Force (N, world) on the body from one penetrating sphere whose contact point moves with
/// velocity `point_velocity` (m/s, world) relative to the static environment.
pub fn contact_force(
    p: &PairProperties,
    radius: f64,
    pen: &Penetration,
    point_velocity: &Vector3<f64>,
    transition_velocity: f64,
) -> Vector3<f64> {
    let vn = point_velocity.dot(&pen.normal);
    let fn_ = normal_force(p, radius, pen.depth, -vn);
    let tangential = point_velocity - pen.normal * vn;
    let slip = tangential.norm();
    let mut f = pen.normal * fn_;
    if slip > 1e-12 && fn_ > 0.0 {
        f -= tangential * (fn_ * friction_coefficient(p, slip, transition_velocity) / slip);
    }
    f
}
