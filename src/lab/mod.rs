//! The lab: evaluation of predictions and plans over data sets, and their
//! reports, and active learning (rounds of choosing which cuts to simulate
//! and training on them, [`active`]). It may import every other wing; only
//! the binary sits above it.

pub mod active;
pub mod eval;
pub mod exit;
pub mod generate;
pub mod negatives;
pub mod report;
pub mod run_scene;
