//! Standard CMA-ES test functions (methods §6), minimum 0 at the optimum.

/// A test function by name: sphere, ellipsoid, cigar, tablet, rosenbrock, rastrigin.
pub fn by_name(name: &str) -> Option<fn(&[f64]) -> f64> {
    Some(match name {
        "sphere" => sphere,
        "ellipsoid" => ellipsoid,
        "cigar" => cigar,
        "tablet" => tablet,
        "rosenbrock" => rosenbrock,
        "rastrigin" => rastrigin,
        _ => return None,
    })
}

/// Names accepted by [`by_name`].
pub const NAMES: [&str; 6] = [
    "sphere",
    "ellipsoid",
    "cigar",
    "tablet",
    "rosenbrock",
    "rastrigin",
];

/// Σ xᵢ².
pub fn sphere(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum()
}

/// Σ 10^{6(i−1)/(n−1)} xᵢ² (condition 1e6).
pub fn ellipsoid(x: &[f64]) -> f64 {
    let n = x.len();
    x.iter()
        .enumerate()
        .map(|(i, v)| 10f64.powf(6.0 * i as f64 / (n.max(2) - 1) as f64) * v * v)
        .sum()
}

/// x₁² + 1e6·Σ_{i>1} xᵢ².
pub fn cigar(x: &[f64]) -> f64 {
    x[0] * x[0] + 1e6 * x[1..].iter().map(|v| v * v).sum::<f64>()
}

/// 1e6·x₁² + Σ_{i>1} xᵢ².
pub fn tablet(x: &[f64]) -> f64 {
    1e6 * x[0] * x[0] + x[1..].iter().map(|v| v * v).sum::<f64>()
}

/// Σ 100(x_{i+1} − xᵢ²)² + (1 − xᵢ)², minimum at (1, …, 1).
pub fn rosenbrock(x: &[f64]) -> f64 {
    x.windows(2)
        .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
        .sum()
}

/// 10n + Σ (xᵢ² − 10 cos 2πxᵢ).
pub fn rastrigin(x: &[f64]) -> f64 {
    10.0 * x.len() as f64
        + x.iter()
            .map(|v| v * v - 10.0 * (std::f64::consts::TAU * v).cos())
            .sum::<f64>()
}

/// Start point x0 ~ U[−4, 4]^n from a seed (the validation protocol of methods §6).
pub fn uniform_start(n: usize, seed: u64) -> Vec<f64> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x5354_535F_4F50_5421);
    (0..n).map(|_| rng.random_range(-4.0..4.0)).collect()
}
