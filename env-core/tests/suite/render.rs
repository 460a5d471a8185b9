//! rgb_array frames: shape, determinism, what changes them (roll, fin angles, the
//! obstacle), and that a batch renders exactly what single renderers draw.
#![cfg(feature = "render")]

use finstab_core::render::{FrameState, ObstacleView, Renderer, FRONT_RGB, REAR_RGB};
use finstab_core::{AutoresetMode, BatchEnv, Config, EnvError, Sampled, Seeds, ACT_DIM};

const W: u32 = 600;
const H: u32 = 400;

/// A config where obstacles come often.
fn busy() -> Config {
    let mut c = Config::default();
    c.obstacles.mean_gap_s = Sampled::Range(0.0, 2.0);
    c
}

/// Steps env 0 of `env` with a fixed sinusoidal command until `until` holds or `max` steps.
fn step_until(env: &mut BatchEnv, max: usize, until: impl Fn(&FrameState) -> bool) -> bool {
    for k in 0..max {
        let a = (0.05 * k as f64).sin();
        let actions = vec![a; env.num_envs() * ACT_DIM];
        env.step(&actions).unwrap();
        if until(&env.frame_state(0)) {
            return true;
        }
    }
    false
}

fn pixel(f: &[u8], x: i64, y: i64) -> [u8; 3] {
    let o = 3 * (y as usize * W as usize + x as usize);
    [f[o], f[o + 1], f[o + 2]]
}

fn is_obstacle_red(p: [u8; 3]) -> bool {
    p[0] > 170 && p[1] < 90 && p[2] < 90
}

/// Pixels where two frames differ, as (x, y).
fn diff(a: &[u8], b: &[u8]) -> Vec<(i64, i64)> {
    let mut out = Vec::new();
    for (k, (pa, pb)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
        if pa != pb {
            out.push(((k % W as usize) as i64, (k / W as usize) as i64));
        }
    }
    out
}

#[test]
fn frames_have_the_right_shape_and_are_identical_for_identical_states() {
    let mut env = BatchEnv::new(3, &busy(), AutoresetMode::SameStep, 1).unwrap();
    env.reset(Seeds::Base(7), None).unwrap();
    step_until(&mut env, 50, |_| false);
    let frames = env.render(&[0, 1, 2, 0], W, H).unwrap();
    let len = (W * H * 3) as usize;
    assert_eq!(frames.len(), 4 * len);
    assert_eq!(frames[..len], frames[3 * len..], "the same env twice");
    assert_ne!(frames[..len], frames[len..2 * len], "different envs");
    // A fresh renderer draws the same bytes as the batch.
    let mut r = Renderer::new(W, H).unwrap();
    assert_eq!(r.render(&env.frame_state(1)), frames[len..2 * len]);
    // Kept renderers draw the same bytes, whatever they drew before.
    let mut cache = Vec::new();
    assert_eq!(
        env.render_with(&[0, 1, 2, 0], W, H, &mut cache).unwrap(),
        frames
    );
    assert!(!cache.is_empty());
    let _ = env.render_with(&[2], 480, 320, &mut cache).unwrap();
    assert!(
        cache.iter().all(|r| r.width() == 480),
        "renderers of another size are replaced"
    );
    let _ = env.render_with(&[2, 1], W, H, &mut cache).unwrap();
    assert_eq!(
        env.render_with(&[0, 1, 2, 0], W, H, &mut cache).unwrap(),
        frames
    );
    // The same seed replays the same frames, for any thread count.
    let mut env2 = BatchEnv::new(3, &busy(), AutoresetMode::SameStep, 2).unwrap();
    env2.reset(Seeds::Base(7), None).unwrap();
    step_until(&mut env2, 50, |_| false);
    assert_eq!(env2.render(&[0, 1, 2, 0], W, H).unwrap(), frames);
}

