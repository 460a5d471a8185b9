//! Safety soak: random (and adversarial) actions against frequent obstacles in `project`
//! mode; counts violations, which must be zero.
//!
//! `cargo run --release -p finstab-core --example soak -- [steps] [envs] [seed]`
//! (default 10 000 000 env-steps over 256 envs). CI runs a short smoke of it.
use finstab_core::config::Placement;
use finstab_core::{AutoresetMode, BatchEnv, Config, Sampled, Seeds, ACT_DIM};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let total: u64 = args
        .first()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(10_000_000);
    let n: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(256);
    let seed: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let mut c = Config::preset("train")?;
    // Obstacles much more often than by default, every side, the shortest safe warning.
    c.obstacles.mean_gap_s = Sampled::Range(0.0, 6.0);
    c.obstacles.warning_s = Sampled::Fixed(finstab_core::config::min_warning_s(&c));
    c.obstacles.duration_s = Sampled::Range(0.5, 6.0);
    c.obstacles.placement = Placement::Random;
    c.sim.episode_s = 60.0;
    let mut env = BatchEnv::new(n, &c, AutoresetMode::SameStep, 0)?;
    env.reset(Seeds::Base(seed), None)?;
    let mut a = vec![0.0; n * ACT_DIM];
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut rnd = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let (mut steps, mut violations, mut active, mut worst) = (0u64, 0u64, 0u64, 0.0f64);
    let t = std::time::Instant::now();
    let mut k = 0u64;
    while steps < total {
        for i in 0..n {
            // A third of the envs push hard beyond their allowed interval, the rest are random.
            let o = env.observation(i);
            for p in 0..2 {
                a[i * 2 + p] = if i % 3 == 0 {
                    if o[5 + 2 * p].abs() < o[4 + 2 * p].abs() {
                        1.2
                    } else {
                        -1.2
                    }
                } else if (k / 20 + i as u64) % 2 == 0 {
                    1.5 * rnd()
                } else {
                    rnd().signum()
                };
            }
        }
        env.step(&a)?;
        for i in 0..n {
            let info = match env.final_step(i) {
                Some((_, f)) => *f,
                None => env.info(i),
            };
            if info.violation_m > 0.0 {
                violations += 1;
                worst = worst.max(info.violation_m);
            }
            if info.obstacle_active {
                active += 1;
            }
        }
        steps += n as u64;
        k += 1;
    }
    println!(
        "soak: {steps} env-steps ({active} with an obstacle at a fin), {violations} violations \
         (max depth {worst:e} m), {:.1} s",
        t.elapsed().as_secs_f64()
    );
    if violations > 0 {
        return Err("the shield let a fin touch an obstacle".into());
    }
    Ok(())
}
