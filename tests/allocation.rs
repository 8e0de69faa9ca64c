//! The fast step (`integration.dynamics: Crba`) allocates nothing: a counting global allocator
//! around 1 000 steps of the committed baseline rise on the baseline model's default step.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};
use sts_opt::model::Dynamics;
use sts_opt::params::ParFile;
use sts_opt::scenario::load_scenario;
use sts_opt::sim::Simulation;

/// The system allocator, counting every allocation and reallocation.
struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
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
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..1000 {
        sim.step(&mut controller).unwrap();
    }
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    eprintln!(
        "{allocations} allocations in 1000 steps ({:.2}–{:.2} s of the rise)",
        0.1,
        sim.state().time
    );
    assert_eq!(allocations, 0, "the step allocates");
}
