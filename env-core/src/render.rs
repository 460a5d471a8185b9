//! # Frames (feature `render`, on by default)
//!
//! `rgb_array` pictures of one env, drawn with the [`tiny_skia`] rasteriser and the
//! `font8x8` bitmap font: no window system, no Python.
//!
//! ## What a frame shows
//! The upper ~70 % is the ship's cross-section seen from astern (starboard on the right):
//! - the hull, rolled by φ (positive φ = starboard down turns it clockwise), with the
//!   passive twin's hull as a dashed grey outline at its own roll angle;
//! - the sea surface across the ship, η(y) = −Σ (s_i / κ_i) cos(ω_e,i t + ε_i + κ_i y)
//!   with κ_i = k_i sin β and s_i the component's slope amplitude: the effective surface
//!   whose slope at the ship is the roll-exciting wave slope α_m(t) of (1) (heave is not
//!   modelled, so the hull stays at the mean waterline);
//! - the four fins at the bilge, front pair blue, rear pair purple, each drawn as the exact
//!   silhouette of its equivalent cuboid seen along the ship at its actual angle (the
//!   silhouette thickens with |angle|, trailing edge down for a positive own angle);
//! - the obstacle sphere (orange while announced, red while at its fin) at its place
//!   relative to its fin.
//!
//! The lower strip holds one side view per fin (front port, front starboard, rear port,
//! rear starboard; bow to the left, fin-frame x aft to the right, z up), where the angles
//! are legible: the chord profile rotated by the fin's own angle about its stock, the
//! mechanical range (grey), the allowed interval the shield enforces now (green sector) and
//! what an obstacle forbids (red), and the obstacle's silhouette.
//!
//! A text overlay gives t, φ (and the passive twin's), speed, sea, heading and the
//! constraint mode, and the obstacle's state and clearance.
//!
//! The hull outline is schematic: its beam follows the fin arm l_f, not the hull
//! coefficients (the model has no hull geometry). Everything else is drawn to scale.
//!
//! A frame is a pure function of its [`FrameState`] and size: identical states give
//! identical pixels.

use std::f64::consts::PI;

use font8x8::legacy::{BASIC_LEGACY, GREEK_LEGACY, LATIN_LEGACY};
use tiny_skia::{
    Color, FillRule, LineCap, LineJoin, Mask, Paint, Path, PathBuilder, Pixmap, Rect, Stroke,
    StrokeDash, Transform,
};

use crate::config::ConstraintMode;
use crate::engine::BatchEnv;
use crate::error::EnvError;
use crate::fins;

/// Default frame width, px.
pub const DEFAULT_WIDTH_PX: u32 = 600;
/// Default frame height, px.
pub const DEFAULT_HEIGHT_PX: u32 = 400;
/// Smallest frame width, px (the text overlay needs it).
pub const MIN_WIDTH_PX: u32 = 480;
/// Smallest frame height, px.
pub const MIN_HEIGHT_PX: u32 = 320;
/// Largest frame width or height, px.
pub const MAX_SIZE_PX: u32 = 4096;

/// Most bytes one render call returns (all its frames together): 1 GiB, e.g. 1 490 frames
/// of 600 × 400 px.
pub const MAX_RENDER_BYTES: usize = 1 << 30;

/// RGB of the front fin pair.
pub const FRONT_RGB: [u8; 3] = [31, 119, 180];
/// RGB of the rear fin pair.
pub const REAR_RGB: [u8; 3] = [148, 103, 189];
/// RGB of an announced obstacle (warning).
pub const WARNING_RGB: [u8; 3] = [255, 150, 0];
/// RGB of an obstacle at its fin (active).
pub const ACTIVE_RGB: [u8; 3] = [220, 30, 30];

/// Names of the fins, in fin-index order.
pub const FIN_NAMES: [&str; 4] = ["front port", "front stbd", "rear port", "rear stbd"];
/// Short names of the fins (side-view labels of narrow frames).
const FIN_SHORT: [&str; 4] = ["FP", "FS", "RP", "RS"];

/// Bilge angle of the fin roots below the horizontal, deg: front pair, rear pair
/// (schematic: the pairs are apart along the ship; they are drawn apart on the bilge so
/// that both are visible).
const ROOT_ANGLE_DEG: [f64; 2] = [35.0, 58.0];

/// One sea component as drawn: elevation amplitude (m), transverse wave number (rad/m) and
/// phase now (rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceComponent {
    /// Amplitude of the effective elevation, m.
    pub amplitude_m: f64,
    /// Transverse wave number κ = k sin β, rad/m.
    pub wavenumber_rad_m: f64,
    /// Phase ω_e t + ε, rad.
    pub phase_rad: f64,
}

/// The obstacle as drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleView {
    /// Its fin: 0 front port, 1 front starboard, 2 rear port, 3 rear starboard.
    pub fin: u8,
    /// Sphere centre in the fin frame (x aft, y outboard, z up), m.
    pub center_m: [f64; 3],
    /// Sphere radius, m.
    pub radius_m: f64,
    /// true: at its fin now; false: announced.
    pub active: bool,
    /// Clearance to its fin now, m (negative = penetration).
    pub clearance_m: f64,
    /// Time until the encounter starts, s (0 when active).
    pub time_to_encounter_s: f64,
}

