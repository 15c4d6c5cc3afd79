//! `mandoline SCENE`: the fragments table and the run's summary.

use crate::engine::run::RunReport;
use std::fmt;
use std::path::Path;

/// What a scene run prints: its fragments, cuts, volume and files.
#[derive(Clone, Copy, Debug)]
pub struct SceneSummary<'a> {
    /// The run.
    pub report: &'a RunReport,
    /// Wall time of the run, seconds.
    pub wall_seconds: f64,
    /// The final state's export.
    pub final_glb: &'a Path,
    /// The fragments table as CSV ([`fragments_csv`]).
    pub csv: &'a Path,
}

impl fmt::Display for SceneSummary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let report = self.report;
        fragments_table(f, report)?;
        writeln!(f)?;
        writeln!(
            f,
            "{} cut(s) split {} fragment(s) into {} piece(s); {} refused; {:.2} s simulated in {} steps ({:.2} s wall)",
            report.fragments.iter().filter_map(|f| f.cut).max().map_or(0, |c| c + 1),
            report.cuts.splits,
            report.cuts.pieces,
            report.cuts.refused.values().sum::<u32>(),
            report.clock.time,
            report.clock.steps,
            self.wall_seconds,
        )?;
        for (reason, n) in &report.cuts.refused {
            writeln!(f, "  refused ({reason}): {n}")?;
        }
        if report.health.depenetrations > 0 {
            writeln!(
                f,
                "pieces lifted back out of the board: {} time(s), deepest {:.2} mm (a solver error, corrected)",
                report.health.depenetrations,
                report.health.deepest_penetration * 1e3
            )?;
        }
        let drift = (report.final_volume() - report.initial_volume) / report.initial_volume;
        writeln!(
            f,
            "volume: {:.3} cm^3 at start, {:.3} cm^3 at end (relative change {drift:.1e})",
            report.initial_volume * 1e6,
            report.final_volume() * 1e6
        )?;
        for p in report.exports.iter().map(|p| p.as_path()).chain([self.final_glb, self.csv]) {
            writeln!(f, "wrote {}", p.display())?;
        }
        if let Some(r) = &report.renderer {
            writeln!(f, "captured {} image file(s) with {r}", report.captures.len())?;
        }
        Ok(())
    }
}

/// The final fragments, one row each.
fn fragments_table(f: &mut fmt::Formatter<'_>, report: &RunReport) -> fmt::Result {
    writeln!(f, "scene {}: {} fragment(s)", report.scene, report.fragments.len())?;
    writeln!(
        f,
        "{:>4} {:>6} {:>4} {:<12} {:>10} {:>8} {:>8} {:>8}  on board",
        "id", "parent", "cut", "ingredient", "volume cm3", "x m", "y m", "z m"
    )?;
    for fr in &report.fragments {
        writeln!(
            f,
            "{:>4} {:>6} {:>4} {:<12} {:>10.3} {:>8.4} {:>8.4} {:>8.4}  {}",
            fr.id.0,
            fr.parent.map_or("-".to_string(), |p| p.0.to_string()),
            fr.cut.map_or("-".to_string(), |c| c.to_string()),
            fr.ingredient,
            fr.volume * 1e6,
            fr.centroid.x,
            fr.centroid.y,
            fr.centroid.z,
            if fr.on_board { "yes" } else { "NO" },
        )?;
    }
    Ok(())
}

/// The physics faults of a run (printed to stderr; the run exits 4).
#[derive(Clone, Copy, Debug)]
pub struct PhysicsFaults<'a>(pub &'a RunReport);

impl fmt::Display for PhysicsFaults<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "physics faults:")?;
        for n in &self.0.health.notes {
            writeln!(f, "  {n}")?;
        }
        Ok(())
    }
}

/// The final fragments as CSV (`fragments.csv`).
pub fn fragments_csv(report: &RunReport) -> String {
    let mut s = String::from("id,parent,cut,ingredient,volume_m3,x_m,y_m,z_m,on_board\n");
    for f in &report.fragments {
        s.push_str(&format!(
            "{},{},{},{},{:e},{},{},{},{}\n",
            f.id.0,
            f.parent.map_or(String::new(), |p| p.0.to_string()),
            f.cut.map_or(String::new(), |c| c.to_string()),
            f.ingredient,
            f.volume,
            f.centroid.x,
            f.centroid.y,
            f.centroid.z,
            f.on_board
        ));
    }
    s
}
