//! Steps 4096 envs on one thread for a while (a target for `perf record`).
//!
//! `cargo run --release -p finstab-core --example profile -- [envs] [steps] [threads] [components] [gap_us]`
//!
//! `gap_us`: busy work between steps (as a Python loop does), not counted in the rate.
use finstab_core::{AutoresetMode, BatchEnv, Config, Seeds, ACT_DIM};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().map(|s| s.parse()).transpose()?.unwrap_or(4096);
    let steps: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(500);
    let threads: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let mut cfg = Config::default();
    if let Some(k) = args.get(3) {
        cfg.waves.components = k.parse()?;
    }
    let mut env = BatchEnv::new(n, &cfg, AutoresetMode::NextStep, threads)?;
    env.reset(Seeds::Base(0), None)?;
    let a: Vec<f64> = (0..n * ACT_DIM)
        .map(|i| ((i % 7) as f64 - 3.0) / 4.0)
        .collect();
    // Optional busy work between steps (µs), like a Python loop's.
    let gap_us: u64 = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let mut busy = 0.0f64;
    let mut gap_total = 0.0;
    let t = std::time::Instant::now();
    for _ in 0..steps {
        env.step(&a)?;
        if gap_us > 0 {
            let g = std::time::Instant::now();
            while g.elapsed().as_micros() < u128::from(gap_us) {
                busy += 1.0;
            }
            gap_total += g.elapsed().as_secs_f64();
        }
    }
    let s = t.elapsed().as_secs_f64() - gap_total;
    std::hint::black_box(busy);
    println!(
        "{n} envs x {steps} steps on {threads} threads: {:.0} env-steps/s, {:.1} ns/env-step",
        (n * steps) as f64 / s,
        s * 1e9 / (n * steps) as f64
    );
    Ok(())
}