/// Everything a frame shows. Build it with `BatchEnv::frame_state` or by hand.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameState {
    /// Simulation time, s.
    pub time_s: f64,
    /// Roll angle φ, rad (positive = starboard down).
    pub roll_rad: f64,
    /// Roll of the passive twin, rad.
    pub passive_roll_rad: f64,
    /// Pair angles [front, rear] (the starboard fins' own angles), rad.
    pub fin_angle_rad: [f64; 2],
    /// Allowed pair-angle intervals [front, rear] the shield enforces on the next command
    /// (`(-max, max)` without an obstacle), rad.
    pub allowed_rad: [(f64, f64); 2],
    /// Mechanical fin angle limit, rad.
    pub max_angle_rad: f64,
    /// Fin chord, span, thickness (m) and stock position (fraction of the chord).
    pub fin_chord_m: f64,
    /// Fin span, m.
    pub fin_span_m: f64,
    /// Fin thickness, m.
    pub fin_thickness_m: f64,
    /// Stock position behind the leading edge, fraction of the chord.
    pub fin_stock_fraction: f64,
    /// Fin moment arm l_f, m (sets the schematic hull's beam).
    pub fin_arm_m: f64,
    /// Ship speed, kn.
    pub speed_kn: f64,
    /// Sea state (0 when Hs/T0 were given directly).
    pub sea_state: i64,
    /// Significant wave height, m.
    pub hs_m: f64,
    /// Modal period, s.
    pub t0_s: f64,
    /// Heading, deg (90 = beam sea).
    pub heading_deg: f64,
    /// Constraint mode.
    pub mode: ConstraintMode,
    /// The sea surface.
    pub surface: Vec<SurfaceComponent>,
    /// The obstacle, if one is announced or at its fin.
    pub obstacle: Option<ObstacleView>,
}

/// A fin's own angle from its pair angle (the port fin moves antisymmetrically).
fn own(pair: f64, fin: usize) -> f64 {
    fins::own_angle(pair, fins::is_starboard(fin as u8))
}

/// A fin's own allowed interval from its pair's.
fn own_interval(pair: (f64, f64), fin: usize) -> (f64, f64) {
    fins::own_to_pair_interval(pair, fins::is_starboard(fin as u8))
}

fn color(rgb: [u8; 3], alpha: f32) -> Color {
    Color::from_rgba8(
        rgb[0],
        rgb[1],
        rgb[2],
        (alpha.clamp(0.0, 1.0) * 255.0).round() as u8,
    )
}

fn paint(rgb: [u8; 3], alpha: f32) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(color(rgb, alpha));
    p.anti_alias = true;
    p
}

fn polygon(pts: &[(f32, f32)]) -> Option<Path> {
    let mut pb = PathBuilder::with_capacity(pts.len() + 1, pts.len());
    let (x0, y0) = *pts.first()?;
    pb.move_to(x0, y0);
    for &(x, y) in &pts[1..] {
        pb.line_to(x, y);
    }
    pb.close();
    pb.finish()
}

fn polyline(pts: &[(f32, f32)]) -> Option<Path> {
    let mut pb = PathBuilder::with_capacity(pts.len(), pts.len());
    let (x0, y0) = *pts.first()?;
    pb.move_to(x0, y0);
    for &(x, y) in &pts[1..] {
        pb.line_to(x, y);
    }
    pb.finish()
}

/// A circular sector from `c` with radius `r` between screen angles `a0` and `a1` (rad,
/// clockwise on screen since y points down).
fn sector(c: (f32, f32), r: f32, a0: f64, a1: f64) -> Option<Path> {
    if a1.is_nan() || a0.is_nan() || a1 <= a0 {
        return None;
    }
    let n = (((a1 - a0) / (PI / 36.0)).ceil() as usize).clamp(2, 72);
    let mut pts = Vec::with_capacity(n + 2);
    pts.push(c);
    for k in 0..=n {
        let a = a0 + (a1 - a0) * k as f64 / n as f64;
        pts.push((c.0 + r * a.cos() as f32, c.1 + r * a.sin() as f32));
    }
    polygon(&pts)
}

/// The schematic hull in body coordinates (y starboard, z up, m): its outline, the bilge
/// root point and outward normal of each fin, for a fin arm `arm_m`.
struct Hull {
    outline: Vec<(f64, f64)>,
    house: Vec<(f64, f64)>,
    /// Root point and span direction (outboard) of each fin, body frame.
    roots: [((f64, f64), (f64, f64)); 4],
}

