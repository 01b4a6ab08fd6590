//! Simulation for the camera-selection framework (paper, section II): the
//! procedural digital actor walking on a treadmill ([`actor`]).

pub mod actor;
