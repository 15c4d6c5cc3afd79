//! Data generation as a scene script step: `Generate("config.ron")`.

use super::{GenerateConfig, GenerateOptions, ShardSelection, generate};
use crate::export::ExportSettings;
use crate::kitchen::ActiveScene;
use crate::render::RendererChoice;
use crate::schedule::{MandolineStep, MandolineSystems};
use bevy_app::prelude::*;
use bevy_ecs::prelude::*;

/// Runs [`RequestGenerate`]s: a whole data set, written under the output
/// folder as `<out>/<config name>/`.
#[derive(Default)]
pub struct DatasetPlugin;

impl Plugin for DatasetPlugin {
    fn build(&self, app: &mut App) {
        app.add_message::<RequestGenerate>()
            .add_message::<GenerateFinished>()
            .add_systems(MandolineStep, run_generations.in_set(MandolineSystems::Export));
    }
}

/// Asks for a data set to be generated from a config file (a path relative
/// to the scene file's folder).
#[derive(Message, Clone, Debug)]
pub struct RequestGenerate {
    /// The generation config.
    pub config: String,
    /// Script step that asked, if any.
    pub step: Option<usize>,
}

/// A generation ended: a one-line summary, or what went wrong.
#[derive(Message, Clone, Debug)]
pub struct GenerateFinished {
    /// Script step that asked, if any.
    pub step: Option<usize>,
    /// Summary or error.
    pub result: Result<String, String>,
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
        let result = GenerateConfig::load(&path).map_err(|e| e.to_string()).and_then(|(cfg, text)| {
            let opts = GenerateOptions {
                out_dir: out.out_dir.join(&cfg.name),
                jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
                shard: ShardSelection::default(),
                renderer: RendererChoice::Auto,
                preview_samples: 8,
            };
            tracing::info!(config = %path.display(), out = %opts.out_dir.display(), samples = cfg.samples, "generating");
            generate(&cfg, &text, &opts, &|_| {}).map_err(|e| e.to_string()).map(|r| {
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
        finished.write(GenerateFinished { step: req.step, result });
    }
}