impl Hull {
    fn new(arm_m: f64) -> Self {
        let b = (0.95 * arm_m).clamp(1.5, 40.0); // half-beam
        let t = 0.6 * b; // draft
        let f = 0.42 * b; // freeboard
        let rb = 0.32 * b; // bilge radius
        let mut stbd = vec![(b, f), (b, -t + rb)];
        for k in 1..=8 {
            let a = -0.5 * PI * f64::from(k) / 8.0;
            stbd.push((b - rb + rb * a.cos(), -t + rb + rb * a.sin()));
        }
        let mut outline = stbd.clone();
        outline.extend(stbd.iter().rev().map(|&(y, z)| (-y, z)));
        let hw = 0.38 * b;
        let hh = 0.45 * b;
        let house = vec![(-hw, f), (hw, f), (hw * 0.85, f + hh), (-hw * 0.85, f + hh)];
        let root = |pair: usize, stbd: bool| {
            let a = ROOT_ANGLE_DEG[pair].to_radians();
            let (y, z) = (b - rb + rb * a.cos(), -t + rb - rb * a.sin());
            let (dy, dz) = (a.cos(), -a.sin());
            if stbd {
                ((y, z), (dy, dz))
            } else {
                ((-y, z), (-dy, dz))
            }
        };
        Hull {
            outline,
            house,
            roots: [root(0, false), root(0, true), root(1, false), root(1, true)],
        }
    }
}

/// Pixel geometry of a frame.
#[derive(Clone, Copy, Debug)]
struct Layout {
    w: f32,
    h: f32,
    /// Height of the cross-section view, px.
    top_h: f32,
    /// px per m in the cross-section view.
    scale: f32,
    /// Roll axis on screen, px.
    origin: (f32, f32),
    /// Text scale (pixels per font pixel).
    text: u32,
}

impl Layout {
    fn new(w: u32, h: u32, arm_m: f64) -> Self {
        let (wf, hf) = (w as f32, h as f32);
        let top_h = (0.7 * hf).round();
        // The view spans ~5.2 half-beams across and ~2.75 vertically.
        let b = (0.95 * arm_m).clamp(1.5, 40.0) as f32;
        let scale = (wf / (5.2 * b)).min(top_h / (2.75 * b));
        Layout {
            w: wf,
            h: hf,
            top_h,
            scale,
            origin: (0.5 * wf, (0.5 * top_h).round()),
            text: ((w / DEFAULT_WIDTH_PX).min(h / DEFAULT_HEIGHT_PX)).max(1),
        }
    }

    /// Body point (y, z) (m) of a hull rolled by `roll` to screen px.
    fn body(&self, roll: f64, (y, z): (f64, f64)) -> (f32, f32) {
        let (s, c) = roll.sin_cos();
        let yw = y * c + z * s;
        let zw = -y * s + z * c;
        self.world((yw, zw))
    }

    fn world(&self, (y, z): (f64, f64)) -> (f32, f32) {
        (
            self.origin.0 + self.scale * y as f32,
            self.origin.1 - self.scale * z as f32,
        )
    }

    /// Inset `j` (fin index): its rectangle (x, y, w, h) px.
    fn inset(&self, j: usize) -> (f32, f32, f32, f32) {
        let iw = self.w / 4.0;
        (j as f32 * iw, self.top_h, iw, self.h - self.top_h)
    }

    /// Stock position and px per m of inset `j` for a fin of chord `chord_m`.
    fn inset_frame(&self, j: usize, chord_m: f64) -> ((f32, f32), f32) {
        let (x, y, w, h) = self.inset(j);
        let s = (0.78 * w / (1.45 * chord_m as f32)).min(0.62 * h / (0.95 * chord_m as f32));
        ((x + 0.42 * w, y + 0.6 * h), s)
    }
}

/// Draws frames of one size; reuse it for many frames.
pub struct Renderer {
    pixmap: Pixmap,
    /// Clip masks of the four side views (built once per size).
    masks: Vec<Mask>,
    width: u32,
    height: u32,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("width", &self.width)
            .field("height", &self.height)
            .finish()
    }
}

/// Checks a frame size.
pub fn check_size(width: u32, height: u32) -> Result<(), EnvError> {
    for (argument, v, min) in [
        ("width", width, MIN_WIDTH_PX),
        ("height", height, MIN_HEIGHT_PX),
    ] {
        if !(min..=MAX_SIZE_PX).contains(&v) {
            return Err(EnvError::InvalidArgument {
                argument,
                message: format!("{v} px is outside [{min}, {MAX_SIZE_PX}]"),
            });
        }
    }
    Ok(())
}

impl Renderer {
    /// A renderer of `width` × `height` px frames (width in [480, 4096], height in
    /// [320, 4096]).
    pub fn new(width: u32, height: u32) -> Result<Self, EnvError> {
        check_size(width, height)?;
        let pixmap = Pixmap::new(width, height).ok_or(EnvError::InvalidArgument {
            argument: "width",
            message: format!("cannot allocate a {width}×{height} frame"),
        })?;
        // The masks depend on the layout, which depends on the fin arm only through the
        // cross-section's scale, not the insets: build them for any arm.
        let lay = Layout::new(width, height, 4.5);
        let mut masks = Vec::with_capacity(4);
        for j in 0..4 {
            let (x, y, w, h) = lay.inset(j);
            let mut m = Mask::new(width, height).ok_or(EnvError::InvalidArgument {
                argument: "width",
                message: format!("cannot allocate a {width}×{height} frame"),
            })?;
            if let Some(r) = Rect::from_xywh(x, y, w, h) {
                m.fill_path(
                    &PathBuilder::from_rect(r),
                    FillRule::Winding,
                    false,
                    Transform::identity(),
                );
            }
            masks.push(m);
        }
        Ok(Renderer {
            pixmap,
            masks,
            width,
            height,
        })
    }

