//! The integrator's hot loops, written as array operations over the lanes of a block of `L`
//! envs so that the compiler vectorises them, and compiled three times (baseline x86-64, AVX2,
//! AVX-512) with the widest one the CPU has picked at run time:
//! - `fill_slopes`: α_m at many half-substeps ahead from the wave phasor bank (temporal
//!   blocking: the bank is streamed once per [`crate::waves::SLOPE_BLOCK_STEPS`] steps, not
//!   once per step);
//! - `integrate`: RK4 over one control step, with the uncertainty phasor, for the ship
//!   and its passive twin.
//!
//! Every lane's arithmetic is the same sequence of IEEE operations whatever `L` and the
//! instruction set: no fused multiply-add (Rust never contracts), clamps as explicit
//! compare-and-select (no `maxnum`, whose choice between ±0 is left to the back end; see
//! [`crate::fins`]' servo and stall), sums
//! in a fixed order. So results are bit-identical across block sizes, SIMD levels and
//! machines of the same architecture (tested).

use serde::{Deserialize, Serialize};

use crate::fins::{servo, stalled};
use crate::waves::bank_planes;

/// Instruction-set level of the kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    /// The baseline of the build target.
    Baseline,
    /// x86-64 with AVX2.
    Avx2,
    /// x86-64 with AVX-512F.
    Avx512,
}

impl Simd {
    /// The widest level this CPU supports.
    pub fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Simd::Avx2;
            }
        }
        Simd::Baseline
    }

    /// Every level this CPU supports, narrowest first.
    pub fn available() -> Vec<Simd> {
        let mut v = vec![Simd::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                v.push(Simd::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                v.push(Simd::Avx512);
            }
        }
        v
    }
}

/// Hot integrator state of `L` envs (struct of arrays).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct Block<const L: usize> {
    #[serde(with = "crate::serde_lanes::lane")]
    pub roll: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub rate: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub proll: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub prate: [f64; L],
    /// Actual pair angles at the start of the step (updated to its end).
    #[serde(with = "crate::serde_lanes::lane_pairs")]
    pub fin: [[f64; L]; 2],
    /// Pair angles at the start of the current step.
    #[serde(with = "crate::serde_lanes::lane_pairs")]
    pub fin_prev: [[f64; L]; 2],
    /// Commands of the current step.
    #[serde(with = "crate::serde_lanes::lane_pairs")]
    pub cmd: [[f64; L]; 2],
    /// α_m now.
    #[serde(with = "crate::serde_lanes::lane")]
    pub alpha: [f64; L],
    /// f now, and its phasor and rotation.
    #[serde(with = "crate::serde_lanes::lane")]
    pub unc: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub unc_re: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub unc_im: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub unc_rot_re: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub unc_rot_im: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub inv_i: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub b1: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub b2: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub c1: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub c2: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub c3: [f64; L],
    /// Pair moment per rad of effective angle, N·m/rad.
    #[serde(with = "crate::serde_lanes::lane")]
    pub gain: [f64; L],
    /// l_f / v, s.
    #[serde(with = "crate::serde_lanes::lane")]
    pub lv: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub stall: [f64; L],
    /// Ship speed, m/s (observation only).
    #[serde(with = "crate::serde_lanes::lane")]
    pub speed: [f64; L],
    /// Fin rate limit, rad/s (0 for unlimited lanes, whose `unlimited` is set).
    #[serde(with = "crate::serde_lanes::lane")]
    pub rate_lim: [f64; L],
    #[serde(with = "crate::serde_lanes::lane")]
    pub unlimited: [bool; L],
}

impl<const L: usize> Block<L> {
    /// A block whose lanes hold a state that stays at rest (unused lanes).
    pub fn inert() -> Self {
        Block {
            roll: [0.0; L],
            rate: [0.0; L],
            proll: [0.0; L],
            prate: [0.0; L],
            fin: [[0.0; L]; 2],
            fin_prev: [[0.0; L]; 2],
            cmd: [[0.0; L]; 2],
            alpha: [0.0; L],
            unc: [0.0; L],
            unc_re: [0.0; L],
            unc_im: [0.0; L],
            unc_rot_re: [1.0; L],
            unc_rot_im: [0.0; L],
            inv_i: [1.0; L],
            b1: [0.0; L],
            b2: [0.0; L],
            c1: [1.0; L],
            c2: [0.0; L],
            c3: [0.0; L],
            gain: [0.0; L],
            lv: [0.0; L],
            stall: [1.0; L],
            speed: [0.0; L],
            rate_lim: [0.0; L],
            unlimited: [false; L],
        }
    }
}

