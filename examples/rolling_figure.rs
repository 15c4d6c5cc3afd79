//! The rolling-resistance figure (`docs/physics.md`): how far a cucumber
//! round set on its edge and pushed at 0.2 m/s rolls, and how long a half
//! cylinder tipped onto its side rocks, for several rolling resistances,
//! with the data sets' physics (120 Hz, the default tessellation).
//!
//! ```sh
//! cargo run --release --example rolling_figure -- assets/figures/rolling_resistance.png
//! ```

use glam::{DVec3, Quat, Vec3};
use mandoline::core::mesh::{Mesh, Shape, Tessellation};
use mandoline::core::scene::PhysicsSpec;
use mandoline::engine::fragment::{Fragment, FragmentId, Lineage, Pose, Velocity};
use mandoline::engine::physics::{Physics, Resistance};
use mandoline::rapier::prelude::*;
use plotters::prelude::*;
use std::sync::Arc;

const DT: f64 = 1.0 / 120.0;
const SECONDS: f64 = 4.0;
const MU: [f32; 6] = [0.0, 0.0062, 0.024, 0.05, 0.1, 0.3];

fn fragment(mesh: Mesh) -> Fragment {
    let volume = mesh.volume();
    Fragment {
        id: FragmentId(1),
        mesh: Arc::new(mesh),
        volume,
        lineage: Lineage { parent: None, cut: None, ingredient: 0 },
    }
}

fn board() -> Physics {
    let spec = PhysicsSpec { dt: DT, sleep_time: 0.15, ..PhysicsSpec::default() };
    let mut physics = Physics::new(spec);
    physics.world.insert(
        RigidBodyBuilder::fixed().translation(Vec3::new(0.0, 0.0, -0.05)),
        ColliderBuilder::cuboid(2.0, 2.0, 0.05).friction(spec.friction as f32),
    );
    physics
}

/// A cucumber round (8 mm thick, 16 mm radius) on its edge, pushed along
/// y at 0.2 m/s: (time s, distance travelled mm) each step.
fn round(mu: f32) -> Vec<(f64, f64)> {
    let mesh =
        Shape::Cylinder { length: 0.008, radius: 0.016 }.mesh_with(Tessellation::default()).expect("a round");
    let mut physics = board();
    let body = physics
        .add_fragment(
            &fragment(mesh),
            &Pose { translation: Vec3::new(0.0, 0.0, 0.016 + 1e-4), rotation: Quat::IDENTITY },
            &Velocity { linear: Vec3::new(0.0, 0.2, 0.0), angular: Vec3::ZERO },
            Resistance { rolling: mu, spinning: mu },
        )
        .expect("a hull")
        .body;
    let start = physics.world.bodies[body].translation();
    let mut out = vec![(0.0, 0.0)];
    for k in 1..=(SECONDS / DT) as usize {
        physics.step();
        let p = physics.world.bodies[body].translation();
        out.push((k as f64 * DT, f64::from((p - start).truncate().length()) * 1e3));
    }
    out
}

/// A half cylinder (radius 16 mm, 40 mm long, axis along x) resting on its
/// round side, tipped 0.4 rad and let go: (time s, tilt of its flat face mrad).
fn half_cylinder(mu: f32) -> Vec<(f64, f64)> {
    let full = Shape::Cylinder { length: 0.04, radius: 0.016 }
        .mesh_with(Tessellation::default())
        .expect("a cylinder");
    // The half below z = 0 (flat face up), recentred on its bounding box.
    let mut points: Vec<DVec3> = full.positions.iter().copied().filter(|p| p.z <= 1e-9).collect();
    points.iter_mut().for_each(|p| p.z += 0.008);
    let mesh = Mesh { positions: points, triangles: vec![], tags: vec![] };
    let mut physics = board();
    let tip = Quat::from_rotation_x(0.4);
    // Its lowest point at the board: the round side's centre of curvature
    // (z = 8 mm in the mesh frame) sits 16 mm up.
    let centre = Vec3::new(0.0, 0.0, 0.016 + 1e-4) - tip * Vec3::new(0.0, 0.0, 0.008);
    let body = physics
        .add_fragment(
            &fragment(mesh),
            &Pose { translation: centre, rotation: tip },
            &Velocity::default(),
            Resistance { rolling: mu, spinning: mu },
        )
        .expect("a hull")
        .body;
    let mut out = vec![(0.0, -400.0)];
    for k in 1..=(SECONDS / DT) as usize {
        physics.step();
        let up = physics.world.bodies[body].rotation() * Vec3::Z;
        let tilt = up.y.atan2(up.z);
        out.push((k as f64 * DT, f64::from(tilt) * 1e3));
    }
    out
}

/// The first time after which the series stays within `band` of its last value.
fn settled_at(series: &[(f64, f64)], band: f64) -> f64 {
    let last = series.last().map_or(0.0, |p| p.1);
    series.iter().rev().find(|p| (p.1 - last).abs() > band).map_or(0.0, |p| p.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args().nth(1).unwrap_or_else(|| "out/rolling_resistance.png".into());
    let bytes: &'static [u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| "font")?;
    let rounds: Vec<_> = MU.iter().map(|&m| round(m)).collect();
    let halves: Vec<_> = MU.iter().map(|&m| half_cylinder(m)).collect();
    println!("| mu_r | round: rolled (mm) | round: at rest after (s) | half cylinder: rocks for (s) |");
    println!("| --- | --- | --- | --- |");
    for (k, mu) in MU.iter().enumerate() {
        let rolled = rounds[k].last().map_or(0.0, |p| p.1);
        println!(
            "| {mu} | {rolled:.1} | {:.2} | {:.2} |",
            settled_at(&rounds[k], 0.1),
            settled_at(&halves[k], 5.0)
        );
    }
    if let Some(dir) = std::path::Path::new(&out).parent() {
        std::fs::create_dir_all(dir)?;
    }
    let (w, h) = (1200u32, 480u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (left, right) = root.split_horizontally(600);
        let colour = |k: usize| Palette99::pick(k * 2 + 1).to_rgba();
        let max_d = rounds.iter().flat_map(|r| r.iter().map(|p| p.1)).fold(10.0, f64::max) * 1.05;
        let mut a = ChartBuilder::on(&left)
            .caption("cucumber round on its edge, pushed at 0.2 m/s", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..SECONDS, 0.0..max_d)?;
        a.configure_mesh().x_desc("time (s)").y_desc("distance rolled (mm)").draw()?;
        for (k, r) in rounds.iter().enumerate() {
            a.draw_series(LineSeries::new(r.iter().copied(), colour(k).stroke_width(2)))?
                .label(format!("mu_r = {}", MU[k]))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour(k).stroke_width(2)));
        }
        a.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .border_style(BLACK)
            .background_style(WHITE.mix(0.85))
            .draw()?;
        let mut b = ChartBuilder::on(&right)
            .caption("half cylinder tipped 0.4 rad and let go", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..SECONDS, -450.0..450.0)?;
        b.configure_mesh().x_desc("time (s)").y_desc("tilt of the flat face (mrad)").draw()?;
        for (k, h) in halves.iter().enumerate() {
            b.draw_series(LineSeries::new(h.iter().copied(), colour(k).stroke_width(2)))?
                .label(format!("mu_r = {}", MU[k]))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour(k).stroke_width(2)));
        }
        b.configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .border_style(BLACK)
            .background_style(WHITE.mix(0.85))
            .draw()?;
        root.present()?;
    }
    image::RgbImage::from_raw(w, h, buf).ok_or("bad buffer")?.save(&out)?;
    println!("wrote {out}");
    Ok(())
}
