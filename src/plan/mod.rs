//! Planning: the algorithms over any batch loss (a network's or the
//! simulator's), the driver of a scene's `PlanCut` steps, and the planner
//! as a plugin of a host's schedule ([`plugin::PlannerPlugin`]). It imports
//! [`crate::core`], [`crate::engine`] and [`crate::learn`] only.

pub mod driver;
pub mod planner;
pub mod plugin;
pub mod solve;
