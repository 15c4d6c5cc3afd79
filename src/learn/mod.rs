//! Learning: the networks (config, layers, losses), frames turned into
//! state tensors, model loading, and training. It imports [`crate::core`]
//! and [`crate::engine`] only.

pub mod model;
pub mod plugin;
pub mod state;
pub mod train;