    /// Frame width, px.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Frame height, px.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Bytes of one RGB frame (height × width × 3).
    pub fn frame_len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Draws `s` and writes it as RGB rows (height × width × 3 bytes) to `out`.
    ///
    /// # Panics
    /// If `out.len()` is not [`Renderer::frame_len`].
    pub fn render_into(&mut self, s: &FrameState, out: &mut [u8]) {
        assert_eq!(
            out.len(),
            self.frame_len(),
            "render_into: wrong buffer length"
        );
        self.draw(s);
        for (o, p) in out
            .chunks_exact_mut(3)
            .zip(self.pixmap.data().chunks_exact(4))
        {
            // Every pixel is opaque (the background is), so premultiplied = straight.
            o.copy_from_slice(&p[..3]);
        }
    }

    /// Draws `s` and returns the RGB frame (height × width × 3 bytes).
    pub fn render(&mut self, s: &FrameState) -> Vec<u8> {
        let mut out = vec![0; self.frame_len()];
        self.render_into(s, &mut out);
        out
    }

    /// The circles (centre x, centre y, radius; px) where the obstacle of `s` is drawn: in
    /// the cross-section view and in its fin's side view. Empty without an obstacle.
    pub fn obstacle_circles_px(&self, s: &FrameState) -> Vec<(f32, f32, f32)> {
        let Some(o) = s.obstacle else {
            return Vec::new();
        };
        let lay = Layout::new(self.width, self.height, s.fin_arm_m);
        let hull = Hull::new(s.fin_arm_m);
        let j = usize::from(o.fin.min(3));
        let (c, r) = obstacle_body(&hull, j, &o);
        let main = lay.body(s.roll_rad, c);
        let (stock, si) = lay.inset_frame(j, s.fin_chord_m);
        vec![
            (main.0, main.1, r as f32 * lay.scale),
            (
                stock.0 + si * o.center_m[0] as f32,
                stock.1 - si * o.center_m[2] as f32,
                si * o.radius_m as f32,
            ),
        ]
    }

