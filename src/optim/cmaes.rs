//! CMA-ES after Hansen, "The CMA Evolution Strategy: A Tutorial" (2016), with active (negative)
//! weights, the h_σ stall rule, lazy eigendecomposition and box bounds by reflection; optionally
//! with a diagonal covariance (sep-CMA-ES, Ros & Hansen 2008) for controllers with hundreds of
//! parameters.
//!
//! Cost per generation is O(λ·n²) apart from the eigendecomposition: samples are y = B·(D∘z) and
//! C^{-1/2}·y = B·z from the kept draws z; C is decomposed again after pycma's lazy gap of
//! 0.5·λ/((c1 + cμ)·n) evaluations (the tutorial's gap is a fifth of that). A run of this version
//! does not retrace, draw for draw, a run of an earlier one with the same seed.
//!
//! Ask/tell: [`CmaEs::ask`] samples λ candidates (reflected into the bounds), [`CmaEs::tell`]
//! takes their scores and updates the distribution from the *unreflected* samples. The whole
//! state, random generator included, is serde data, so a resumed optimisation continues exactly.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Which covariance matrix CMA-ES learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Covariance {
    /// The full n×n matrix (the tutorial): learns correlations, but its learning rates shrink as
    /// 2/n², so over a few thousand evaluations of a controller with several hundred free
    /// parameters it hardly leaves its start.
    #[default]
    Full,
    /// Its diagonal only (sep-CMA-ES, Ros & Hansen 2008): no correlations, learning rates
    /// (n + 2)/3 times the full ones, so per-parameter scales adapt within tens of generations.
    Diagonal,
}

impl Covariance {
    /// Whether this is the default (`Full`), which scenario files leave out.
    pub fn is_full(&self) -> bool {
        *self == Covariance::Full
    }
}

/// Default strategy parameters for dimension n and population λ (tutorial Table 1, active CMA).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Strategy {
    /// Covariance model the learning rates are set for.
    #[serde(default)]
    pub covariance: Covariance,
    /// Population size λ.
    pub lambda: usize,
    /// Parent number μ = ⌊λ/2⌋.
    pub mu: usize,
    /// Recombination weights, λ of them: positive for the best μ, negative (active) after.
    pub weights: Vec<f64>,
    /// Variance-effective selection mass of the positive weights.
    pub mueff: f64,
    /// Cumulation constant for the rank-one path.
    pub cc: f64,
    /// Cumulation constant for the step-size path.
    pub cs: f64,
    /// Rank-one learning rate.
    pub c1: f64,
    /// Rank-μ learning rate.
    pub cmu: f64,
    /// Step-size damping.
    pub damps: f64,
    /// E‖N(0, I)‖.
    pub chi_n: f64,
}

impl Strategy {
    /// Default parameters of the full covariance; `lambda` None gives λ = 4 + ⌊3 ln n⌋.
    pub fn new(n: usize, lambda: Option<usize>) -> Self {
        Self::with_covariance(n, lambda, Covariance::Full)
    }

