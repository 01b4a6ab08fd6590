//! Simulation for the camera-selection framework (paper, section II): the
//! procedural digital actor walking on a treadmill ([`actor`]), the candidate
//! camera grid ([`grid`]), the SYNTHETIC reconstruction error model
//! ([`recon`]) and the score simulation ([`simulate`]).

pub mod actor;
pub mod grid;
pub mod recon;
pub mod repair;
pub mod score;
pub mod simulate;
pub mod synthetic;
