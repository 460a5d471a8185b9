//! The memory a batch holds, measured by a counting allocator, against
//! [`Footprint`]: the footprint computed from the configs alone must bound the bytes the
//! batch holds after its build, its first reset and a few steps (the peak), and not by
//! much (within 10 % plus the fixed set-up allowance and 4 kB), for a spread of configurations. One test
//! function: the allocator counts the whole process, so nothing may run beside it.

use finstab_core::config::Config;
use finstab_core::engine::footprint::SETUP_ALLOWANCE_BYTES;
use finstab_core::engine::{AutoresetMode, BatchEnv, Footprint, Seeds};

/// How far above the peak the footprint may be: 10 % plus its fixed set-up allowance and
/// 4 kB.
const SLACK: i64 = SETUP_ALLOWANCE_BYTES as i64 + 4096;

#[path = "common/counting.rs"]
mod counting;

#[global_allocator]
static COUNTING: counting::Counting = counting::Counting;

/// (held after build, reset and steps; peak meanwhile), bytes.
fn measure(configs: &[Config], index: &[u32], mode: AutoresetMode) -> (i64, i64) {
    let base = counting::start();
    let mut b = BatchEnv::with_shared_configs(configs, index, mode, 1).expect("a valid batch");
    let actions = vec![0.3; index.len() * 2];
    b.reset(Seeds::Base(7), None).expect("reset");
    for _ in 0..3 {
        b.step(&actions).expect("step");
    }
    let held = counting::live() - base;
    let peak = counting::peak() - base;
    drop(b);
    (held, peak)
}

fn config(text: &str) -> Config {
    Config::from_json_str(text).expect("a valid configuration")
}

#[test]
fn the_footprint_bounds_what_a_batch_holds_and_not_by_much() {
    let cases: &[(&str, usize)] = &[
        ("{}", 1),
        ("{}", 7),
        ("{}", 64),
        ("{}", 1000),
        (r#"{"preset": "paper"}"#, 16),
        (r#"{"waves": {"components": 512}}"#, 9),
        (
            r#"{"waves": {"components": 100}, "sim": {"substeps": 7}}"#,
            24,
        ),
        (r#"{"observation": {"history_steps": 64}}"#, 16),
        (r#"{"observation": {"wave_preview_s": 10}}"#, 16),
        (
            r#"{"observation": {"wave_preview_s": 10, "uncertainty_preview": true, "sea_statistics": true}}"#,
            3,
        ),
        (
            r#"{"preset": "sensors-realistic", "observation": {"wave_preview_s": 5, "latency_steps": 9}}"#,
            17,
        ),
        (
            r#"{"preset": "sensors-realistic", "waves": {"components": 37}}"#,
            8,
        ),
        // The issue's memory bomb: every setting within its range, ~14 MB per env.
        (
            r#"{"sim": {"dt_s": 0.0001}, "observation": {"wave_preview_s": 60,
                "wave_preview_spacing_s": 0.0001, "history_steps": 64, "uncertainty_preview": true}}"#,
            2,
        ),
    ];
    for &(text, n) in cases {
        let c = config(text);
        for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
            let index = vec![0u32; n];
            let f = Footprint::of(std::slice::from_ref(&c), &index);
            let (held, peak) = measure(std::slice::from_ref(&c), &index, mode);
            let est = f.total_bytes() as i64;
            assert!(
                est >= peak,
                "{text} × {n} ({mode:?}): footprint {est} B < peak {peak} B (held {held}): {f:#?}"
            );
            assert!(
                est <= peak + peak / 10 + SLACK,
                "{text} × {n} ({mode:?}): footprint {est} B ≫ peak {peak} B: {f:#?}"
            );
        }
    }
    // Distinct configs in one batch.
    let configs = [
        config(r#"{"waves": {"sea_state": 3}}"#),
        config(r#"{"waves": {"sea_state": 6}}"#),
        config(r#"{"preset": "ss5", "waves": {"components": 64}, "ship": {"speed_kn": 14}}"#),
    ];
    let index: Vec<u32> = (0..30).map(|i| i % 3).collect();
    let f = Footprint::of(&configs, &index);
    let (_, peak) = measure(&configs, &index, AutoresetMode::NextStep);
    let est = f.total_bytes() as i64;
    assert!(
        est >= peak && est <= peak + peak / 10 + SLACK,
        "mixed: footprint {est} B, peak {peak} B: {f:#?}"
    );
}