    fn draw(&mut self, s: &FrameState) {
        let lay = Layout::new(self.width, self.height, s.fin_arm_m);
        let hull = Hull::new(s.fin_arm_m);
        let pm = &mut self.pixmap;
        let id = Transform::identity();
        pm.fill(Color::from_rgba8(222, 236, 247, 255));

        // Sea: opaque below the surface line, then the ship, then a translucent film of
        // water over what is submerged.
        let surf = surface_line(s, &lay);
        let mut sea = surf.clone();
        sea.push((lay.w, lay.top_h));
        sea.push((0.0, lay.top_h));
        let sea_path = polygon(&sea);
        if let Some(p) = &sea_path {
            pm.fill_path(p, &paint([41, 104, 158], 1.0), FillRule::Winding, id, None);
        }

        // Ship.
        let to_px = |pts: &[(f64, f64)], roll_rad: f64| -> Vec<_> {
            pts.iter().map(|&p| lay.body(roll_rad, p)).collect()
        };
        let hull_px = to_px(&hull.outline, s.roll_rad);
        let house_px = to_px(&hull.house, s.roll_rad);
        if let Some(p) = polygon(&house_px) {
            pm.fill_path(
                &p,
                &paint([236, 236, 230], 1.0),
                FillRule::Winding,
                id,
                None,
            );
            stroke(pm, &p, [60, 60, 60], 1.0, 1.0, None);
        }
        if let Some(p) = polygon(&hull_px) {
            pm.fill_path(&p, &paint([96, 100, 108], 1.0), FillRule::Winding, id, None);
            stroke(pm, &p, [30, 30, 34], 1.0, 1.5, None);
        }
        for j in 0..4 {
            let rgb = if j < 2 { FRONT_RGB } else { REAR_RGB };
            let th = own(s.fin_angle_rad[j / 2], j);
            if let Some(p) = fin_silhouette(s, &hull, &lay, j, th) {
                pm.fill_path(&p, &paint(rgb, 1.0), FillRule::Winding, id, None);
                stroke(pm, &p, [20, 20, 40], 1.0, 1.0, None);
            }
        }
        if let Some(o) = &s.obstacle {
            let j = usize::from(o.fin.min(3));
            let (c, r) = obstacle_body(&hull, j, o);
            let (x, y) = lay.body(s.roll_rad, c);
            draw_obstacle(pm, (x, y), r as f32 * lay.scale, o);
        }
        if let Some(p) = &sea_path {
            pm.fill_path(p, &paint([41, 104, 158], 0.28), FillRule::Winding, id, None);
        }
        if let Some(p) = polyline(&surf) {
            stroke(pm, &p, [16, 60, 110], 1.0, 1.5, None);
        }
        // The passive twin: dashed outline.
        if let Some(p) = polygon(&to_px(&hull.outline, s.passive_roll_rad)) {
            stroke(pm, &p, [70, 70, 70], 0.75, 1.2, Some(5.0));
        }
        // Roll axis.
        if let Some(p) = PathBuilder::from_circle(lay.origin.0, lay.origin.1, 2.5) {
            pm.fill_path(
                &p,
                &paint([250, 250, 250], 1.0),
                FillRule::Winding,
                id,
                None,
            );
        }

        // Side views of the fins.
        for (j, mask) in self.masks.iter().enumerate() {
            draw_inset(pm, s, &lay, j, mask);
        }

        // Text.
        let t = lay.text;
        let lh = 10 * t as i32;
        let deg = |r: f64| r.to_degrees();
        let sea_txt = if s.sea_state > 0 {
            format!("SS{} ", s.sea_state)
        } else {
            String::new()
        };
        let mode = match s.mode {
            ConstraintMode::Project => "project",
            ConstraintMode::Penalize => "penalize",
            ConstraintMode::Terminate => "terminate",
        };
        let dark = [20, 24, 30];
        text(
            pm,
            6,
            6,
            t,
            dark,
            &format!(
                "t {:6.1} s   \u{3c6} {:+5.1}\u{b0}   passive {:+5.1}\u{b0}",
                s.time_s,
                deg(s.roll_rad),
                deg(s.passive_roll_rad)
            ),
        );
        text(
            pm,
            6,
            6 + lh,
            t,
            dark,
            &format!(
                "{:.1} kn  {}Hs {:.1} m  T0 {:.1} s  \u{3b2} {:.0}\u{b0}",
                s.speed_kn, sea_txt, s.hs_m, s.t0_s, s.heading_deg
            ),
        );
        let ob = match &s.obstacle {
            None => String::from("no obstacle"),
            Some(o) if o.active => format!(
                "obstacle at {}, {:.2} m clear",
                FIN_NAMES[usize::from(o.fin.min(3))],
                o.clearance_m
            ),
            Some(o) => format!(
                "obstacle at {} in {:.1} s",
                FIN_NAMES[usize::from(o.fin.min(3))],
                o.time_to_encounter_s
            ),
        };
        text(pm, 6, 6 + 2 * lh, t, dark, &format!("{mode}: {ob}"));
        // Legend, top right.
        let lx = lay.w as i32 - 107 * t as i32 - 6; // swatch (11 px) + 12 characters
        for (k, (rgb, name)) in [
            (FRONT_RGB, "front pair"),
            (REAR_RGB, "rear pair"),
            ([70, 70, 70], "passive twin"),
        ]
        .iter()
        .enumerate()
        {
            let y = 6 + k as i32 * lh;
            if let Some(r) = Rect::from_xywh(lx as f32, y as f32, 8.0 * t as f32, 8.0 * t as f32) {
                pm.fill_rect(r, &paint(*rgb, 1.0), id, None);
            }
            text(pm, lx + 11 * t as i32, y, t, dark, name);
        }
    }
}

/// Centre (body frame, m) and radius (m) of the obstacle of fin `j` in the cross-section.
fn obstacle_body(hull: &Hull, j: usize, o: &ObstacleView) -> ((f64, f64), f64) {
    let ((ry, rz), (dy, dz)) = hull.roots[j];
    // Fin-frame z is "up" for every fin: the outward normal rotated towards the deck.
    let (ny, nz) = if j % 2 == 1 { (-dz, dy) } else { (dz, -dy) };
    let [_, y, z] = o.center_m;
    ((ry + y * dy + z * ny, rz + y * dz + z * nz), o.radius_m)
}

/// The silhouette of fin `j` at own angle `th` seen along the ship, px.
fn fin_silhouette(s: &FrameState, hull: &Hull, lay: &Layout, j: usize, th: f64) -> Option<Path> {
    let ((ry, rz), (dy, dz)) = hull.roots[j];
    let (ny, nz) = if j % 2 == 1 { (-dz, dy) } else { (dz, -dy) };
    let (sn, cs) = th.sin_cos();
    let xl = -s.fin_stock_fraction * s.fin_chord_m;
    let xt = (1.0 - s.fin_stock_fraction) * s.fin_chord_m;
    let ht = 0.5 * s.fin_thickness_m;
    // Fin-frame z of the rotated profile's corners: −x sin θ + z cos θ.
    let zs = [xl, xt]
        .into_iter()
        .flat_map(|x| [-ht, ht].map(|z| -x * sn + z * cs));
    let (zmin, zmax) = zs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| {
        (a.min(z), b.max(z))
    });
    let y0 = -0.15 * s.fin_span_m; // start inside the hull: no gap at the root
    let pt = |y: f64, z: f64| lay.body(s.roll_rad, (ry + y * dy + z * ny, rz + y * dz + z * nz));
    polygon(&[
        pt(y0, zmin),
        pt(s.fin_span_m, zmin),
        pt(s.fin_span_m, zmax),
        pt(y0, zmax),
    ])
}