    /// Default parameters for `covariance`: for `Diagonal`, c1 and cμ of the full model times
    /// (n + 2)/3 (cμ capped at 1 − c1), and the active weights scaled for those rates.
    pub fn with_covariance(n: usize, lambda: Option<usize>, covariance: Covariance) -> Self {
        let nf = n as f64;
        let lambda = lambda
            .unwrap_or(4 + (3.0 * nf.ln()).floor() as usize)
            .max(2);
        let mu = lambda / 2;
        let raw: Vec<f64> = (1..=lambda)
            .map(|i| ((lambda as f64 + 1.0) / 2.0).ln() - (i as f64).ln())
            .collect();
        let pos_sum: f64 = raw[..mu].iter().sum();
        let pos_sq: f64 = raw[..mu].iter().map(|w| w * w).sum();
        let mueff = pos_sum * pos_sum / pos_sq;
        let neg_sum: f64 = raw[mu..].iter().map(|w| w.abs()).sum();
        let neg_sq: f64 = raw[mu..].iter().map(|w| w * w).sum();
        let mueff_neg = if neg_sq > 0.0 {
            neg_sum * neg_sum / neg_sq
        } else {
            0.0
        };
        let cc = (4.0 + mueff / nf) / (nf + 4.0 + 2.0 * mueff / nf);
        let cs = (mueff + 2.0) / (nf + mueff + 5.0);
        let alpha_cov = 2.0;
        let rate_factor = match covariance {
            Covariance::Full => 1.0,
            Covariance::Diagonal => (nf + 2.0) / 3.0,
        };
        let c1 = alpha_cov / ((nf + 1.3).powi(2) + mueff) * rate_factor;
        let cmu = (1.0 - c1).min(
            alpha_cov * (0.25 + mueff - 2.0 + 1.0 / mueff)
                / ((nf + 2.0).powi(2) + alpha_cov * mueff / 2.0)
                * rate_factor,
        );
        let damps = 1.0 + 2.0 * (((mueff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + cs;
        let alpha_mu = 1.0 + c1 / cmu;
        let alpha_mueff = 1.0 + 2.0 * mueff_neg / (mueff + 2.0);
        let alpha_posdef = (1.0 - c1 - cmu) / (nf * cmu);
        let neg_scale = alpha_mu.min(alpha_mueff).min(alpha_posdef);
        let weights = raw
            .iter()
            .enumerate()
            .map(|(i, &w)| {
                if i < mu {
                    w / pos_sum
                } else if neg_sum > 0.0 {
                    w * neg_scale / neg_sum
                } else {
                    0.0
                }
            })
            .collect();
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        Self {
            covariance,
            lambda,
            mu,
            weights,
            mueff,
            cc,
            cs,
            c1,
            cmu,
            damps,
            chi_n,
        }
    }
}

/// The complete, serialisable state of one CMA-ES run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CmaEs {
    /// Strategy parameters.
    pub strategy: Strategy,
    /// Distribution mean.
    pub mean: DVector<f64>,
    /// Overall step size σ.
    pub sigma: f64,
    /// Covariance matrix C.
    pub cov: DMatrix<f64>,
    /// Eigenvectors of C (columns).
    pub b: DMatrix<f64>,
    /// Square roots of C's eigenvalues.
    pub d: DVector<f64>,
    /// Evolution path for C.
    pub pc: DVector<f64>,
    /// Evolution path for σ.
    pub ps: DVector<f64>,
    /// Indices of the searched coordinates; the others (zero initial std) stay at the mean.
    pub free: Vec<usize>,
    /// Lower bounds (−∞ allowed).
    pub lower: DVector<f64>,
    /// Upper bounds (+∞ allowed).
    pub upper: DVector<f64>,
    /// Generations completed.
    pub generation: u64,
    /// Candidates evaluated.
    pub evaluations: u64,
    /// Evaluation count at the last eigendecomposition.
    pub eigen_evaluations: u64,
    /// Random generator.
    pub rng: Xoshiro256PlusPlus,
    /// Unreflected steps y = (x − m)/σ of the last `ask`, awaiting `tell`.
    pending: Vec<DVector<f64>>,
    /// The standard-normal draws z of those steps (y = B·(D∘z)), so that C^{-1/2}·y = B·z and
    /// ‖C^{-1/2}·y‖ = ‖z‖ cost no solve; empty in a state saved by an older version.
    #[serde(default)]
    pending_z: Vec<DVector<f64>>,
}

/// Why a [`CmaEs::tell`] was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TellError {
    /// The number of scores differs from the number of asked candidates.
    #[error("told {told} scores for {asked} asked candidates")]
    Count {
        /// Candidates asked.
        asked: usize,
        /// Scores given.
        told: usize,
    },
    /// A score was NaN or infinite; give failed candidates a finite worst score instead.
    #[error("score {index} is not finite")]
    NonFinite {
        /// Candidate index.
        index: usize,
    },
}

/// C^{-1/2}·v = B·(D⁻¹∘(Bᵀ·v)) for C = B·D²·Bᵀ.
fn whiten(b: &DMatrix<f64>, d: &DVector<f64>, v: &DVector<f64>) -> DVector<f64> {
    let mut t = b.tr_mul(v);
    t.component_div_assign(d);
    b * t
}

fn reflect(x: f64, lo: f64, hi: f64) -> f64 {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return if x < lo {
            lo
        } else if x > hi {
            hi
        } else {
            x
        };
    }
    if x >= lo && x <= hi {
        return x;
    }
    let width = hi - lo;
    let t = (x - lo).rem_euclid(2.0 * width);
    if t <= width { lo + t } else { hi - (t - width) }
}

