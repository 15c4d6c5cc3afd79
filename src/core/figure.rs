//! What every figure shares: the bundled font, registered once with
//! plotters. Training's loss curves and evaluation's figures both use it,
//! without either reaching into the other.

use plotters::style::FontStyle;
use std::sync::Once;

static FONT: Once = Once::new();

/// Registers the bundled DejaVu Sans as plotters' "sans-serif" (pure Rust,
/// so figures need no system fonts).
pub(crate) fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
        if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_err() {
            tracing::warn!("the bundled font did not load; figure labels will be missing");
        }
    });
}
