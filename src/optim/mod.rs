//! Optimisation: our own CMA-ES ([`cmaes`]) and the standard test functions ([`testfns`]).

pub mod cmaes;
pub mod run;
pub mod testfns;
