//! Our CMA-ES against the tutorial's constants and the reference implementation's budgets.

use sts_opt::optim::cmaes::{CmaEs, Covariance, Strategy, TellError, minimize};
use sts_opt::optim::testfns::{by_name, uniform_start};

#[test]
fn strategy_constants_for_n_10() {
    let s = Strategy::new(10, None);
    assert_eq!((s.lambda, s.mu), (10, 5));
    // Values printed by pycma 4 (`es.sp`) for n = 10, which follows the tutorial for these.
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    assert!(close(s.mueff, 3.1672992814107017), "{}", s.mueff);
    assert!(close(s.cc, 0.29499038303562225), "{}", s.cc);
    assert!(close(s.c1, 0.015283824524751714), "{}", s.c1);
    assert!(close(s.cmu, 0.02355177665041747), "{}", s.cmu);
    let pycma = [
        0.45627264690340597,
        0.2707530970017852,
        0.16223111715866978,
        0.08523354710016448,
        0.025509591835974777,
        -0.08001260758087224,
        -0.22176416099914653,
        -0.34455494178482093,
        -0.45286408637842196,
        -0.5497499176973853,
    ];
    for (a, b) in s.weights.iter().zip(pycma) {
        assert!(close(*a, b), "weight {a} vs {b}");
    }
    // Tutorial c_σ = (μeff + 2)/(n + μeff + 5) and d_σ = 1 + 2·max(0, √((μeff−1)/(n+1)) − 1) + c_σ
    // (pycma 4 uses a different c_σ, so these are checked against the formulas).
    let cs = (3.1672992814107017 + 2.0) / (10.0 + 3.1672992814107017 + 5.0);
    assert!(close(s.cs, cs) && close(s.damps, 1.0 + cs));
    assert!(close(
        s.chi_n,
        10f64.sqrt() * (1.0 - 1.0 / 40.0 + 1.0 / 2100.0)
    ));
    assert_eq!(
        Strategy::new(40, None).lambda,
        4 + (3.0 * 40f64.ln()).floor() as usize
    );
}

fn evaluations_to_target(function: &str, seeds: u64) -> Vec<u64> {
    let f = by_name(function).unwrap();
    (1..=seeds)
        .map(|seed| {
            let r = minimize(f, &uniform_start(10, seed), 2.0, 20_000, 1e-8, false, seed);
            assert!(
                r.success,
                "{function} seed {seed}: best {} after {}",
                r.best, r.evaluations
            );
            r.evaluations
        })
        .collect()
}

fn median(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v[v.len() / 2]
}

#[test]
fn sphere_ellipsoid_and_rosenbrock_reach_1e_8_in_10_d() {
    // pycma 4 (active CMA) medians over 10 seeds from the same protocol: sphere 1470,
    // ellipsoid 3970, Rosenbrock 5310 evaluations. Allow 20 % more.
    for (function, reference) in [
        ("sphere", 1470.0),
        ("ellipsoid", 3970.0),
        ("rosenbrock", 5310.0),
    ] {
        let m = median(evaluations_to_target(function, 7)) as f64;
        eprintln!("{function}: median {m} evaluations (pycma {reference})");
        assert!(
            m <= 1.2 * reference,
            "{function}: median {m} evaluations vs pycma {reference}"
        );
    }
}

#[test]
fn ipop_restarts_solve_rastrigin() {
    let f = by_name("rastrigin").unwrap();
    let plain = minimize(f, &uniform_start(10, 3), 2.0, 200_000, 1e-8, false, 3);
    let ipop = minimize(f, &uniform_start(10, 3), 2.0, 400_000, 1e-8, true, 3);
    assert!(
        !plain.success,
        "plain CMA-ES should stall in a local minimum (best {})",
        plain.best
    );
    assert!(
        ipop.success && ipop.restarts > 0,
        "IPOP: best {} after {} restarts",
        ipop.best,
        ipop.restarts
    );
}

#[test]
fn a_resumed_state_continues_exactly() {
    let f = by_name("rosenbrock").unwrap();
    let run = |es: &mut CmaEs, generations: usize| {
        for _ in 0..generations {
            let xs = es.ask();
            let scores: Vec<f64> = xs.iter().map(|x| f(x)).collect();
            es.tell(&scores).unwrap();
        }
    };
    let new = || {
        CmaEs::new(
            vec![0.5; 8],
            &[0.3; 8],
            vec![-5.0; 8],
            vec![5.0; 8],
            None,
            42,
        )
    };
    let mut straight = new();
    run(&mut straight, 60);
    let mut first = new();
    run(&mut first, 25);
    let saved = serde_json::to_string(&first).unwrap();
    let mut resumed: CmaEs = serde_json::from_str(&saved).unwrap();
    run(&mut resumed, 35);
    assert_eq!(straight.sigma.to_bits(), resumed.sigma.to_bits());
    for (a, b) in straight.mean.iter().zip(resumed.mean.iter()) {
        assert_eq!(a.to_bits(), b.to_bits());
    }
    assert_eq!(straight.ask(), resumed.ask());
}

