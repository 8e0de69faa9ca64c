//! sts-opt: predictive simulation of rising from a chair with a 3D musculoskeletal model, and
//! optimisation of passive prosthetic knee and ankle settings.
//!
//! Data flows one way: model files → [`model`] → [`sim`] (the skeleton on rapier's multibody, our dynamics, with [`muscle`] and
//! [`contact`]) driven by a [`controller`]; [`output`] records and writes what the simulation
//! produced; [`inspect`] and [`bench`](mod@bench) are read-only views for the command line.

pub mod analysis;
pub mod balance;
pub mod bench;
pub mod contact;
pub mod controller;
pub mod evaluate;
pub mod inspect;
pub mod model;
pub mod muscle;
pub mod objective;
pub mod optim;
pub mod osim;
pub mod output;
pub mod params;
pub mod reflex;
pub mod report;
pub mod robustness;
pub mod scenario;
pub mod sim;
pub mod stability;
pub mod svg;
pub mod sweep;
