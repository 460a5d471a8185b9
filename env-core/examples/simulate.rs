//! A short simulation of the default preset printing roll statistics.
//!
//! `cargo run --release -p finstab-core --example simulate -- [preset] [num_envs] [episodes]`
//!
//! Fins are driven by a simple roll-rate feedback (δ = +k φ̇, k = 2 s: a positive pair angle makes a negative roll moment) so that the table
//! shows both the passive twin and an actively stabilised ship.
use finstab_core::{obs, AutoresetMode, BatchEnv, Config, Seeds, ACT_DIM, OBS_DIM};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset = args.first().map(String::as_str).unwrap_or("realistic");
    let n: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(16);
    let episodes: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let cfg = Config::preset(preset)?;
    let max = cfg.fins.max_angle_deg.to_radians();
    let mut env = BatchEnv::new(n, &cfg, AutoresetMode::SameStep, 0)?;
    env.reset(Seeds::Base(0), None)?;
    let mut actions = vec![0.0; n * ACT_DIM];
    let mut rr = Vec::new();
    let mut rms = Vec::new();
    let mut prms = Vec::new();
    let mut viol = 0u64;
    let t = std::time::Instant::now();
    let mut steps = 0u64;
    while rr.len() < n * episodes {
        let o = env.observations();
        for i in 0..n {
            let rate = o[i * OBS_DIM + obs::ROLL_RATE] as f64;
            let a = (2.0 * rate / max).clamp(-1.0, 1.0);
            actions[i * ACT_DIM] = a;
            actions[i * ACT_DIM + 1] = a;
        }
        env.step(&actions)?;
        steps += n as u64;
        for i in 0..n {
            if let Some((_, info)) = env.final_step(i) {
                let e = info.episode.expect("final info carries episode stats");
                rr.push(e.roll_reduction);
                rms.push(e.roll_rms_rad.to_degrees());
                prms.push(e.passive_roll_rms_rad.to_degrees());
                viol += e.violation_steps;
            }
        }
    }
    let secs = t.elapsed().as_secs_f64();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    println!(
        "preset {preset}: {} episodes of {} s",
        rr.len(),
        cfg.sim.episode_s
    );
    println!("  passive roll RMS     {:6.2} deg", mean(&prms));
    println!("  rate-feedback RMS    {:6.2} deg", mean(&rms));
    println!("  roll reduction       {:6.1} %", 100.0 * mean(&rr));
    println!("  violation steps      {viol}");
    println!(
        "  {:.0} env-steps/s on {} threads",
        steps as f64 / secs,
        env.num_threads()
    );
    Ok(())
}