#[test]
fn candidates_respect_bounds_and_bad_scores_are_refused() {
    let mut es = CmaEs::new(
        vec![0.9, 0.0],
        &[1.0, 1.0],
        vec![0.0, -0.1],
        vec![1.0, 0.1],
        Some(50),
        7,
    );
    for x in es.ask() {
        assert!(
            (0.0..=1.0).contains(&x[0]) && (-0.1..=0.1).contains(&x[1]),
            "{x:?}"
        );
    }
    assert_eq!(
        es.tell(&[1.0]),
        Err(TellError::Count { asked: 50, told: 1 })
    );
    let mut scores = vec![1.0; 50];
    scores[3] = f64::NAN;
    assert_eq!(es.tell(&scores), Err(TellError::NonFinite { index: 3 }));
    scores[3] = 2.0;
    assert!(es.tell(&scores).is_ok());
}

#[test]
fn a_zero_std_locks_a_coordinate() {
    let f = by_name("sphere").unwrap();
    let mut es = CmaEs::new(
        vec![1.0, 1.0, 1.0],
        &[0.5, 0.0, 0.5],
        vec![-9.0; 3],
        vec![9.0; 3],
        None,
        1,
    );
    for _ in 0..50 {
        let xs = es.ask();
        assert!(xs.iter().all(|x| x[1] == 1.0));
        let scores: Vec<f64> = xs.iter().map(|x| f(x)).collect();
        es.tell(&scores).unwrap();
    }
}

/// Evaluations CMA-ES with `covariance` needs to bring `function` below 1e-8 in `n` dimensions
/// from a uniform start with σ0 = 2, or None within `budget`.
fn evaluations_with(
    covariance: Covariance,
    function: &str,
    n: usize,
    seed: u64,
    budget: u64,
) -> Option<u64> {
    let f = by_name(function).unwrap();
    let mut es = CmaEs::new(
        uniform_start(n, seed),
        &vec![2.0; n],
        vec![f64::NEG_INFINITY; n],
        vec![f64::INFINITY; n],
        None,
        seed,
    )
    .with_covariance(covariance);
    while es.evaluations < budget {
        let xs = es.ask();
        let scores: Vec<f64> = xs.iter().map(|x| f(x)).collect();
        es.tell(&scores).unwrap();
        if scores.iter().any(|&v| v < 1e-8) {
            assert!(
                covariance == Covariance::Full
                    || es
                        .cov
                        .iter()
                        .enumerate()
                        .all(|(k, &c)| k % (n + 1) == 0 || c == 0.0),
                "a diagonal covariance learnt a correlation"
            );
            return Some(es.evaluations);
        }
    }
    None
}

#[test]
fn a_diagonal_covariance_learns_separable_scales_faster() {
    let (n, full_rates) = (40, Strategy::new(40, None));
    let diagonal_rates = Strategy::with_covariance(n, None, Covariance::Diagonal);
    let factor = (n as f64 + 2.0) / 3.0;
    assert!((diagonal_rates.c1 - full_rates.c1 * factor).abs() < 1e-15);
    assert!((diagonal_rates.cmu - full_rates.cmu * factor).abs() < 1e-15);
    // 40-D ellipsoid, axis scales 1 to 1e3, to 1e-8. pycma 4.6 from uniform starts in [-4, 4],
    // σ0 = 2, 5 seeds: full 48 045-49 710 evaluations, `CMA_diagonal` 8 910-10 485; ours (median
    // of 3 seeds): full 48 255, diagonal 9 750.
    let counts = |covariance| {
        (1..=3)
            .map(|seed| {
                evaluations_with(covariance, "ellipsoid", n, seed, 100_000)
                    .unwrap_or_else(|| panic!("{covariance:?}, seed {seed}: no 1e-8"))
            })
            .collect::<Vec<_>>()
    };
    let (full, diagonal) = (
        median(counts(Covariance::Full)),
        median(counts(Covariance::Diagonal)),
    );
    assert!(
        diagonal * 3 < full && diagonal <= 12_000,
        "diagonal {diagonal} evaluations vs full {full}"
    );
}

/// `tell` before any `ask` (or twice after one) is refused, not a panic.
#[test]
fn tell_without_ask_is_refused() {
    let mut es = sts_opt::optim::cmaes::CmaEs::new(
        vec![0.0; 4],
        &[1.0; 4],
        vec![-5.0; 4],
        vec![5.0; 4],
        None,
        1,
    );
    assert!(es.tell(&[]).is_err());
    let n = es.ask().len();
    es.tell(&vec![1.0; n]).unwrap();
    assert!(es.tell(&vec![1.0; n]).is_err());
}
