//! The what-if service: one world, brought to the state a question starts
//! from, copied once, and put back before each branch, so that every
//! branch (a cut, or a sequence of cuts) costs its own simulation alone and
//! gives the same bytes as a fresh replay would.
//!
//! It serves everything that asks "what would this cut do": data-set
//! replays (`resimulate` for negatives and distractors, sim-cem over a
//! sample), and a scene's second worlds (a PlanCut's goal and its sim-cem
//! candidates). The callers say how the world is built and replayed and
//! what a branch does; the service owns the world's renderer lending, the
//! copy, the restores and the capture of what a branch left.
//!
//! ```no_run
//! # use mandoline::engine::run::{SceneRun, what_if::WhatIf};
//! # use mandoline::core::manipulation::Manipulation;
//! # fn f(run: SceneRun, cuts: &[Manipulation]) -> Result<(), Box<dyn std::error::Error>> {
//! let mut renderer = None;
//! let outcomes = WhatIf::with(run, &mut renderer, |w| {
//!     w.copy_start()?;
//!     w.branches(cuts, |world, cut| world.cut(*cut, 1.0).map(|o| o.splits))
//! })?;
//! # Ok(()) }
//! ```

use super::{SceneRun, SnapshotError, WorldSnapshot};
use crate::core::scene::Scene;
use crate::engine::capture::ActiveRenderer;
use crate::engine::capture::CaptureSettings;
use crate::engine::render::{Frame, Renderer};
use crate::engine::script::ScriptError;
use std::sync::Arc;

/// A world to ask "what if" of (see the module doc). Made by
/// [`WhatIf::with`], which lends it a renderer and hands it back after.
pub struct WhatIf {
    run: SceneRun,
    copy: Option<WorldSnapshot>,
    branches: usize,
}

/// What a branch left: the state captured after it, and the volume of each
/// piece on the board (m^3, in fragment id order).
#[derive(Clone, Debug)]
pub struct Captured {
    /// The frame captured after the branch settled.
    pub frame: Arc<Frame>,
    /// The pieces' volumes, m^3.
    pub volumes: Vec<f64>,
}

impl WhatIf {
    /// Runs `f` on `run` as a what-if world, with `renderer` lent to it
    /// meanwhile and handed back after, whatever `f` returns.
    pub fn with<R>(
        run: SceneRun,
        renderer: &mut Option<Box<dyn Renderer>>,
        f: impl FnOnce(&mut Self) -> R,
    ) -> R {
        let mut w = Self { run, copy: None, branches: 0 };
        if let Some(r) = renderer.take() {
            w.run.app().insert_resource(ActiveRenderer(r));
        }
        let result = f(&mut w);
        *renderer = w.run.app().world_mut().remove_resource::<ActiveRenderer>().map(|r| r.0);
        let _phase = crate::phase!("world drop");
        drop(w);
        result
    }

    /// A scriptless world of `scene` (its script left out) in the state
    /// `snapshot` copied from another world of the same scene: a host
    /// app's own ([`WorldSnapshot::take`]), to ask it "what if" without
    /// touching it. It keeps its captures in memory and writes no files.
    /// The twin steps on from there as the copied world would: the same
    /// cut gives the same bytes in both (`tests/planner_plugin.rs`).
    pub fn twin(scene: &Scene, snapshot: &WorldSnapshot) -> Result<SceneRun, SnapshotError> {
        let mut scriptless = scene.clone();
        scriptless.file.script.clear();
        let mut run = SceneRun::builder(scriptless, std::env::temp_dir()).build();
        run.app.insert_resource(CaptureSettings { write_files: false, keep_frames: true });
        // The first update builds the physics world, kitchen and knife the
        // copy's handles refer to.
        run.step();
        let mut copy = snapshot.clone();
        // The twin's capture log starts empty, whatever the host's held.
        copy.captures = (0, 0, 0);
        run.restore(&copy)?;
        Ok(run)
    }

    /// The world, to bring it to the state the question starts from (a
    /// replay, earlier cuts) before [`WhatIf::copy_start`].
    pub fn world(&mut self) -> &mut SceneRun {
        &mut self.run
    }

    /// Copies the world as it stands: every branch starts from here.
    pub fn copy_start(&mut self) -> Result<(), SnapshotError> {
        let _phase = crate::phase!("snapshot");
        self.copy = Some(self.run.snapshot()?);
        self.branches = 0;
        Ok(())
    }

    /// The world at the copied start: as it stands for the first branch,
    /// put back for every later one. Without a copy every branch but the
    /// first is refused ([`SnapshotError::NoCopy`]).
    pub fn branch(&mut self) -> Result<&mut SceneRun, SnapshotError> {
        if self.branches > 0 {
            let copy = self.copy.as_ref().ok_or(SnapshotError::NoCopy)?;
            let _phase = crate::phase!("snapshot");
            self.run.restore(copy)?;
        }
        self.branches += 1;
        Ok(&mut self.run)
    }

    /// `f` for each of `items`, each in its own branch from the copied
    /// start ([`WhatIf::branch`]).
    pub fn branches<I, T>(
        &mut self,
        items: &[I],
        mut f: impl FnMut(&mut SceneRun, &I) -> T,
    ) -> Result<Vec<T>, SnapshotError> {
        let mut out = Vec::with_capacity(items.len());
        for item in items {
            out.push(f(self.branch()?, item));
        }
        Ok(out)
    }

    /// Captures the world now as `label` (kept in memory, no file
    /// written when the run's capture settings say so), with the pieces'
    /// volumes.
    pub fn capture(world: &mut SceneRun, label: &str) -> Result<Captured, ScriptError> {
        let frame = world.capture(label)?;
        let volumes = world.fragments_on_board().iter().map(|(_, v, _)| *v).collect();
        Ok(Captured { frame, volumes })
    }
}
