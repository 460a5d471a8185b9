//! The receding-horizon controller with wave preview on the default sea: episodes `0..N`
//! (default 8) of the `realistic` preset without obstacles, for each horizon given (default
//! 5 s), beside rbf-coop and the bound: roll reduction and the share of the gap closed.
//!
//! ```sh
//! cargo run --release -p finstab-baselines --example mpc [-- N [H_s ...]]
//! ```

use finstab_baselines::bound::{self, BoundOptions};
use finstab_baselines::catalog::{AnyPolicy, Kind};
use finstab_baselines::mpc::{Mpc, MpcOptions};
use finstab_baselines::{runner, GainRequest, Mode};
use finstab_core::Config;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(Ok(8), |s| s.parse())?;
    let horizons: Vec<f64> = args.map(|s| s.parse()).collect::<Result<_, _>>()?;
    let horizons = if horizons.is_empty() {
        vec![5.0]
    } else {
        horizons
    };
    let mut cfg = Config::default();
    cfg.obstacles.enabled = false;
    let cfgs = vec![cfg; n];
    let rr = |recs: &[runner::EpisodeRecord]| -> Vec<f64> {
        recs.iter().map(|r| r.stats.roll_reduction).collect()
    };
    let mut rbf = AnyPolicy::new(Kind::Rbf, &cfgs, Mode::Cooperative, &GainRequest::Preset)?;
    let r_ref = rr(&runner::evaluate(&cfgs, rbf.policy(), 1, 0, 0)?);
    let r_bound = rr(&bound::evaluate(&cfgs, &BoundOptions::default(), 0, 0)?);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    println!(
        "rbf-coop {:.1}%, bound {:.1}%",
        100.0 * mean(&r_ref),
        100.0 * mean(&r_bound)
    );
    for h in horizons {
        let opts = MpcOptions {
            horizon_s: h,
            ..MpcOptions::default()
        };
        let mut mpc = Mpc::new(&cfgs, opts)?;
        mpc.prepare(0)?;
        let t = std::time::Instant::now();
        let r = rr(&runner::evaluate(&cfgs, &mut mpc, 1, 0, 0)?);
        let gap: Vec<f64> = (0..n)
            .map(|i| (r[i] - r_ref[i]) / (r_bound[i] - r_ref[i]))
            .collect();
        println!(
            "mpc H = {h} s: {:.1}% RR, {:.0}% of the gap closed, {:.1} s per episode, {} failed plans",
            100.0 * mean(&r),
            100.0 * mean(&gap),
            t.elapsed().as_secs_f64() / n as f64,
            mpc.failures()
        );
    }
    Ok(())
}
