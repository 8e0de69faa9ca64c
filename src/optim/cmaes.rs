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
    /// The last `ask`'s candidates, their unreflected steps y = (x − m)/σ and their
    /// standard-normal draws z (y = B·(D∘z), so that C^{-1/2}·y = B·z and ‖C^{-1/2}·y‖ = ‖z‖
    /// cost no solve), and how many of them await `tell` (0 once told). Buffers reused from
    /// generation to generation; a saved state is between generations and holds none of them.
    #[serde(skip)]
    candidates: Vec<Vec<f64>>,
    #[serde(skip)]
    steps: Vec<DVector<f64>>,
    #[serde(skip)]
    draws: Vec<DVector<f64>>,
    #[serde(skip)]
    asked: usize,
    /// Scratch of `tell`: the ranking and the weighted steps and draws.
    #[serde(skip)]
    order: Vec<usize>,
    #[serde(skip)]
    weighted_step: DVector<f64>,
    #[serde(skip)]
    weighted_draw: DVector<f64>,
    #[serde(skip)]
    whitened: DVector<f64>,
    /// Scratch of the covariance update: (λ + 1) × n factors of its rank-(λ + 1) term.
    #[serde(skip)]
    update_left: DMatrix<f64>,
    #[serde(skip)]
    update_right: DMatrix<f64>,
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