impl CmaEs {
    /// A new optimisation from `mean` with per-coordinate standard deviations `stds`:
    /// σ0 = rms(stds), C0 = diag(stds²/σ0²) (methods §6). Zero-std coordinates are locked: the
    /// distribution lives in the subspace of the others, whose count sets the strategy constants.
    pub fn new(
        mean: Vec<f64>,
        stds: &[f64],
        lower: Vec<f64>,
        upper: Vec<f64>,
        lambda: Option<usize>,
        seed: u64,
    ) -> Self {
        let free: Vec<usize> = (0..mean.len()).filter(|&i| stds[i] > 0.0).collect();
        let n = free.len().max(1);
        let sigma = (free.iter().map(|&i| stds[i] * stds[i]).sum::<f64>() / n as f64)
            .sqrt()
            .max(f64::MIN_POSITIVE);
        let diag = DVector::from_iterator(free.len(), free.iter().map(|&i| stds[i] / sigma));
        let n = free.len();
        let cov = DMatrix::from_diagonal(&diag.map(|d| d * d));
        Self {
            strategy: Strategy::new(n.max(1), lambda),
            mean: DVector::from_vec(mean),
            sigma,
            b: DMatrix::identity(n, n),
            d: diag,
            cov,
            pc: DVector::zeros(n),
            ps: DVector::zeros(n),
            free,
            lower: DVector::from_vec(lower),
            upper: DVector::from_vec(upper),
            generation: 0,
            evaluations: 0,
            eigen_evaluations: 0,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            pending: Vec::new(),
            pending_z: Vec::new(),
        }
    }

    /// The same start with covariance model `covariance` (`new` gives `Full`).
    pub fn with_covariance(mut self, covariance: Covariance) -> Self {
        self.strategy =
            Strategy::with_covariance(self.dim().max(1), Some(self.strategy.lambda), covariance);
        self
    }

    /// Number of searched (unlocked) coordinates.
    pub fn dim(&self) -> usize {
        self.free.len()
    }

    /// Samples λ candidates, reflected into the bounds: y = B·(D∘z), z standard normal (n² per
    /// candidate; B and D change only at the lazy eigendecomposition).
    pub fn ask(&mut self) -> Vec<Vec<f64>> {
        let n = self.dim();
        self.pending.clear();
        self.pending_z.clear();
        let mut out = Vec::with_capacity(self.strategy.lambda);
        for _ in 0..self.strategy.lambda {
            let z = DVector::from_iterator(
                n,
                (0..n).map(|_| self.rng.sample::<f64, _>(StandardNormal)),
            );
            let y = &self.b * z.component_mul(&self.d);
            self.pending_z.push(z);
            let mut x: Vec<f64> = self.mean.iter().copied().collect();
            for (k, &i) in self.free.iter().enumerate() {
                x[i] = reflect(
                    self.mean[i] + self.sigma * y[k],
                    self.lower[i],
                    self.upper[i],
                );
            }
            self.pending.push(y);
            out.push(x);
        }
        out
    }