#[test]
fn frames_change_with_roll_and_with_each_fin_angle() {
    let mut env = BatchEnv::new(1, &busy(), AutoresetMode::SameStep, 1).unwrap();
    env.reset(Seeds::Base(1), None).unwrap();
    let mut s = env.frame_state(0);
    s.obstacle = None;
    let mut r = Renderer::new(W, H).unwrap();
    let base = r.render(&s);

    let mut rolled = s.clone();
    rolled.roll_rad += 0.05;
    let d = diff(&base, &r.render(&rolled));
    assert!(
        d.len() > 500,
        "a 3° roll moves the hull: {} pixels",
        d.len()
    );
    assert!(
        d.iter().all(|&(_, y)| y < (0.7 * H as f64) as i64),
        "the side views do not roll"
    );

    // Each pair's angle changes its two side views (the lower strip) and the section.
    for pair in 0..2 {
        let mut t = s.clone();
        t.fin_angle_rad[pair] += 0.1;
        let d = diff(&base, &r.render(&t));
        let strip: Vec<_> = d
            .iter()
            .filter(|&&(_, y)| y >= (0.7 * H as f64) as i64)
            .collect();
        let insets: std::collections::BTreeSet<i64> =
            strip.iter().map(|&&(x, _)| x / (W as i64 / 4)).collect();
        assert_eq!(
            insets,
            [2 * pair as i64, 2 * pair as i64 + 1].into_iter().collect(),
            "pair {pair} changes its own fins' side views only"
        );
        assert!(
            d.iter().any(|&(_, y)| y < (0.7 * H as f64) as i64),
            "and the section"
        );
    }
}

#[test]
fn the_obstacle_is_drawn_only_when_announced_or_present_and_where_it_is() {
    let mut env = BatchEnv::new(1, &busy(), AutoresetMode::SameStep, 1).unwrap();
    env.reset(Seeds::Base(3), None).unwrap();
    let mut r = Renderer::new(W, H).unwrap();

    // No obstacle anywhere: no obstacle red in the frame.
    let mut cfg = busy();
    cfg.obstacles.enabled = false;
    let mut calm = BatchEnv::new(1, &cfg, AutoresetMode::SameStep, 1).unwrap();
    calm.reset(Seeds::Base(3), None).unwrap();
    step_until(&mut calm, 100, |_| false);
    let f = r.render(&calm.frame_state(0));
    assert!(!f
        .chunks_exact(3)
        .any(|p| is_obstacle_red([p[0], p[1], p[2]])));
    assert!(r.obstacle_circles_px(&calm.frame_state(0)).is_empty());

    for active in [false, true] {
        assert!(
            step_until(&mut env, 20_000, |s| s
                .obstacle
                .is_some_and(|o| o.active == active && o.radius_m > 0.2)),
            "an encounter (active = {active}) within 2000 s"
        );
        let s = env.frame_state(0);
        let with = r.render(&s);
        let mut without_state = s.clone();
        without_state.obstacle = None;
        let without = r.render(&without_state);
        let circles = r.obstacle_circles_px(&s);
        assert_eq!(circles.len(), 2);
        // Every changed pixel is in a circle (with a margin for anti-aliasing and the
        // outline) or in the text line that reports the obstacle.
        let text_line = |y: i64| (26..36).contains(&y);
        let near = |x: i64, y: i64| {
            circles.iter().any(|&(cx, cy, rr)| {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                (dx * dx + dy * dy).sqrt() <= rr + 4.0
            })
        };
        let changed = diff(&with, &without);
        assert!(!changed.is_empty());
        for &(x, y) in &changed {
            assert!(
                near(x, y) || text_line(y),
                "pixel ({x}, {y}) changed outside the obstacle"
            );
        }
        // The circle's interior in its fin's side view has the obstacle's colour where the
        // fin is not drawn over it.
        let (cx, cy, rr) = circles[1];
        let inside: Vec<_> = changed
            .iter()
            .filter(|&&(x, y)| {
                ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt() < 0.5 * rr
            })
            .collect();
        assert!(!inside.is_empty(), "the side view shows the obstacle");
        if active {
            let red = inside
                .iter()
                .filter(|&&&(x, y)| is_obstacle_red(pixel(&with, x, y)))
                .count();
            assert!(
                red * 2 > inside.len(),
                "active obstacles are red ({red} of {})",
                inside.len()
            );
        }
    }
}

#[test]
fn bad_arguments_are_refused() {
    let mut env = BatchEnv::new(2, &busy(), AutoresetMode::SameStep, 1).unwrap();
    assert_eq!(env.render(&[0], W, H), Err(EnvError::RenderBeforeReset));
    env.reset(Seeds::Base(0), None).unwrap();
    let e = env.render(&[2], W, H).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::IndexOutOfRange {
                index: 2,
                num_envs: 2,
                ..
            }
        ),
        "{e}"
    );
    assert!(env
        .render(&[0], 100, H)
        .unwrap_err()
        .to_string()
        .starts_with("width:"));
    assert!(env
        .render(&[0], W, 10_000)
        .unwrap_err()
        .to_string()
        .starts_with("height:"));
    assert_eq!(env.render(&[], W, H).unwrap().len(), 0);
}