fn draw_obstacle(pm: &mut Pixmap, c: (f32, f32), r: f32, o: &ObstacleView) {
    let Some(p) = PathBuilder::from_circle(c.0, c.1, r.max(1.0)) else {
        return;
    };
    let id = Transform::identity();
    if o.active {
        pm.fill_path(&p, &paint(ACTIVE_RGB, 0.85), FillRule::Winding, id, None);
        let w = if o.clearance_m < 0.0 { 3.0 } else { 1.5 };
        stroke(pm, &p, [110, 0, 0], 1.0, w, None);
    } else {
        pm.fill_path(&p, &paint(WARNING_RGB, 0.45), FillRule::Winding, id, None);
        stroke(pm, &p, WARNING_RGB, 1.0, 1.5, Some(4.0));
    }
}

fn stroke(pm: &mut Pixmap, p: &Path, rgb: [u8; 3], alpha: f32, width: f32, dash: Option<f32>) {
    let stroke = Stroke {
        width,
        line_cap: LineCap::Butt,
        line_join: LineJoin::Round,
        dash: dash.and_then(|d| StrokeDash::new(vec![d, d], 0.0)),
        ..Stroke::default()
    };
    pm.stroke_path(p, &paint(rgb, alpha), &stroke, Transform::identity(), None);
}

/// The surface line across the whole width, px.
fn surface_line(s: &FrameState, lay: &Layout) -> Vec<(f32, f32)> {
    let step = 4.0 * lay.text as f32;
    let n = (lay.w / step).ceil() as usize;
    (0..=n)
        .map(|k| {
            let x = (k as f32 * step).min(lay.w);
            let y_m = f64::from((x - lay.origin.0) / lay.scale);
            let eta: f64 = s
                .surface
                .iter()
                .map(|c| -c.amplitude_m * (c.phase_rad + c.wavenumber_rad_m * y_m).cos())
                .sum();
            let (_, py) = lay.world((y_m, eta));
            (x, py.clamp(0.0, lay.top_h))
        })
        .collect()
}

fn draw_inset(pm: &mut Pixmap, s: &FrameState, lay: &Layout, j: usize, mask: &Mask) {
    let id = Transform::identity();
    let (x, y, w, h) = lay.inset(j);
    let Some(rect) = Rect::from_xywh(x, y, w, h) else {
        return;
    };
    pm.fill_rect(rect, &paint([246, 246, 243], 1.0), id, None);
    let (c, si) = lay.inset_frame(j, s.fin_chord_m);
    let chord = s.fin_chord_m as f32 * si;
    let m = s.max_angle_rad;
    let (lo, hi) = own_interval(s.allowed_rad[j / 2], j);
    let (lo, hi) = (lo.max(-m), hi.min(m));
    let rt = 0.8 * chord + 6.0;
    let rl = (0.35 * chord).max(10.0);
    // Screen angle of the trailing edge = own angle; of the leading edge = own angle + π.
    for (a0, a1, rgb) in [
        (-m, lo, [247, 196, 196]),
        (hi, m, [247, 196, 196]),
        (lo, hi, [196, 232, 196]),
    ] {
        for (off, r) in [(0.0, rt), (PI, rl)] {
            if let Some(p) = sector(c, r, a0 + off, a1 + off) {
                pm.fill_path(&p, &paint(rgb, 1.0), FillRule::Winding, id, None);
            }
        }
    }
    // Mechanical limits.
    for a in [-m, m] {
        for (off, r) in [(0.0, rt), (PI, rl)] {
            let e = (
                c.0 + r * (a + off).cos() as f32,
                c.1 + r * (a + off).sin() as f32,
            );
            if let Some(p) = polyline(&[c, e]) {
                stroke(pm, &p, [120, 120, 120], 1.0, 1.0, None);
            }
        }
    }
    if let Some(o) = &s.obstacle {
        if usize::from(o.fin) == j {
            let oc = (
                c.0 + si * o.center_m[0] as f32,
                c.1 - si * o.center_m[2] as f32,
            );
            // Clipped to the inset.
            let r = (si * o.radius_m as f32).max(1.0);
            if let Some(p) = PathBuilder::from_circle(oc.0, oc.1, r) {
                let (rgb, a) = if o.active {
                    (ACTIVE_RGB, 0.85)
                } else {
                    (WARNING_RGB, 0.45)
                };
                pm.fill_path(&p, &paint(rgb, a), FillRule::Winding, id, Some(mask));
            }
        }
    }
    // The fin's chord profile at its own angle, rotated about the stock.
    let th = own(s.fin_angle_rad[j / 2], j);
    let (sn, cs) = th.sin_cos();
    let xl = -s.fin_stock_fraction * s.fin_chord_m;
    let xt = (1.0 - s.fin_stock_fraction) * s.fin_chord_m;
    let ht = 0.5 * s.fin_thickness_m;
    let corner = |xb: f64, zb: f64| {
        let (xf, zf) = (xb * cs + zb * sn, -xb * sn + zb * cs);
        (c.0 + si * xf as f32, c.1 - si * zf as f32)
    };
    let rgb = if j < 2 { FRONT_RGB } else { REAR_RGB };
    if let Some(p) = polygon(&[
        corner(xl, -ht),
        corner(xt, -ht),
        corner(xt, ht),
        corner(xl, ht),
    ]) {
        pm.fill_path(&p, &paint(rgb, 1.0), FillRule::Winding, id, None);
        stroke(pm, &p, [20, 20, 40], 1.0, 1.0, None);
    }
    if let Some(p) = PathBuilder::from_circle(c.0, c.1, 2.0) {
        pm.fill_path(
            &p,
            &paint([250, 250, 250], 1.0),
            FillRule::Winding,
            id,
            None,
        );
    }
    // Frame and labels.
    stroke(
        pm,
        &PathBuilder::from_rect(rect),
        [170, 170, 170],
        1.0,
        1.0,
        None,
    );
    let t = lay.text;
    let xi = x as i32 + 4;
    // Labels that fit the side view: 17 characters of 8·t px need 144·t px.
    let wide = w >= 144.0 * t as f32;
    let name = if wide { FIN_NAMES[j] } else { FIN_SHORT[j] };
    text(
        pm,
        xi,
        y as i32 + 4,
        t,
        rgb,
        &format!("{name} {:+5.1}\u{b0}", th.to_degrees()),
    );
    let range = format!("[{:+.0},{:+.0}]\u{b0}", lo.to_degrees(), hi.to_degrees());
    text(
        pm,
        xi,
        (y + h) as i32 - 12 * t as i32,
        t,
        [110, 110, 110],
        &if wide { format!("<bow {range}") } else { range },
    );
}