    /// Updates the distribution from the scores (lower is better) of the last `ask`. Every
    /// product is a matrix–vector or rank-one update (n² each); C^{-1/2}·v is B·(D⁻¹∘(Bᵀ·v)).
    pub fn tell(&mut self, scores: &[f64]) -> Result<(), TellError> {
        let s = self.strategy.clone();
        if scores.len() != self.pending.len() {
            return Err(TellError::Count {
                asked: self.pending.len(),
                told: scores.len(),
            });
        }
        if let Some(index) = scores.iter().position(|v| !v.is_finite()) {
            return Err(TellError::NonFinite { index });
        }
        let n = self.dim();
        let nf = n as f64;
        let mut order: Vec<usize> = (0..scores.len()).collect();
        order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
        // B and D are those of the `ask` (the eigendecomposition waits for the end of `tell`), so
        // C^{-1/2}·y = B·z for each step.
        let have_z = self.pending_z.len() == self.pending.len();
        let mut y_w = DVector::zeros(n);
        let mut z_w = DVector::zeros(n);
        for (k, &i) in order.iter().take(s.mu).enumerate() {
            y_w.axpy(s.weights[k], &self.pending[i], 1.0);
            if have_z {
                z_w.axpy(s.weights[k], &self.pending_z[i], 1.0);
            }
        }
        for (k, &i) in self.free.iter().enumerate() {
            self.mean[i] += self.sigma * y_w[k];
        }
        let whitened = if have_z {
            &self.b * z_w
        } else {
            whiten(&self.b, &self.d, &y_w)
        };
        self.ps *= 1.0 - s.cs;
        self.ps
            .axpy((s.cs * (2.0 - s.cs) * s.mueff).sqrt(), &whitened, 1.0);
        let ps_norm = self.ps.norm();
        let g = self.generation as f64 + 1.0;
        let h_sigma = ps_norm / (1.0 - (1.0 - s.cs).powf(2.0 * g)).sqrt()
            < (1.4 + 2.0 / (nf + 1.0)) * s.chi_n;
        let h = if h_sigma { 1.0 } else { 0.0 };
        self.pc *= 1.0 - s.cc;
        self.pc
            .axpy(h * (s.cc * (2.0 - s.cc) * s.mueff).sqrt(), &y_w, 1.0);
        let delta_h = (1.0 - h) * s.cc * (2.0 - s.cc);
        let weight_sum: f64 = s.weights.iter().sum();
        self.cov *= 1.0 + s.c1 * delta_h - s.c1 - s.cmu * weight_sum;
        self.cov.ger(s.c1, &self.pc, &self.pc, 1.0);
        for (k, &i) in order.iter().enumerate() {
            let y = &self.pending[i];
            let mut w = s.weights[k];
            if w < 0.0 {
                let norm2 = if have_z {
                    self.pending_z[i].norm_squared()
                } else {
                    whiten(&self.b, &self.d, y).norm_squared()
                };
                w *= nf / norm2.max(1e-300);
            }
            if w != 0.0 {
                self.cov.ger(s.cmu * w, y, y, 1.0);
            }
        }
        if s.covariance == Covariance::Diagonal {
            self.cov = DMatrix::from_diagonal(&self.cov.diagonal());
        }
        self.sigma *= ((s.cs / s.damps) * (ps_norm / s.chi_n - 1.0)).exp();
        self.generation += 1;
        self.evaluations += scores.len() as u64;
        self.pending.clear();
        self.pending_z.clear();
        // The lazy gap of pycma (`lazy_gap_evals` 0.5): decompose C again once
        // 0.5·λ/((c1 + cμ)·n) evaluations have passed since the last time.
        if s.covariance == Covariance::Diagonal
            || (self.evaluations - self.eigen_evaluations) as f64
                > 0.5 * s.lambda as f64 / (s.c1 + s.cmu) / nf
        {
            self.update_eigen();
        }
        Ok(())
    }