/// Pixels of exactly `rgb` in the rectangle [x0, x1) × [y0, y1), as (x, y).
fn find(f: &[u8], rgb: [u8; 3], (x0, x1): (i64, i64), (y0, y1): (i64, i64)) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for y in y0..y1 {
        for x in x0..x1 {
            if pixel(f, x, y) == rgb {
                out.push((x as f64, y as f64));
            }
        }
    }
    out
}

/// Least-squares slope dy/dx of a point cloud (screen px: y down).
fn slope(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    sxy / sxx
}

/// An independent check of the sign conventions, from pixels only: positive roll puts
/// starboard (the right, seen from astern) down; a positive pair angle lifts the starboard
/// fin's leading edge (bow = left in the side views, so its chord slopes down to the right)
/// and lowers the port fin's; an obstacle of a port fin is drawn on the port (left) side.
#[test]
fn sign_conventions_seen_in_the_pixels() {
    let mut env = BatchEnv::new(1, &busy(), AutoresetMode::SameStep, 1).unwrap();
    env.reset(Seeds::Base(1), None).unwrap();
    let mut s = env.frame_state(0);
    s.obstacle = None;
    s.surface.clear(); // a flat sea at the waterline
    s.fin_angle_rad = [0.0, 0.0];
    s.roll_rad = 0.0;
    s.passive_roll_rad = 0.0;
    let mut r = Renderer::new(W, H).unwrap();
    let top = (0.7 * H as f64) as i64;
    let hull = [96, 100, 108];

    // The deck edge: topmost hull pixel in columns left and right of the centre.
    let deck_y = |f: &[u8], x: i64| (0..top).find(|&y| pixel(f, x, y) == hull).unwrap();
    let level = r.render(&s);
    let (l0, r0) = (
        deck_y(&level, W as i64 / 2 - 70),
        deck_y(&level, W as i64 / 2 + 70),
    );
    assert!((l0 - r0).abs() <= 1, "upright: a level deck ({l0} vs {r0})");
    s.roll_rad = 0.15;
    let rolled = r.render(&s);
    let (l1, r1) = (
        deck_y(&rolled, W as i64 / 2 - 70),
        deck_y(&rolled, W as i64 / 2 + 70),
    );
    assert!(
        r1 > l1 + 10,
        "positive roll: starboard (right) down ({l1} vs {r1})"
    );
    s.roll_rad = 0.0;

    // Side views: fin colour pixels of each inset, and the slope of the chord.
    s.fin_angle_rad = [0.25, -0.25];
    let f = r.render(&s);
    let iw = W as i64 / 4;
    for (j, sign) in [(0usize, -1.0), (1, 1.0), (2, 1.0), (3, -1.0)] {
        // Own angle: starboard = pair, port = −pair; front pair +0.25, rear −0.25.
        let own = if j % 2 == 1 { 1.0 } else { -1.0 } * if j < 2 { 1.0 } else { -1.0 };
        assert_eq!(own, sign);
        let rgb = if j < 2 { FRONT_RGB } else { REAR_RGB };
        let pts = find(
            &f,
            rgb,
            (j as i64 * iw + 2, (j as i64 + 1) * iw - 2),
            (top + 14, H as i64 - 14),
        );
        assert!(pts.len() > 200, "fin {j} drawn ({} px)", pts.len());
        let k = slope(&pts);
        // Leading edge up (own > 0) with the bow on the left: the chord falls to the right,
        // i.e. y grows with x on screen.
        assert!(k * own > 0.1, "fin {j}: slope {k} for own angle sign {own}");
    }

    // An obstacle of the front port fin is drawn left of the centre, of the front starboard
    // fin right of it, in the cross-section.
    for (fin, left) in [(0u8, true), (1, false)] {
        let mut t = s.clone();
        t.obstacle = Some(ObstacleView {
            fin,
            center_m: [0.0, 1.0, -0.6],
            radius_m: 0.3,
            active: true,
            clearance_m: 0.1,
            time_to_encounter_s: 0.0,
        });
        let changed = diff(&r.render(&s), &r.render(&t));
        let xs: Vec<i64> = changed
            .iter()
            .filter(|&&(_, y)| y > 40 && y < top)
            .map(|&(x, _)| x)
            .collect();
        assert!(!xs.is_empty());
        let mean = xs.iter().sum::<i64>() as f64 / xs.len() as f64;
        assert_eq!(
            mean < W as f64 / 2.0,
            left,
            "fin {fin}: obstacle drawn at x = {mean}"
        );
    }
}