fn glyph(ch: char) -> [u8; 8] {
    let u = ch as usize;
    match u {
        0..=0x7f => BASIC_LEGACY[u],
        0xa0..=0xff => LATIN_LEGACY[u - 0xa0],
        0x390..=0x3c9 => GREEK_LEGACY[u - 0x390],
        _ => BASIC_LEGACY[usize::from(b'?')],
    }
}

/// Writes `s` at (x, y) px in the 8×8 font scaled by `scale`, opaque `rgb`; clipped to the
/// pixmap.
fn text(pm: &mut Pixmap, x: i32, y: i32, scale: u32, rgb: [u8; 3], s: &str) {
    let (w, h) = (pm.width() as i32, pm.height() as i32);
    let sc = scale as i32;
    let data = pm.data_mut();
    for (k, ch) in s.chars().enumerate() {
        let g = glyph(ch);
        let gx = x + k as i32 * 8 * sc;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..8 {
                if bits >> col & 1 == 0 {
                    continue;
                }
                for dy in 0..sc {
                    for dx in 0..sc {
                        let px = gx + col * sc + dx;
                        let py = y + row as i32 * sc + dy;
                        if px < 0 || py < 0 || px >= w || py >= h {
                            continue;
                        }
                        let o = 4 * (py as usize * w as usize + px as usize);
                        data[o..o + 4].copy_from_slice(&[rgb[0], rgb[1], rgb[2], 255]);
                    }
                }
            }
        }
    }
}

impl BatchEnv {
    /// What a frame of env `i` shows now (see the [module docs](self)).
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn frame_state(&self, i: usize) -> FrameState {
        let cfg = self.config(i);
        let info = self.info(i);
        let ep = self.episode_params(i);
        let t = info.time_s;
        let (sb, _) = ep.heading_deg.to_radians().sin_cos();
        let g = cfg.sim.gravity_m_s2;
        let surface = if sb.abs() < 1e-6 {
            Vec::new()
        } else {
            self.wave_components(i)
                .iter()
                .map(|c| {
                    let kappa = c.omega * c.omega / g * sb;
                    SurfaceComponent {
                        amplitude_m: c.slope_amp / kappa,
                        wavenumber_rad_m: kappa,
                        phase_rad: c.omega_e * t + c.phase,
                    }
                })
                .collect()
        };
        let obstacle = (info.obstacle_active || info.obstacle_warning).then(|| {
            let start = self.encounter(i).map_or(t, |e| e.start_s);
            ObstacleView {
                fin: info.obstacle_fin.clamp(0, 3) as u8,
                center_m: info.obstacle_center_m,
                radius_m: info.obstacle_radius_m,
                active: info.obstacle_active,
                clearance_m: info.clearance_m,
                time_to_encounter_s: (start - t).max(0.0),
            }
        });
        let f = &cfg.fins;
        FrameState {
            time_s: t,
            roll_rad: info.roll_rad,
            passive_roll_rad: info.passive_roll_rad,
            fin_angle_rad: info.fin_angle_rad,
            allowed_rad: self.allowed_intervals(i),
            max_angle_rad: f.max_angle_deg.to_radians(),
            fin_chord_m: f.chord_m,
            fin_span_m: f.span_m,
            fin_thickness_m: f.thickness_m,
            fin_stock_fraction: f.stock_fraction,
            fin_arm_m: f.arm_m,
            speed_kn: ep.speed_kn,
            sea_state: ep.sea_state,
            hs_m: ep.hs_m,
            t0_s: ep.t0_s,
            heading_deg: ep.heading_deg,
            mode: cfg.constraint.mode,
            surface,
            obstacle,
        }
    }

