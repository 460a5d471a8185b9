//! Writes rgb_array frames of one episode as binary PPM files (view or convert them with any
//! image tool), and prints the frame rate of the renderer.
//!
//! `cargo run --release -p finstab-core --example frames -- [preset] [out_dir] [seconds]`
//!
//! The fins follow the simple roll-rate feedback of the `simulate` example. A frame is
//! written every second of simulated time, plus the first frame of each obstacle warning
//! and encounter.
use std::io::Write;

use finstab_core::render::{Renderer, DEFAULT_HEIGHT_PX, DEFAULT_WIDTH_PX};
use finstab_core::{obs, AutoresetMode, BatchEnv, Config, Seeds, ACT_DIM, OBS_DIM};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset = args.first().map(String::as_str).unwrap_or("realistic");
    let out = std::path::PathBuf::from(args.get(1).map(String::as_str).unwrap_or("frames"));
    let seconds: f64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(60.0);
    std::fs::create_dir_all(&out)?;
    let cfg = Config::preset(preset)?;
    let max = cfg.fins.max_angle_deg.to_radians();
    let dt = cfg.sim.dt_s;
    let mut env = BatchEnv::new(1, &cfg, AutoresetMode::SameStep, 1)?;
    env.reset(Seeds::Base(3), None)?;
    let (w, h) = (DEFAULT_WIDTH_PX, DEFAULT_HEIGHT_PX);
    let mut r = Renderer::new(w, h)?;
    let mut buf = vec![0u8; r.frame_len()];
    let steps = (seconds / dt).round() as usize;
    let every = (1.0 / dt).round().max(1.0) as usize;
    let mut last = (false, false);
    let mut written = 0;
    let mut render_s = 0.0;
    for k in 0..steps {
        let o = env.observation(0);
        let a = (2.0 * f64::from(o[obs::ROLL_RATE]) / max).clamp(-1.0, 1.0);
        env.step(&[a; ACT_DIM])?;
        let s = env.frame_state(0);
        let now = s.obstacle.map_or((false, false), |o| (!o.active, o.active));
        let t0 = std::time::Instant::now();
        r.render_into(&s, &mut buf);
        render_s += t0.elapsed().as_secs_f64();
        if k % every == 0 || (now.0 && !last.0) || (now.1 && !last.1) {
            let name = out.join(format!("frame_{k:06}.ppm"));
            let mut f = std::io::BufWriter::new(std::fs::File::create(name)?);
            write!(f, "P6\n{w} {h}\n255\n")?;
            f.write_all(&buf)?;
            written += 1;
        }
        last = now;
    }
    let _ = OBS_DIM;
    println!(
        "{written} frames written to {}; renderer: {:.0} frames/s ({w}×{h}, one thread)",
        out.display(),
        steps as f64 / render_s
    );
    Ok(())
}
