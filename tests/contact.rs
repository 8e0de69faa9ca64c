//! Hunt–Crossley and Hollars friction limits.

use sts_opt::contact::*;
use sts_opt::model::Material;

fn pair() -> PairProperties {
    let m = Material {
        name: "m".into(),
        stiffness: 2e7,
        dissipation: 1.0,
        static_friction: 0.9,
        dynamic_friction: 0.6,
        viscous_friction: 0.0,
    };
    PairProperties::combine(&m, &m)
}

#[test]
fn pair_properties_combine_as_specified() {
    let p = pair();
    assert_eq!(p.stiffness, 1e7);
    assert_eq!(p.dissipation, 1.0);
    assert!((p.static_friction - 0.9).abs() < 1e-15);
}

#[test]
fn hunt_crossley_normal_force() {
    let p = pair();
    let k = 4.0 / 3.0 * 0.03f64.sqrt() * 1e7;
    let d: f64 = 0.002;
    assert!((normal_force(&p, 0.03, d, 0.0) - k * d.powf(1.5)).abs() < 1e-9);
    // Penetrating at 0.1 m/s adds 1.5·c·ḋ = 15 %.
    assert!((normal_force(&p, 0.03, d, 0.1) - 1.15 * k * d.powf(1.5)).abs() < 1e-9);
    // Fast separation cannot pull.
    assert_eq!(normal_force(&p, 0.03, d, -10.0), 0.0);
    assert_eq!(normal_force(&p, 0.03, -0.001, 0.0), 0.0);
}

#[test]
fn hollars_friction_limits() {
    let p = pair();
    let vt = 0.1;
    assert_eq!(friction_coefficient(&p, 0.0, vt), 0.0);
    assert!(
        friction_coefficient(&p, 1e-6, vt) < 1e-4,
        "vanishes as slip goes to zero"
    );
    assert!(
        (friction_coefficient(&p, vt, vt) - 0.9).abs() < 1e-12,
        "μ_s at the transition speed"
    );
    assert!(
        (friction_coefficient(&p, 100.0, vt) - 0.6).abs() < 1e-5,
        "μ_d well above it"
    );
}

#[test]
fn a_sliding_sphere_feels_friction_against_its_motion() {
    let p = pair();
    let c = rapier3d_f64::na::Vector3::new(0.0, 0.028, 0.0);
    let pen = sphere_ground(&c, 0.03).unwrap();
    assert!((pen.depth - 0.002).abs() < 1e-12);
    let v = rapier3d_f64::na::Vector3::new(1.0, 0.0, 0.0);
    let f = contact_force(&p, 0.03, &pen, &v, 0.1);
    assert!(f.x < 0.0 && f.y > 0.0);
    assert!((-f.x / f.y - friction_coefficient(&p, 1.0, 0.1)).abs() < 1e-12);
}