/// Fin angle of pair `p`, lane `l`, at time `tau` into the step: the rate-limited servo
/// of [`crate::fins`] (the command at once without a rate limit).
#[inline(always)]
pub(crate) fn fin_at<const L: usize>(b: &Block<L>, p: usize, l: usize, tau: f64) -> f64 {
    let travel = if b.unlimited[l] {
        f64::INFINITY
    } else {
        b.rate_lim[l] * tau
    };
    servo(b.fin_prev[p][l], b.cmd[p][l], travel)
}

/// Fin angles of both pairs, all lanes, at time `tau`.
#[inline(always)]
fn fins_at<const L: usize>(b: &Block<L>, tau: f64) -> [[f64; L]; 2] {
    let mut out = [[0.0; L]; 2];
    for (p, o) in out.iter_mut().enumerate() {
        for (l, x) in o.iter_mut().enumerate() {
            *x = fin_at(b, p, l, tau);
        }
    }
    out
}

/// The hull's own roll moment of lane `l`, N·m: damping, restoring and the wave moment
/// −C1·α_m, shared by the ship and its passive twin.
#[inline(always)]
fn hull_moment<const L: usize>(b: &Block<L>, l: usize, x: f64, v: f64, alpha: f64) -> f64 {
    let x2 = x * x;
    let restoring = x * (b.c1[l] + x2 * (b.c2[l] + x2 * b.c3[l]));
    let damping = v * (b.b1[l] + b.b2[l] * v.abs());
    -damping - restoring - b.c1[l] * alpha
}

/// Roll acceleration of the ship with fins at pair angles `d`, every lane.
#[inline(always)]
fn accel_fins<const L: usize>(
    b: &Block<L>,
    x: &[f64; L],
    v: &[f64; L],
    alpha: &[f64; L],
    f: &[f64; L],
    d: &[[f64; L]; 2],
) -> [f64; L] {
    let mut out = [0.0; L];
    for l in 0..L {
        let (x, v) = (x[l], v[l]);
        let mut m = hull_moment(b, l, x, v, alpha[l]);
        let induced = v * b.lv[l];
        let stall = b.stall[l];
        let ef = stalled(d[0][l] + induced, stall);
        let er = stalled(d[1][l] + induced, stall);
        m -= b.gain[l] * (ef + er);
        out[l] = m * b.inv_i[l] + f[l];
    }
    out
}

/// Roll acceleration of the passive twin (no fins), every lane.
#[inline(always)]
fn accel_bare<const L: usize>(
    b: &Block<L>,
    x: &[f64; L],
    v: &[f64; L],
    alpha: &[f64; L],
    f: &[f64; L],
) -> [f64; L] {
    let mut out = [0.0; L];
    for l in 0..L {
        let m = hull_moment(b, l, x[l], v[l], alpha[l]);
        out[l] = m * b.inv_i[l] + f[l];
    }
    out
}

#[inline(always)]
fn axpy<const L: usize>(y: &[f64; L], a: f64, x: &[f64; L]) -> [f64; L] {
    let mut out = [0.0; L];
    for l in 0..L {
        out[l] = y[l] + a * x[l];
    }
    out
}

/// One RK4 step of size `h` for the state (x, v) with the accelerations at the three stage
/// times given by `acc(stage, x, v)` (stage 0: start, 1: middle, 2: end).
#[inline(always)]
fn rk4<const L: usize>(
    x: &mut [f64; L],
    v: &mut [f64; L],
    h: f64,
    mut acc: impl FnMut(usize, &[f64; L], &[f64; L]) -> [f64; L],
) {
    let half = 0.5 * h;
    let k1x = *v;
    let k1v = acc(0, x, v);
    let k2x = axpy(v, half, &k1v);
    let k2v = acc(1, &axpy(x, half, &k1x), &k2x);
    let k3x = axpy(v, half, &k2v);
    let k3v = acc(1, &axpy(x, half, &k2x), &k3x);
    let k4x = axpy(v, h, &k3v);
    let k4v = acc(2, &axpy(x, h, &k3x), &k4x);
    for l in 0..L {
        x[l] += h / 6.0 * (k1x[l] + 2.0 * k2x[l] + 2.0 * k3x[l] + k4x[l]);
        v[l] += h / 6.0 * (k1v[l] + 2.0 * k2v[l] + 2.0 * k3v[l] + k4v[l]);
    }
}

