//! Raw stepping rate of the Rust core (no Python): `cargo bench -p finstab-core`.
//!
//! Default preset (64 wave components, passive twin, Poisson obstacles, shield), constant
//! actions, batch sizes 1, 16, 256, 1024, 4096 on 1 and 2 threads; criterion reports the
//! throughput in env-steps (elements) per second.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use finstab_core::{AutoresetMode, BatchEnv, Config, Seeds, ACT_DIM};

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("BatchEnv::step");
    g.sample_size(20);
    g.warm_up_time(std::time::Duration::from_millis(500));
    g.measurement_time(std::time::Duration::from_secs(2));
    for n in [1usize, 16, 256, 1024, 4096] {
        for threads in [1usize, 2] {
            let mut env = BatchEnv::new(n, &Config::default(), AutoresetMode::NextStep, threads)
                .expect("valid default config");
            env.reset(Seeds::Base(0), None).expect("reset");
            let a: Vec<f64> = (0..n * ACT_DIM)
                .map(|i| ((i % 7) as f64 - 3.0) / 4.0)
                .collect();
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(
                BenchmarkId::new(format!("{threads} threads"), n),
                &n,
                |b, _| b.iter(|| env.step(&a).expect("step")),
            );
        }
    }
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