    /// RGB frames of the envs `indices` (any order, repeats allowed), `width` × `height` px
    /// each: `indices.len() × height × width × 3` bytes, frame-major. Drawn on the batch's
    /// threads when there are several frames. Allocates its renderers; to draw many
    /// frames, keep them with [`BatchEnv::render_with`].
    pub fn render(&self, indices: &[usize], width: u32, height: u32) -> Result<Vec<u8>, EnvError> {
        self.render_with(indices, width, height, &mut Vec::new())
    }

    /// [`BatchEnv::render`] reusing the renderers in `cache` (one per thread; those of
    /// another size are replaced): a frame then allocates nothing but its output.
    pub fn render_with(
        &self,
        indices: &[usize],
        width: u32,
        height: u32,
        cache: &mut Vec<Renderer>,
    ) -> Result<Vec<u8>, EnvError> {
        check_size(width, height)?;
        for &i in indices {
            if i >= self.num_envs() {
                return Err(EnvError::IndexOutOfRange {
                    argument: "indices",
                    index: i,
                    num_envs: self.num_envs(),
                });
            }
            if !self.env_started(i) {
                return Err(EnvError::RenderBeforeReset);
            }
        }
        let len = width as usize * height as usize * 3;
        let total = indices
            .len()
            .checked_mul(len)
            .filter(|&t| t <= MAX_RENDER_BYTES)
            .ok_or_else(|| EnvError::InvalidArgument {
                argument: "indices",
                message: format!(
                    "{} frames of {width} × {height} px are more than the limit of \
                     {MAX_RENDER_BYTES} bytes per call: render fewer envs at a time",
                    indices.len()
                ),
            })?;
        let mut out = crate::error::try_vec(total, 0u8, "indices", "the frames")?;
        if indices.is_empty() {
            return Ok(out);
        }
        let pool = self.pool().filter(|_| indices.len() > 1);
        let parts = pool
            .map_or(1, |p| p.current_num_threads() + 1)
            .min(indices.len());
        cache.retain(|r| r.width() == width && r.height() == height);
        while cache.len() < parts {
            cache.push(Renderer::new(width, height)?);
        }
        let states: Vec<FrameState> = indices.iter().map(|&i| self.frame_state(i)).collect();
        let work = |r: &mut Renderer, frames: &mut [u8], states: &[FrameState]| {
            for (buf, s) in frames.chunks_exact_mut(len).zip(states) {
                r.render_into(s, buf);
            }
        };
        let per = indices.len().div_ceil(parts);
        let mut jobs: Vec<_> = cache
            .iter_mut()
            .zip(out.chunks_mut(per * len).zip(states.chunks(per)))
            .collect();
        match pool {
            Some(pool) if jobs.len() > 1 => {
                let (first, rest) = jobs.split_at_mut(1);
                pool.in_place_scope(|scope| {
                    for (r, (f, s)) in rest.iter_mut() {
                        scope.spawn(move |_| work(r, f, s));
                    }
                    let (r, (f, s)) = &mut first[0];
                    work(r, f, s);
                });
            }
            _ => {
                for (r, (f, s)) in jobs.iter_mut() {
                    work(r, f, s);
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn state() -> FrameState {
        FrameState {
            time_s: 12.3,
            roll_rad: 0.1,
            passive_roll_rad: 0.2,
            fin_angle_rad: [0.1, -0.05],
            allowed_rad: [(-0.349, 0.349); 2],
            max_angle_rad: 0.349,
            fin_chord_m: 2.49,
            fin_span_m: 1.6,
            fin_thickness_m: 0.3,
            fin_stock_fraction: 0.2,
            fin_arm_m: 4.5,
            speed_kn: 12.0,
            sea_state: 5,
            hs_m: 3.3,
            t0_s: 9.7,
            heading_deg: 90.0,
            mode: ConstraintMode::Project,
            surface: vec![SurfaceComponent {
                amplitude_m: 1.0,
                wavenumber_rad_m: 0.05,
                phase_rad: 0.3,
            }],
            obstacle: None,
        }
    }

    #[test]
    fn size_is_checked() {
        assert!(Renderer::new(600, 400).is_ok());
        let e = Renderer::new(100, 400).unwrap_err();
        assert!(e.to_string().contains("width"), "{e}");
        let e = Renderer::new(600, 5000).unwrap_err();
        assert!(e.to_string().contains("height"), "{e}");
    }

    #[test]
    fn frame_has_shape_and_is_deterministic() {
        let mut r = Renderer::new(600, 400).unwrap();
        let a = r.render(&state());
        assert_eq!(a.len(), 600 * 400 * 3);
        let mut r2 = Renderer::new(600, 400).unwrap();
        // A different frame in between must not leave traces.
        let mut other = state();
        other.roll_rad = -0.3;
        let _ = r2.render(&other);
        assert_eq!(a, r2.render(&state()));
    }

    #[test]
    fn glyphs_cover_the_overlay() {
        for ch in "t φ β ° +-.:[]<".chars() {
            assert!(ch == ' ' || glyph(ch) != [0; 8], "{ch:?} has no glyph");
        }
    }
}