/// Rotates every wave phasor of a block `out.len()` times by its half-substep rotation, one
/// pass over the components with each phasor held in registers, and writes α_m after each
/// rotation to `out` (the sum over the components, in component order). The phasors are left
/// `out.len()` half-substeps ahead. Every lane's sequence of operations is the one a
/// rotation per half-substep would do, so the values are those of stepping one at a time.
#[inline(always)]
fn fill_slopes_impl<const L: usize>(w: &mut [f64], k: usize, out: &mut [[f64; L]]) {
    for o in out.iter_mut() {
        *o = [0.0; L];
    }
    let g = k - k % SLOPE_GROUP;
    fill_group::<L, SLOPE_GROUP>(w, k, 0..g, out);
    for i in g..k {
        fill_group::<L, 1>(w, k, i..i + 1, out);
    }
}

/// Components rotated together in [`fill_slopes_impl`]: their phasors stay in registers
/// through every half-substep, and each sum is loaded and stored once per group.
const SLOPE_GROUP: usize = 4;

/// [`fill_slopes_impl`] for the components `range` (a multiple of `G` long), `G` at a time;
/// each sum receives the components one after another, in order (the same additions as one
/// component at a time).
#[inline(always)]
fn fill_group<const L: usize, const G: usize>(
    w: &mut [f64],
    k: usize,
    range: std::ops::Range<usize>,
    out: &mut [[f64; L]],
) {
    let (re, im, rr, ri) = bank_planes(w, k, L);
    let mut i0 = range.start;
    while i0 < range.end {
        let mut a = [[0.0; L]; G];
        let mut b = [[0.0; L]; G];
        let mut cr = [[0.0; L]; G];
        let mut sr = [[0.0; L]; G];
        for j in 0..G {
            let at = (i0 + j) * L;
            a[j].copy_from_slice(&re[at..at + L]);
            b[j].copy_from_slice(&im[at..at + L]);
            cr[j].copy_from_slice(&rr[at..at + L]);
            sr[j].copy_from_slice(&ri[at..at + L]);
        }
        // Lanes innermost, so that each line is one vector operation.
        for s in out.iter_mut() {
            let mut acc = *s;
            for j in 0..G {
                for l in 0..L {
                    let nr = a[j][l] * cr[j][l] - b[j][l] * sr[j][l];
                    let ni = a[j][l] * sr[j][l] + b[j][l] * cr[j][l];
                    a[j][l] = nr;
                    b[j][l] = ni;
                    acc[l] += ni;
                }
            }
            *s = acc;
        }
        for j in 0..G {
            let at = (i0 + j) * L;
            re[at..at + L].copy_from_slice(&a[j]);
            im[at..at + L].copy_from_slice(&b[j]);
        }
        i0 += G;
    }
}

