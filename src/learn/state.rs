//! States as the networks see them (channel-major `[4, h, w]`: R, G, B in
//! `[0, 1]`, then normalised depth): how far apart two are, and how they
//! are drawn in figures.

use crate::engine::render::images::turbo;
use image::{Rgb, RgbImage};

/// Mean squared difference of two flat states.
pub fn mse(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>() / a.len().max(1) as f64
}

/// One state as a tile: RGB above colourised depth.
pub fn tile(state: &[f32], h: usize, w: usize) -> RgbImage {
    let plane = h * w;
    let mut img = RgbImage::new(w as u32, 2 * h as u32);
    for i in 0..h {
        for j in 0..w {
            let p = i * w + j;
            let c = |ch: usize| (state[ch * plane + p].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            img.put_pixel(j as u32, i as u32, Rgb([c(0), c(1), c(2)]));
            // Near is red, far blue; the depth channel is already in [0, 1].
            img.put_pixel(j as u32, (h + i) as u32, Rgb(turbo(1.0 - state[3 * plane + p] * 2.0)));
        }
    }
    img
}

/// One row of states, each RGB above depth, under `names`.
pub fn state_row_figure(states: &[&[f32]], names: &[&str], h: usize, w: usize) -> RgbImage {
    state_grid_figure(&[states.to_vec()], names, h, w)
}

/// Rows of states, each RGB above depth, under one line of column `names`;
/// a row shorter than the others leaves its last cells blank.
pub fn state_grid_figure(rows: &[Vec<&[f32]>], names: &[&str], h: usize, w: usize) -> RgbImage {
    let scale = (256 / w).max(1) as u32;
    let (tw, th) = (w as u32 * scale, 2 * h as u32 * scale);
    let (pad, head) = (6u32, 28u32);
    let n = rows.iter().map(Vec::len).max().unwrap_or(0).max(names.len()) as u32;
    let mut fig = RgbImage::from_pixel(
        n * (tw + pad) + pad,
        head + rows.len() as u32 * (th + pad) + pad,
        Rgb([255; 3]),
    );
    for (r, states) in rows.iter().enumerate() {
        for (c, s) in states.iter().enumerate() {
            let t = image::imageops::resize(&tile(s, h, w), tw, th, image::imageops::FilterType::Nearest);
            let (x, y) = (pad + c as u32 * (tw + pad), head + r as u32 * (th + pad));
            image::imageops::overlay(&mut fig, &t, x as i64, y as i64);
        }
    }
    draw_headings(&mut fig, names, tw + pad, pad);
    fig
}

/// Writes column `names` along the top of `fig`, one every `step` pixels
/// after `pad`, in the bundled font.
pub fn draw_headings(fig: &mut RgbImage, names: &[&str], step: u32, pad: u32) {
    use plotters::prelude::*;
    crate::core::figure::register_font();
    let (w, h) = fig.dimensions();
    let root = BitMapBackend::with_buffer(fig.as_mut(), (w, h)).into_drawing_area();
    for (i, name) in names.iter().enumerate() {
        let style = ("sans-serif", 20).into_font().color(&BLACK);
        let _ = root.draw_text(name, &style, ((pad + i as u32 * step + 4) as i32, 4));
    }
    let _ = root.present();
}
