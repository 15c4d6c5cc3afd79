//! Data generation as a scene script step: `Generate("config.ron")`.

use super::{GenerateOptions, ShardSelection, generate};
use crate::core::exit::ExitKind;
use crate::engine::dataset::{ConfigError, DatasetError, GenerateConfig};
use crate::engine::export::ExportSettings;
use crate::engine::render::RendererChoice;
use crate::engine::schedule::{MandolineStep, MandolineSystems};
pub use crate::engine::script::{GenerateFailure, GenerateFinished, Generator, RequestGenerate};
use crate::engine::stage::ActiveScene;
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;

/// Runs the script's [`RequestGenerate`]s: a whole data set, written under
/// the output folder as `<out>/<config name>/`. Not in
/// [`crate::engine::plugin::MandolinePlugins`]: the host adds it
/// ([`crate::lab::run_scene::scene_run`] does), and a `Generate` step in an app without
/// it fails, naming it.
#[derive(Default)]
pub struct DatasetPlugin;

impl Plugin for DatasetPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(Generator)
            .add_systems(MandolineStep, run_generations.in_set(MandolineSystems::Export));
    }
}

/// Why a script's generation failed (sent as [`GenerateFinished::result`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GenerateStepError {
    /// The config could not be read or is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The generation itself failed.
    #[error(transparent)]
    Generate(#[from] DatasetError),
}

impl GenerateStepError {
    /// The exit code of a command that this error stops ([`ExitKind`]).
    pub fn exit_kind(&self) -> ExitKind {
        match self {
            Self::Config(e) => e.exit_kind(),
            Self::Generate(e) => e.exit_kind(),
        }
    }
}

fn run_generations(
    mut requests: MessageReader<RequestGenerate>,
    mut finished: MessageWriter<GenerateFinished>,
    scene: Res<ActiveScene>,
    out: Res<ExportSettings>,
) {
    for req in requests.read() {
        let base = scene.0.path.parent().map(|p| p.to_path_buf()).unwrap_or_default();
        let path = base.join(&req.config);
        let result = GenerateConfig::load(&path).map_err(GenerateStepError::from).and_then(|(cfg, text)| {
            let opts = GenerateOptions {
                out_dir: out.out_dir.join(&cfg.name),
                jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
                shard: ShardSelection::default(),
                renderer: RendererChoice::Auto,
                preview_samples: 8,
            };
            tracing::info!(config = %path.display(), out = %opts.out_dir.display(), samples = cfg.samples, "generating");
            generate(&cfg, &text, &opts, &|_| {}).map_err(GenerateStepError::from).map(|r| {
                format!(
                    "{} samples into {} ({} rejected draws, {:.1} samples/s)",
                    r.accepted,
                    opts.out_dir.display(),
                    r.rejected.values().sum::<u64>(),
                    r.samples_per_second()
                )
            })
        });
        match &result {
            Ok(summary) => tracing::info!("generated {summary}"),
            Err(e) => tracing::error!("generation failed: {e}"),
        }
        let result = result.map_err(|e| std::sync::Arc::new(e) as GenerateFailure);
        finished.write(GenerateFinished { step: req.step, result });
    }
}
