//! Prints a checksum of every observation, reward and info over a long run (to check that
//! an optimisation changes no bit). `cargo run --release -p finstab-core --example checksum`
use finstab_core::{AutoresetMode, BatchEnv, Config, Sampled, Seeds, ACT_DIM};
use std::hash::{Hash, Hasher};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut total = std::collections::hash_map::DefaultHasher::new();
    for (preset, n) in [("train", 37usize), ("paper", 3), ("realistic", 1)] {
        let mut c = Config::preset(preset)?;
        c.sim.episode_s = 30.0;
        c.obstacles.enabled = true;
        c.obstacles.arrivals = finstab_core::config::Arrivals::Poisson;
        c.obstacles.mean_gap_s = Sampled::Range(0.0, 4.0);
        c.uncertainty.hull_spread = 0.1;
        for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
            let mut env = BatchEnv::new(n, &c, mode, 2)?;
            env.reset(Seeds::Base(11), None)?;
            let mut h = std::collections::hash_map::DefaultHasher::new();
            let mut a = vec![0.0; n * ACT_DIM];
            for k in 0..3000usize {
                for (j, x) in a.iter_mut().enumerate() {
                    *x = (((j * 7919 + k * 104729) % 2001) as f64 / 1000.0 - 1.0) * 1.2;
                }
                env.step(&a)?;
                for i in 0..n {
                    for v in env.observation(i) {
                        v.to_bits().hash(&mut h);
                    }
                    env.reward(i).to_bits().hash(&mut h);
                    format!("{:?}", env.info(i)).hash(&mut h);
                }
            }
            let d = h.finish();
            println!("{preset:>9} {n:>3} envs {mode:?}: {d:016x}");
            d.hash(&mut total);
        }
    }
    println!("total {:016x}", total.finish());
    Ok(())
}