/// Whether a serialised random state holds only zeros.
fn rng_is_zero(v: &serde_json::Value) -> bool {
    match v {
        serde_json::Value::Number(n) => n.as_u64() == Some(0),
        serde_json::Value::Array(a) => a.iter().all(rng_is_zero),
        serde_json::Value::Object(o) => o.values().all(rng_is_zero),
        _ => false,
    }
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
            candidates: Vec::new(),
            steps: Vec::new(),
            draws: Vec::new(),
            asked: 0,
            order: Vec::new(),
            weighted_step: DVector::zeros(0),
            weighted_draw: DVector::zeros(0),
            whitened: DVector::zeros(0),
            update_left: DMatrix::zeros(0, 0),
            update_right: DMatrix::zeros(0, 0),
        }
    }

    /// The same start with covariance model `covariance` (`new` gives `Full`).
    pub fn with_covariance(mut self, covariance: Covariance) -> Self {
        self.strategy =
            Strategy::with_covariance(self.dim().max(1), Some(self.strategy.lambda), covariance);
        self
    }

    /// Checks that a state read back from a file fits together for `n` parameters: the indices,
    /// sizes, strategy constants, step size and random state, so that `ask` and `tell` can run
    /// on it.
    pub fn validate(&self, n: usize) -> Result<(), String> {
        let s = &self.strategy;
        if self.mean.len() != n || self.lower.len() != n || self.upper.len() != n {
            return Err(format!("mean and bounds must have {n} values"));
        }
        if !self.free.windows(2).all(|w| w[0] < w[1]) || self.free.last().is_some_and(|&i| i >= n) {
            return Err(format!("free indices must increase and stay below {n}"));
        }
        let m = self.free.len();
        if !(2..=crate::scenario::MAX_POPULATION).contains(&s.lambda)
            || s.mu == 0
            || s.mu > s.lambda
        {
            return Err(format!("population {} with μ {}", s.lambda, s.mu));
        }
        if s.weights.len() != s.lambda {
            return Err(format!(
                "{} weights for a population of {}",
                s.weights.len(),
                s.lambda
            ));
        }
        let sizes = [
            (self.cov.nrows(), self.cov.ncols()),
            (self.b.nrows(), self.b.ncols()),
            (self.d.len(), m),
            (self.pc.len(), m),
            (self.ps.len(), m),
        ];
        if sizes[0] != (m, m) || sizes[1] != (m, m) || sizes[2..].iter().any(|&(a, b)| a != b) {
            return Err(format!(
                "covariance, eigenvectors or paths not sized for {m} free parameters"
            ));
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(format!("step size σ = {:?}", self.sigma));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(self.mean.as_slice())
            && finite(self.cov.as_slice())
            && finite(self.b.as_slice())
            && finite(self.pc.as_slice())
            && finite(self.ps.as_slice())
            && finite(&s.weights)
            && self.d.iter().all(|&x| x.is_finite() && x > 0.0))
        {
            return Err("a non-finite mean, covariance or path, or a non-positive scale".into());
        }
        if self
            .lower
            .iter()
            .zip(self.upper.iter())
            .any(|(lo, hi)| lo.is_nan() || hi.is_nan() || lo > hi)
        {
            return Err("a lower bound above its upper bound".into());
        }
        let rng = serde_json::to_value(&self.rng).map_err(|e| e.to_string())?;
        if rng_is_zero(&rng) {
            return Err(
                "the random generator's state is all zero (it would draw zeros for ever)".into(),
            );
        }
        Ok(())
    }

    /// Number of searched (unlocked) coordinates.
    pub fn dim(&self) -> usize {
        self.free.len()
    }

    /// Sizes the reused buffers of `ask` and `tell` (only the first generation after a start or
    /// a resume allocates).
    fn size_buffers(&mut self) {
        let (n, lambda, full) = (self.dim(), self.strategy.lambda, self.mean.len());
        if self.steps.len() != lambda || self.weighted_step.len() != n {
            self.candidates = vec![vec![0.0; full]; lambda];
            self.steps = vec![DVector::zeros(n); lambda];
            self.draws = vec![DVector::zeros(n); lambda];
            self.order = Vec::with_capacity(lambda);
            self.weighted_step = DVector::zeros(n);
            self.weighted_draw = DVector::zeros(n);
            self.whitened = DVector::zeros(n);
            self.update_left = DMatrix::zeros(lambda + 1, n);
            self.update_right = DMatrix::zeros(lambda + 1, n);
        }
    }

    /// Samples λ candidates, reflected into the bounds: y = B·(D∘z), z standard normal (n² per
    /// candidate; B and D change only at the lazy eigendecomposition). Allocates nothing after
    /// the first generation.
    pub fn ask(&mut self) -> &[Vec<f64>] {
        self.size_buffers();
        for j in 0..self.strategy.lambda {
            let z = &mut self.draws[j];
            for v in z.iter_mut() {
                *v = self.rng.sample::<f64, _>(StandardNormal);
            }
            // D∘z, kept in the weighted-draw scratch until `tell` needs it.
            self.weighted_draw.copy_from(z);
            self.weighted_draw.component_mul_assign(&self.d);
            let y = &mut self.steps[j];
            y.gemv(1.0, &self.b, &self.weighted_draw, 0.0);
            let x = &mut self.candidates[j];
            x.copy_from_slice(self.mean.as_slice());
            for (k, &i) in self.free.iter().enumerate() {
                x[i] = reflect(
                    self.mean[i] + self.sigma * y[k],
                    self.lower[i],
                    self.upper[i],
                );
            }
        }
        self.asked = self.strategy.lambda;
        &self.candidates
    }

    /// The last `ask`'s candidates (also after its `tell`; empty before the first `ask`).
    pub fn candidates(&self) -> &[Vec<f64>] {
        &self.candidates
    }

    /// Updates the distribution from the scores (lower is better) of the last `ask`. Every
    /// product is a matrix–vector or rank-one update (n² each); C^{-1/2}·y is B·z from the kept
    /// draws. Allocates nothing except in the lazy eigendecomposition.
    pub fn tell(&mut self, scores: &[f64]) -> Result<(), TellError> {
        if self.asked == 0 || scores.len() != self.asked {
            return Err(TellError::Count {
                asked: self.asked,
                told: scores.len(),
            });
        }
        if let Some(index) = scores.iter().position(|v| !v.is_finite()) {
            return Err(TellError::NonFinite { index });
        }
        let n = self.dim();
        let nf = n as f64;
        let s = &self.strategy;
        self.order.clear();
        self.order.extend(0..scores.len());
        // A total order (ties by index), so the unstable sort gives the stable order, in place.
        self.order
            .sort_unstable_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
        // B and D are those of the `ask` (the eigendecomposition waits for the end of `tell`), so
        // C^{-1/2}·y = B·z for each step.
        self.weighted_step.fill(0.0);
        self.weighted_draw.fill(0.0);
        for (k, &i) in self.order.iter().take(s.mu).enumerate() {
            self.weighted_step.axpy(s.weights[k], &self.steps[i], 1.0);
            self.weighted_draw.axpy(s.weights[k], &self.draws[i], 1.0);
        }
        for (k, &i) in self.free.iter().enumerate() {
            self.mean[i] += self.sigma * self.weighted_step[k];
        }
        self.whitened.gemv(1.0, &self.b, &self.weighted_draw, 0.0);
        self.ps *= 1.0 - s.cs;
        self.ps
            .axpy((s.cs * (2.0 - s.cs) * s.mueff).sqrt(), &self.whitened, 1.0);
        let ps_norm = self.ps.norm();
        let g = self.generation as f64 + 1.0;
        let h_sigma = ps_norm / (1.0 - (1.0 - s.cs).powf(2.0 * g)).sqrt()
            < (1.4 + 2.0 / (nf + 1.0)) * s.chi_n;
        let h = if h_sigma { 1.0 } else { 0.0 };
        self.pc *= 1.0 - s.cc;
        self.pc.axpy(
            h * (s.cc * (2.0 - s.cc) * s.mueff).sqrt(),
            &self.weighted_step,
            1.0,
        );
        let delta_h = (1.0 - h) * s.cc * (2.0 - s.cc);
        let weight_sum: f64 = s.weights.iter().sum();
        // C ← (1 + c1·δh − c1 − cμ·Σw)·C + c1·pc·pcᵀ + cμ·Σ w_k·y_k·y_kᵀ as one product
        // Lᵀ·R (rows of L: c1·pc, cμ·w_k·y_k; rows of R: pc, y_k): a single pass over C.
        for c in 0..n {
            self.update_left[(0, c)] = s.c1 * self.pc[c];
            self.update_right[(0, c)] = self.pc[c];
        }
        for (k, &i) in self.order.iter().enumerate() {
            let y = &self.steps[i];
            let mut w = s.weights[k];
            if w < 0.0 {
                w *= nf / self.draws[i].norm_squared().max(1e-300);
            }
            for c in 0..n {
                self.update_left[(k + 1, c)] = s.cmu * w * y[c];
                self.update_right[(k + 1, c)] = y[c];
            }
        }
        self.cov.gemm_tr(
            1.0,
            &self.update_left,
            &self.update_right,
            1.0 + s.c1 * delta_h - s.c1 - s.cmu * weight_sum,
        );
        let diagonal = s.covariance == Covariance::Diagonal;
        if diagonal {
            for c in 0..n {
                for r in 0..n {
                    if r != c {
                        self.cov[(r, c)] = 0.0;
                    }
                }
            }
        }
        let (cs, damps, chi_n, lambda) = (s.cs, s.damps, s.chi_n, s.lambda);
        let lazy_gap = 0.5 * lambda as f64 / (s.c1 + s.cmu) / nf;
        self.sigma *= ((cs / damps) * (ps_norm / chi_n - 1.0)).exp();
        self.generation += 1;
        self.evaluations += scores.len() as u64;
        self.asked = 0;
        // The lazy gap of pycma (`lazy_gap_evals` 0.5): decompose C again once
        // 0.5·λ/((c1 + cμ)·n) evaluations have passed since the last time.
        if diagonal || self.evaluations.saturating_sub(self.eigen_evaluations) as f64 > lazy_gap {
            self.update_eigen();
        }
        Ok(())
    }

    fn update_eigen(&mut self) {
        self.eigen_evaluations = self.evaluations;
        if self.strategy.covariance == Covariance::Diagonal {
            for (i, d) in self.d.iter_mut().enumerate() {
                *d = self.cov[(i, i)].max(1e-300).sqrt();
            }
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
            let scores: Vec<f64> = es.ask().iter().map(|x| f(x)).collect();
            es.tell(&scores)
                .expect("finite scores for the test functions");
            result.evaluations += scores.len() as u64;
            for (x, &v) in es.candidates().iter().zip(&scores) {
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
