//! The loss-curve figure (like the paper's Fig. 5): training losses per
//! step (smoothed) and validation losses, on a log scale.

use super::{TrainError, io_err};
use crate::core::figure::register_font;
use plotters::prelude::*;
use std::path::Path;

struct Series {
    train_total: Vec<(f64, f64)>,
    train_s: Vec<(f64, f64)>,
    val_total: Vec<(f64, f64)>,
    val_s: Vec<(f64, f64)>,
}

fn read(csv: &Path) -> Result<Series, TrainError> {
    let text = std::fs::read_to_string(csv).map_err(io_err(csv))?;
    let mut s = Series { train_total: vec![], train_s: vec![], val_total: vec![], val_s: vec![] };
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 7 {
            continue;
        }
        let num = |i: usize| f[i].parse::<f64>().ok().filter(|v| v.is_finite() && *v > 0.0);
        let step = f[0].parse::<f64>().unwrap_or(0.0);
        let (Some(ls), Some(total)) = (num(3), num(6)) else { continue };
        match f[2] {
            "train" => {
                s.train_s.push((step, ls));
                s.train_total.push((step, total));
            }
            "validation" => {
                s.val_s.push((step, ls));
                s.val_total.push((step, total));
            }
            _ => {}
        }
    }
    Ok(s)
}

/// Exponential moving average over a window of about `n` points.
fn smooth(v: &[(f64, f64)], n: usize) -> Vec<(f64, f64)> {
    let a = 2.0 / (n.max(1) as f64 + 1.0);
    let mut acc = None;
    v.iter()
        .map(|&(x, y)| {
            let m = acc.map_or(y, |m: f64| m + a * (y - m));
            acc = Some(m);
            (x, m)
        })
        .collect()
}

/// Draws `csv` (the run's `losses.csv`) into `png`.
pub fn loss_curve_png(csv: &Path, png: &Path, title: &str) -> Result<(), TrainError> {
    register_font();
    let s = read(csv)?;
    let (w, h) = (960u32, 540u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let plot_err = |e: String| TrainError::Plot { path: png.to_path_buf(), message: e };
    let draw_err = |e: Box<dyn std::error::Error + Send + Sync>| TrainError::Drawing {
        path: png.to_path_buf(),
        cause: e,
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(e.into()))?;
        let all: Vec<&(f64, f64)> =
            s.train_total.iter().chain(&s.train_s).chain(&s.val_total).chain(&s.val_s).collect();
        let x_max = all.iter().map(|p| p.0).fold(1.0, f64::max);
        let y_min = all.iter().map(|p| p.1).fold(f64::INFINITY, f64::min).min(1.0) * 0.8;
        let y_max = all.iter().map(|p| p.1).fold(0.0, f64::max).max(y_min * 10.0) * 1.25;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("{title}: losses"), ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x_max, (y_min..y_max).log_scale())
            .map_err(|e| draw_err(e.into()))?;
        chart
            .configure_mesh()
            .x_desc("training step")
            .y_desc("MSE")
            .y_labels(8)
            .light_line_style(RGBColor(240, 240, 240))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.1e}"))
            .draw()
            .map_err(|e| draw_err(e.into()))?;
        let window = (s.train_s.len() / 50).clamp(1, 200);
        let lines = [
            ("train total (smoothed)", smooth(&s.train_total, window), RGBColor(120, 160, 230), 1),
            ("train loss_s (smoothed)", smooth(&s.train_s, window), RGBColor(30, 80, 200), 2),
            ("validation total", s.val_total.clone(), RGBColor(240, 160, 90), 1),
            ("validation loss_s", s.val_s.clone(), RGBColor(210, 70, 20), 2),
        ];
        for (label, pts, colour, width) in lines {
            if pts.is_empty() {
                continue;
            }
            if label.starts_with("validation") {
                // Few points: mark each one.
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                    .map_err(|e| draw_err(e.into()))?;
            }
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(width)))
                .map_err(|e| draw_err(e.into()))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| draw_err(e.into()))?;
        root.present().map_err(|e| draw_err(e.into()))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| plot_err("bad buffer".into()))?;
    let tmp = png.with_extension("png.tmp");
    img.save_with_format(&tmp, image::ImageFormat::Png).map_err(|e| draw_err(e.into()))?;
    std::fs::rename(&tmp, png).map_err(io_err(png))
}