/// [`fill_slopes_impl`] for lane `lane` only (after a reset of that lane): the same
/// operations, one lane at a time; the other lanes of `out` are left as they are.
pub(crate) fn fill_slopes_lane<const L: usize>(
    w: &mut [f64],
    k: usize,
    lane: usize,
    out: &mut [[f64; L]],
) {
    let (re, im, rr, ri) = bank_planes(w, k, L);
    for o in out.iter_mut() {
        o[lane] = 0.0;
    }
    for i in 0..k {
        let at = i * L + lane;
        let (mut a, mut b) = (re[at], im[at]);
        let (cr, sr) = (rr[at], ri[at]);
        for s in out.iter_mut() {
            let nr = a * cr - b * sr;
            let ni = a * sr + b * cr;
            a = nr;
            b = ni;
            s[lane] += ni;
        }
        re[at] = a;
        im[at] = b;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn fill_slopes_avx2<const L: usize>(w: &mut [f64], k: usize, out: &mut [[f64; L]]) {
    fill_slopes_impl(w, k, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fill_slopes_avx512<const L: usize>(w: &mut [f64], k: usize, out: &mut [[f64; L]]) {
    fill_slopes_impl(w, k, out)
}

/// α_m at the next `out.len()` half-substeps of every lane of a block, from its phasor bank
/// `w` (`k` components; left that many half-substeps ahead), with the code compiled for
/// `simd` (which must be supported by this CPU).
pub(crate) fn fill_slopes<const L: usize>(
    simd: Simd,
    w: &mut [f64],
    k: usize,
    out: &mut [[f64; L]],
) {
    match simd {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `simd` comes from `Simd::detect`/`available`, which checked the CPU.
        Simd::Avx512 => unsafe { fill_slopes_avx512(w, k, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Simd::Avx2 => unsafe { fill_slopes_avx2(w, k, out) },
        _ => fill_slopes_impl(w, k, out),
    }
}

/// The phasor `re + i·im` times the rotation `rot_re + i·rot_im`, in the operations every
/// phasor recursion of the env uses.
#[inline(always)]
pub(crate) fn rotate_phasor(re: f64, im: f64, rot_re: f64, rot_im: f64) -> (f64, f64) {
    (re * rot_re - im * rot_im, re * rot_im + im * rot_re)
}

/// The uncertainty phasor rotated `M` times; f after each rotation.
#[inline(always)]
fn rotate_unc<const L: usize, const M: usize>(b: &mut Block<L>) -> [[f64; L]; M] {
    let mut out = [[0.0; L]; M];
    for l in 0..L {
        let (mut a, mut c) = (b.unc_re[l], b.unc_im[l]);
        for o in out.iter_mut() {
            (a, c) = rotate_phasor(a, c, b.unc_rot_re[l], b.unc_rot_im[l]);
            o[l] = c;
        }
        b.unc_re[l] = a;
        b.unc_im[l] = c;
    }
    out
}

/// The uncertainty f at the next `n` (2 or 4) half-substeps.
#[inline(always)]
fn unc_half_steps<const L: usize>(b: &mut Block<L>, n: usize) -> [[f64; L]; 4] {
    let mut f = [[0.0; L]; 4];
    match n {
        4 => f = rotate_unc::<L, 4>(b),
        _ => {
            let f2 = rotate_unc::<L, 2>(b);
            f[..2].copy_from_slice(&f2);
        }
    }
    f
}

/// RK4 over one control step `dt` (`substeps` substeps) for every lane of a block, ship and
/// passive twin; `slopes` holds α_m at the step's `2 · substeps` half-substeps (from
/// [`fill_slopes`]).
#[inline(always)]
fn integrate_impl<const L: usize>(b: &mut Block<L>, slopes: &[[f64; L]], substeps: u32, dt: f64) {
    let substeps = substeps as usize;
    let n2 = 2 * substeps;
    let h = dt / substeps as f64;
    let tau = |j: usize| {
        if j == n2 {
            dt
        } else {
            dt * j as f64 / n2 as f64
        }
    };
    let mut a_prev = b.alpha;
    let mut f_prev = b.unc;
    let (mut x, mut v) = (b.roll, b.rate);
    let (mut px, mut pv) = (b.proll, b.prate);
    let mut s = 0;
    while s < substeps {
        // Two substeps at a time share one rotation of the uncertainty phasor.
        let pair = if substeps - s >= 2 { 2 } else { 1 };
        let fs = unc_half_steps(b, 2 * pair);
        for q in 0..pair {
            let j = 2 * (s + q);
            let am = slopes[j];
            let ae = slopes[j + 1];
            let fm = fs[2 * q];
            let fe = fs[2 * q + 1];
            let d = [
                fins_at(b, tau(j)),
                fins_at(b, tau(j + 1)),
                fins_at(b, tau(j + 2)),
            ];
            let al = [a_prev, am, ae];
            let ff = [f_prev, fm, fe];
            rk4(&mut x, &mut v, h, |stage, xx, vv| {
                accel_fins(b, xx, vv, &al[stage], &ff[stage], &d[stage])
            });
            rk4(&mut px, &mut pv, h, |stage, xx, vv| {
                accel_bare(b, xx, vv, &al[stage], &ff[stage])
            });
            a_prev = ae;
            f_prev = fe;
        }
        s += pair;
    }
    b.roll = x;
    b.rate = v;
    b.proll = px;
    b.prate = pv;
    b.alpha = a_prev;
    b.unc = f_prev;
    b.fin = fins_at(b, dt);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn integrate_avx2<const L: usize>(
    b: &mut Block<L>,
    slopes: &[[f64; L]],
    substeps: u32,
    dt: f64,
) {
    integrate_impl(b, slopes, substeps, dt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn integrate_avx512<const L: usize>(
    b: &mut Block<L>,
    slopes: &[[f64; L]],
    substeps: u32,
    dt: f64,
) {
    integrate_impl(b, slopes, substeps, dt)
}

/// RK4 over one control step for a block, with α_m at its half-substeps in `slopes`, the
/// kernel compiled for `simd` (which must be supported by this CPU: pass [`Simd::detect`] or
/// one of [`Simd::available`]).
pub(crate) fn integrate<const L: usize>(
    simd: Simd,
    b: &mut Block<L>,
    slopes: &[[f64; L]],
    substeps: u32,
    dt: f64,
) {
    match simd {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `simd` comes from `Simd::detect`/`available`, which checked the CPU.
        Simd::Avx512 => unsafe { integrate_avx512(b, slopes, substeps, dt) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Simd::Avx2 => unsafe { integrate_avx2(b, slopes, substeps, dt) },
        _ => integrate_impl(b, slopes, substeps, dt),
    }
}
