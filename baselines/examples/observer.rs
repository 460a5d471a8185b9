//! `mpc-observer` on the default sea beside rbf-coop and the bound: episodes `seed .. seed +
//! N` of a preset without obstacles, with options given as `key=value` (see
//! `ObserverOptions`) and config keys as `observation.KEY=value` or `waves.KEY=value`.
//!
//! ```sh
//! cargo run --release -p finstab-baselines --example observer -- N SEED PRESET [key=value ...]
//! ```

use finstab_baselines::bound::{self, BoundOptions};
use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::gains::Gains;
use finstab_baselines::observer::{MpcObserver, ObserverOptions};
use finstab_baselines::{runner, GainRequest, Mode};
use finstab_core::Config;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(Ok(8), |s| s.parse())?;
    let seed: u64 = args.next().map_or(Ok(0), |s| s.parse())?;
    let preset = args.next().unwrap_or_else(|| "realistic".into());
    let mut cfg = Config::preset(&preset)?;
    cfg.obstacles.enabled = false;
    let mut opts = ObserverOptions::default();
    let mut value = cfg.to_value();
    let mut bound_too = true;
    for a in args {
        let (k, v) = a.split_once('=').ok_or("key=value")?;
        if k == "bound" {
            bound_too = v != "0";
        } else if let Some((sec, key)) = k.split_once('.') {
            value[sec][key] = serde_json::from_str(v)?;
        } else {
            opts.set(k, v.parse()?)?;
        }
    }
    value["preset"] = preset.clone().into();
    let cfg = Config::from_value(&value)?;
    let cfgs = vec![cfg; n];
    let rr = |recs: &[runner::EpisodeRecord]| -> Vec<f64> {
        let mut v: Vec<(usize, f64)> = recs
            .iter()
            .map(|r| (r.env, r.stats.roll_reduction))
            .collect();
        v.sort_by_key(|p| p.0);
        v.into_iter().map(|p| p.1).collect()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let mut rbf = AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset)?;
    let r_ref = rr(&runner::evaluate(&cfgs, rbf.policy(), 1, seed, 0)?);
    let r_bound = if bound_too {
        rr(&bound::evaluate(&cfgs, &BoundOptions::default(), seed, 0)?)
    } else {
        vec![f64::NAN; n]
    };
    if std::env::var("SKILL").is_ok() {
        skill(&cfgs[0], seed, opts)?;
    }
    let mut ob = MpcObserver::new(&cfgs, opts)?;
    ob.prepare(seed)?;
    let t = std::time::Instant::now();
    let r = rr(&runner::evaluate(&cfgs, &mut ob, 1, seed, 0)?);
    let secs = t.elapsed().as_secs_f64();
    let steps = n as f64 * cfgs[0].episode_steps() as f64;
    let gap: Vec<f64> = (0..n)
        .map(|i| (r[i] - r_ref[i]) / (r_bound[i] - r_ref[i]))
        .collect();
    let diff: Vec<f64> = (0..n).map(|i| r[i] - r_ref[i]).collect();
    println!(
        "{preset} seeds {seed}..: rbf-coop {:.1}%, bound {:.1}%, mpc-observer {:.1}% ({:+.1} points, {:.0}% of the gap), {:.2} ms per env-step over the batch, {} failed plans; modes {:?}",
        100.0 * mean(&r_ref),
        100.0 * mean(&r_bound),
        100.0 * mean(&r),
        100.0 * mean(&diff),
        100.0 * mean(&gap),
        1e3 * secs / steps,
        ob.failures(),
        ob.modes(0)
            .unwrap_or(&[])
            .iter()
            .map(|m| format!("{:.2}/{:.2}", m.omega_rad_s, m.zeta))
            .collect::<Vec<_>>()
    );
    Ok(())
}

/// The forecast's skill on one episode: R² of d̂ against the true d at leads 0, 0.5, 1, 2 s.
fn skill(cfg: &Config, seed: u64, opts: ObserverOptions) -> Result<(), Box<dyn std::error::Error>> {
    use finstab_baselines::Policy;
    use finstab_core::{AutoresetMode, BatchEnv, Seeds};
    let inp = finstab_core::inputs::record(cfg, seed)?;
    let n2 = inp.half_steps();
    let truth: Vec<f64> = (0..inp.alpha_rad.len())
        .map(|j| -inp.c1 * inp.inv_inertia * inp.alpha_rad[j] + inp.uncertainty_rad_s2[j])
        .collect();
    let cfgs = vec![cfg.clone()];
    let mut ob = MpcObserver::new(&cfgs, opts)?;
    ob.prepare(seed)?;
    let mut env = BatchEnv::new(1, cfg, AutoresetMode::Disabled, 1)?;
    env.reset(Seeds::Base(seed), None)?;
    ob.reset_env(0);
    let leads = [0usize, 5, 10, 15, 20];
    let mut se = vec![0.0; leads.len()];
    let mut ss = vec![0.0; leads.len()];
    let mut a = [0.0; 2];
    for k in 0..inp.steps - 30 {
        ob.act(env.plain_observations(), &mut a);
        if let Some((from, f)) = ob.last_forecast(0) {
            if from == k && k > 200 {
                for (i, &l) in leads.iter().enumerate() {
                    if l * n2 < f.len() {
                        let t = truth[(k + l) * n2];
                        se[i] += (f[l * n2] - t).powi(2);
                        ss[i] += t * t;
                    }
                }
            }
        }
        env.step(&a)?;
    }
    let r2: Vec<String> = leads
        .iter()
        .zip(se.iter().zip(&ss))
        .map(|(l, (e, s))| format!("{:.1}s: {:.3}", *l as f64 * inp.dt_s, 1.0 - e / s))
        .collect();
    println!("forecast R² of d by lead: {}", r2.join(", "));
    Ok(())
}
