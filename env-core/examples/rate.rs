//! Raw stepping rate of the Rust core (no Python): env-steps/s for 1 and 4096 envs on 1 and
//! 2 threads, default preset (64 wave components, passive twin, obstacles, shield).
//!
//! `cargo run --release -p finstab-core --example rate`
use finstab_core::{AutoresetMode, BatchEnv, Config, Seeds, ACT_DIM};

fn rate(n: usize, threads: usize, min_steps: u64) -> Result<f64, Box<dyn std::error::Error>> {
    let c = Config::default();
    let mut env = BatchEnv::new(n, &c, AutoresetMode::NextStep, threads)?;
    env.reset(Seeds::Base(0), None)?;
    let a: Vec<f64> = (0..n * ACT_DIM)
        .map(|i| ((i % 7) as f64 - 3.0) / 4.0)
        .collect();
    for _ in 0..50 {
        env.step(&a)?;
    }
    let mut best = 0.0f64;
    for _ in 0..5 {
        let iters = (min_steps / n as u64).max(1);
        let t = std::time::Instant::now();
        for _ in 0..iters {
            env.step(&a)?;
        }
        best = best.max((iters * n as u64) as f64 / t.elapsed().as_secs_f64());
    }
    Ok(best)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("{:>6} {:>8} {:>16}", "envs", "threads", "env-steps/s");
    for n in [1usize, 16, 256, 4096] {
        for threads in [1usize, 2] {
            let r = rate(n, threads, 2_000_000)?;
            println!("{n:>6} {threads:>8} {r:>16.0}");
        }
    }
    Ok(())
}
