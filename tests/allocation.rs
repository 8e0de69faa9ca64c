//! The fast step (`integration.dynamics: Crba`) allocates nothing: a counting global allocator
//! around 1 000 steps of the committed baseline rise on the baseline model's default step. Nor do
//! CMA-ES's `ask` and `tell`, except in the lazy eigendecomposition.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use sts_opt::model::Dynamics;
use sts_opt::optim::cmaes::CmaEs;
use sts_opt::params::ParFile;
use sts_opt::scenario::load_scenario;
use sts_opt::sim::Simulation;

/// The system allocator, counting every allocation and reallocation of each thread (the tests
/// run in parallel threads).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    ALLOCATIONS.with(|c| c.set(c.get() + 1));
}

/// Allocations of the calling thread so far.
fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_thousand_steps_of_a_rise_allocate_nothing() {
    let s = load_scenario(&common::path("scenarios/baseline.ron"), &[]).unwrap();
    assert_eq!(
        s.model.dynamics,
        Dynamics::Crba,
        "the baseline model's default is the fast step"
    );
    let par = common::path("results/baseline/best.par");
    let text = std::fs::read_to_string(&par).unwrap();
    let (x, missing) = s
        .params
        .values_from(&ParFile::parse(&text, "best.par").unwrap());
    assert!(missing.is_empty(), "{missing:?}");
    let mut controller = s.layout.bind(&s.model, &x);
    let mut sim = Simulation::new(s.model.clone());
    // Warm up past the first contacts, then count.
    for _ in 0..100 {
        sim.step(&mut controller).unwrap();
    }
    let before = allocations();
    for _ in 0..1000 {
        sim.step(&mut controller).unwrap();
    }
    let allocations = allocations() - before;
    eprintln!(
        "{allocations} allocations in 1000 steps ({:.2}–{:.2} s of the rise)",
        0.1,
        sim.state().time
    );
    assert_eq!(allocations, 0, "the step allocates");
}

/// Generations of a 100-D CMA-ES on the sphere: after the first (which sizes the buffers),
/// `ask` and `tell` allocate only in the generations whose `tell` decomposes C again.
#[test]
fn ask_and_tell_allocate_only_to_decompose_the_covariance() {
    let n = 100;
    let mut es = CmaEs::new(
        vec![1.0; n],
        &vec![0.3; n],
        vec![-5.0; n],
        vec![5.0; n],
        None,
        7,
    );
    let mut scores = vec![0.0; es.strategy.lambda];
    let (mut quiet, mut decompositions) = (0, 0);
    for generation in 0..60 {
        let decomposed_before = es.eigen_evaluations;
        let before = allocations();
        for (score, x) in scores.iter_mut().zip(es.ask()) {
            *score = x.iter().map(|v| v * v).sum();
        }
        es.tell(&scores).unwrap();
        let allocations = allocations() - before;
        if generation == 0 {
            continue;
        }
        if es.eigen_evaluations == decomposed_before {
            assert_eq!(allocations, 0, "generation {generation} allocates");
            quiet += 1;
        } else {
            decompositions += 1;
        }
    }
    eprintln!("{quiet} generations without allocation, {decompositions} decompositions");
    assert!(
        quiet >= 40 && decompositions >= 2,
        "{quiet} / {decompositions}"
    );
}
