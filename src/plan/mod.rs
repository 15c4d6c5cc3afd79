//! Planning: the algorithms over any batch loss (a network's or the
//! simulator's) and the driver of a scene's `PlanCut` steps. It imports
//! [`crate::core`], [`crate::engine`] and [`crate::learn`] only.

pub mod driver;
pub mod planner;
pub mod solve;
