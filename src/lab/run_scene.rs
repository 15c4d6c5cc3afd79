//! The whole run of a scene file that the `mandoline <scene>` command
//! makes: every kind of script step, Generate steps through the data-set
//! plugin ([`DatasetPlugin`]) and PlanCut steps through [`ModelPlanCuts`].

use crate::core::scene::Scene;
use crate::engine::render::{RenderError, RendererChoice};
use crate::engine::run::SceneRun;
use crate::lab::generate::DatasetPlugin;
use crate::plan::driver::ModelPlanCuts;
use std::path::PathBuf;

/// A [`SceneRun`] for `scene` that runs every kind of script step: Generate
/// steps ([`DatasetPlugin`]) and PlanCut steps ([`ModelPlanCuts`]); exports
/// go to `out_dir`. Captures use the GPU when an adapter exists, else the
/// ray caster.
pub fn scene_run(scene: Scene, out_dir: impl Into<PathBuf>) -> SceneRun {
    SceneRun::builder(scene, out_dir).plugins(DatasetPlugin).plan_cuts(ModelPlanCuts::default()).build()
}

/// Like [`scene_run`], with the renderer chosen by `choice`
/// ([`crate::engine::run::SceneRunBuilder::renderer`]).
pub fn scene_run_with_renderer(
    scene: Scene,
    out_dir: impl Into<PathBuf>,
    choice: RendererChoice,
) -> Result<SceneRun, RenderError> {
    scene_run_on(scene, out_dir, choice, burn::prelude::Device::flex())
}

/// Like [`scene_run_with_renderer`], with the PlanCut steps' models run on
/// `device` ([`ModelPlanCuts::on`]).
pub fn scene_run_on(
    scene: Scene,
    out_dir: impl Into<PathBuf>,
    choice: RendererChoice,
    device: burn::prelude::Device,
) -> Result<SceneRun, RenderError> {
    Ok(SceneRun::builder(scene, out_dir)
        .renderer(choice)?
        .plugins(DatasetPlugin)
        .plan_cuts(ModelPlanCuts::on(device))
        .build())
}