    fn update_eigen(&mut self) {
        self.eigen_evaluations = self.evaluations;
        if self.strategy.covariance == Covariance::Diagonal {
            self.d = self.cov.diagonal().map(|v| v.max(1e-300).sqrt());
            return;
        }
        let sym = (&self.cov + self.cov.transpose()) * 0.5;
        let eig = SymmetricEigen::new(sym.clone());
        self.cov = sym;
        self.b = eig.eigenvectors;
        self.d = eig.eigenvalues.map(|v| v.max(1e-300).sqrt());
    }

    /// Standard deviation of every coordinate of the sampling distribution, σ·√C_ii (0 for
    /// locked coordinates).
    pub fn stds(&self) -> Vec<f64> {
        let mut out = vec![0.0; self.mean.len()];
        for (k, &i) in self.free.iter().enumerate() {
            out[i] = self.sigma * self.cov[(k, k)].max(0.0).sqrt();
        }
        out
    }

    /// Largest standard deviation of the sampling distribution, σ·max(D).
    pub fn max_std(&self) -> f64 {
        self.sigma * self.d.max()
    }
}

/// Result of [`minimize`].
#[derive(Debug, Clone, Serialize)]
pub struct MinimizeResult {
    /// Function evaluations used.
    pub evaluations: u64,
    /// Best value found.
    pub best: f64,
    /// Best point found.
    pub best_x: Vec<f64>,
    /// Whether `best` reached the target.
    pub success: bool,
    /// Restarts performed (IPOP).
    pub restarts: u32,
}

/// Minimises `f` from `x0` with step size `sigma0` until `best < target` or `budget` evaluations;
/// with `ipop`, a stalled run (σ·max(D) < 1e-12·σ0, no improvement of its best over
/// 100 + 100·n^1.5/λ generations, or 10 generations of equal scores) restarts from `x0` with
/// twice the population.
pub fn minimize(
    f: impl Fn(&[f64]) -> f64,
    x0: &[f64],
    sigma0: f64,
    budget: u64,
    target: f64,
    ipop: bool,
    seed: u64,
) -> MinimizeResult {
    let n = x0.len();
    let unbounded = (vec![f64::NEG_INFINITY; n], vec![f64::INFINITY; n]);
    let mut lambda = Strategy::new(n, None).lambda;
    let mut result = MinimizeResult {
        evaluations: 0,
        best: f64::INFINITY,
        best_x: x0.to_vec(),
        success: false,
        restarts: 0,
    };
    loop {
        let seed_k =
            seed.wrapping_add(u64::from(result.restarts).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut es = CmaEs::new(
            x0.to_vec(),
            &vec![sigma0; n],
            unbounded.0.clone(),
            unbounded.1.clone(),
            Some(lambda),
            seed_k,
        );
        let patience = 100 + (100.0 * (n as f64).powf(1.5) / lambda as f64) as u64;
        let (mut run_best, mut since_improvement, mut flat) = (f64::INFINITY, 0u64, 0u64);
        loop {
            let xs = es.ask();
            let scores: Vec<f64> = xs.iter().map(|x| f(x)).collect();
            es.tell(&scores)
                .expect("finite scores for the test functions");
            result.evaluations += scores.len() as u64;
            for (x, &v) in xs.iter().zip(&scores) {
                if v < result.best {
                    result.best = v;
                    result.best_x = x.clone();
                }
            }
            let gen_best = scores.iter().copied().fold(f64::INFINITY, f64::min);
            let gen_worst = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            flat = if gen_worst - gen_best <= 1e-12 * gen_best.abs().max(1.0) {
                flat + 1
            } else {
                0
            };
            if !run_best.is_finite() || gen_best < run_best - 1e-12 * run_best.abs() {
                run_best = gen_best;
                since_improvement = 0;
            } else {
                since_improvement += 1;
            }
            if result.best < target {
                result.success = true;
                return result;
            }
            if result.evaluations >= budget {
                return result;
            }
            if es.max_std() < 1e-12 * sigma0 || since_improvement > patience || flat >= 10 {
                break;
            }
        }
        if !ipop {
            return result;
        }
        result.restarts += 1;
        lambda *= 2;
    }
}
