//! scratch
pub mod score;
pub mod view;
