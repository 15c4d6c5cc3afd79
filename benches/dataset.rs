//! Data-generation throughput: the whole `generate` (worlds, cuts, renders,
//! shard writing) of 192 samples, at 128x256 and 64x128, with 1 and 2 jobs,
//! the renderer chosen as `auto` picks it (the GPU path where an adapter
//! exists). Throughput is in samples per second.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use mandoline::dataset::{GenerateConfig, GenerateOptions, ShardSelection, generate};
use mandoline::render::RendererChoice;

const SAMPLES: u64 = 192;

fn dataset_bench(c: &mut Criterion) {
    let base = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/cuts_64x128.ron"))
        .expect("config");
    let mut g = c.benchmark_group("generate");
    g.sample_size(10);
    g.throughput(Throughput::Elements(SAMPLES));
    for (h, w) in [(128u32, 256u32), (64, 128)] {
        let text = base
            .replace(
                "resolution: (height: 64, width: 128)",
                &format!("resolution: (height: {h}, width: {w})"),
            )
            .replace("samples: 2048", &format!("samples: {SAMPLES}"));
        let cfg = GenerateConfig::parse(&text, "bench.ron").expect("valid");
        for jobs in [1usize, 2] {
            g.bench_function(format!("{h}x{w}/{jobs}_jobs"), |b| {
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
    g.finish();
}

criterion_group!(benches, dataset_bench);
criterion_main!(benches);
