//! Data-generation throughput: the whole `generate` (worlds, cuts, renders,
//! shard writing) of 192 samples of `configs/generate/cuts_128x256.ron`, the default
//! config, at 128x256 and 64x128, with its 0-2 earlier cuts made as
//! episodes, the same with every sample its own world (`episodes: false`,
//! `_independent`), and with single cuts (`earlier_cuts: (0, 0)`), on 1
//! and 2 jobs, the renderer chosen as
//! `auto` picks it (the GPU path where an adapter exists). Throughput is in
//! samples per second.
//!
//! As `mandoline generate` does, the process turns transparent huge pages
//! off, and a run with a job per core sets
//! `LP_NUM_THREADS=0` (unless it is set) so that lavapipe rasterises on the
//! workers' threads. The peer, the usual MuJoCo recipe, is
//! `benches/peer_mujoco.py`: run it in the same window and quote the ratio.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use mandoline::engine::dataset::GenerateConfig;
use mandoline::engine::render::RendererChoice;
use mandoline::lab::generate::{GenerateOptions, ShardSelection, generate};

const SAMPLES: u64 = 192;

fn dataset_bench(c: &mut Criterion) {
    let base =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/generate/cuts_128x256.ron"))
            .expect("config");
    // As `mandoline generate` does: no transparent huge pages (each fresh
    // 2 MiB page would be zeroed whole).
    // SAFETY: prctl(PR_SET_THP_DISABLE) takes integers and changes only
    // this process's page-fault policy.
    let _ = unsafe { libc::prctl(libc::PR_SET_THP_DISABLE, 1, 0, 0, 0) };
    let user_lp = std::env::var_os("LP_NUM_THREADS");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut g = c.benchmark_group("generate");
    g.sample_size(10);
    g.throughput(Throughput::Elements(SAMPLES));
    for (h, w) in [(128u32, 256u32), (64, 128)] {
        for (cuts, earlier, episodes) in [
            ("0-2_earlier_cuts", "(0, 2)", "true"),
            ("0-2_earlier_cuts_independent", "(0, 2)", "false"),
            ("single_cuts", "(0, 0)", "false"),
        ] {
            let text = base
                .replace(
                    "resolution: (height: 128, width: 256)",
                    &format!("resolution: (height: {h}, width: {w})"),
                )
                .replace("samples: 2048", &format!("samples: {SAMPLES}"))
                .replace("earlier_cuts: (0, 2)", &format!("earlier_cuts: {earlier}"))
                .replace("episodes: true", &format!("episodes: {episodes}"));
            let cfg = GenerateConfig::parse(&text, "bench.ron").expect("valid");
            for jobs in [1usize, 2] {
                if user_lp.is_none() {
                    // SAFETY: no other thread runs between benchmarks (each
                    // generate joins its workers before returning).
                    unsafe {
                        if jobs >= cores {
                            std::env::set_var("LP_NUM_THREADS", "0");
                        } else {
                            std::env::remove_var("LP_NUM_THREADS");
                        }
                    }
                }
                g.bench_function(format!("{h}x{w}/{cuts}/{jobs}_jobs"), |b| {
                    b.iter(|| {
                        let dir = tempfile::tempdir().expect("tmp");
                        let opts = GenerateOptions {
                            out_dir: dir.path().to_path_buf(),
                            jobs,
                            shard: ShardSelection::default(),
                            renderer: RendererChoice::Auto,
                            preview_samples: 0,
                        };
                        generate(&cfg, &text, &opts, &|_| {}).expect("generates")
                    })
                });
            }
        }
    }
    g.finish();
}

criterion_group!(benches, dataset_bench);
criterion_main!(benches);
