//! The clairvoyant bound: the least roll any fin controller can reach in an episode, found by
//! optimal control with perfect knowledge of that episode's future.
//!
//! # Problem
//! For one episode (config + seed) the exogenous inputs are recorded ahead
//! ([`finstab_core::inputs::record`]: wave slope α_m and uncertainty f at every RK4 stage
//! time, the hull of the episode, each pair's allowed interval at every step). The bound
//! chooses the pair-angle commands u_k = (δ_front, δ_rear) of every step k to minimise
//!
//! J(u) = (1/n) Σ_{k: t_k > warm-up} φ_k² + ρ (1/N) Σ_k |u_k|²,
//!
//! the mean square roll over the steps the episode statistics count (n of them; the roll
//! reduction is computed over the same steps), plus a tiny regulariser ρ (default 1e-7, its
//! share of J is ~1e-4) that makes the optimum unique where the two pairs are
//! interchangeable (it prefers equal pair angles), subject to
//! - the env's exact discrete dynamics: [`EpisodeInputs::roll_step`] (RK4 with the env's
//!   substeps and stage times, the rate-limited servo path inside each step, the roll-rate
//!   term of the effective angle of attack and the stall, the cubic and quintic restoring,
//!   the quadratic damping);
//! - the angle box and, with obstacles, each pair's allowed interval: u_k ∈ [lo_k, hi_k]
//!   (the shield's interval, in every constraint mode: the bound never touches an obstacle);
//! - the rate limit |u_k − u_{k−1}| ≤ r·dt (so that every command is reached within its
//!   step: the fin's path is then the servo's, and any command sequence of the env is
//!   matched by one of these, since a command the fin cannot reach moves it exactly as the
//!   reachable command r·dt away does).
//!
//! # Method
//! Sequential quadratic programming (Gauss–Newton with a Levenberg–Marquardt term): the
//! dynamics are linearised about the current trajectory with exact Jacobians (forward-mode
//! dual numbers through the env's own step function, so the derivatives are those of the
//! arithmetic the env runs, kinks included), the QP in (δu, δstate) — sparse, banded, ~4
//! variables per step — is solved by Clarabel (an interior-point solver), and the step is
//! accepted by a backtracking line search on the true cost J (a new simulation). Every
//! iterate is feasible: the constraints are linear in u and both ends of a line-search step
//! satisfy them. The iteration stops when [`STALL_WINDOW`] iterations together lowered J by
//! less than the relative [`BoundOptions::tolerance`], or at [`BoundOptions::max_iterations`].
//! [`crate::mpc`] solves the same problem over a moving window.
//!
//! # What it is, and is not
//! An upper bound on the roll reduction any causal controller can reach on this episode
//! with these fins (it knows the future waves; a controller does not), computed on the env's
//! own model. It is a local optimum of a non-convex problem (the dynamics are nonlinear),
//! so the tests give the evidence that it is global in practice: starts from the passive
//! fins, from asymmetric pair angles and from rbf-coop's trajectory converge to the same
//! cost. Replaying its commands in the env reproduces its predicted roll ([`Bound`] as a
//! [`Policy`]; the tests: to 1e-6 rad, in fact bit for bit).

use std::ops::{Add, Mul, Neg, Sub};
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use finstab_core::engine::threads::ProcessPool;
use finstab_core::inputs::{record, EpisodeInputs, RollScalar};
use finstab_core::{Config, EnvError};

use crate::gains::{Gains, GainsError};
use crate::runner::{self, EpisodeRecord};
use crate::{Cancel, Policy};

/// Options of the bound's solver; [`Default`] holds every default. They are the bound's
/// "gains" for the command line and Python (keys of [`Gains::keys`], one set `default`),
/// so that they are parsed and range-checked like every controller's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct BoundOptions {
    /// Most SQP iterations. Default 60, valid 1–10 000.
    #[schemars(range(min = 1, max = 10_000))]
    pub max_iterations: usize,
    /// Stop when the last [`STALL_WINDOW`] iterations together lowered J by less than this
    /// fraction of J. Default 1e-6 (the roll reduction is then exact to ~1e-7), valid
    /// (0, 1).
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub tolerance: f64,
    /// ρ: weight of the mean square pair angle (rad², so dimensionless) in J. Default
    /// 1e-7 (~1e-4 of J), valid [0, 1].
    #[schemars(range(min = 0.0, max = 1.0))]
    pub regularization: f64,
    /// Threads solving a batch of episodes (0 = rayon's default: `RAYON_NUM_THREADS`, else
    /// every core; always a pool of the bound's own, see the [crate docs](crate)). Default 0,
    /// valid 0–[`finstab_core::MAX_THREADS`].
    #[schemars(range(max = finstab_core::MAX_THREADS))]
    pub num_threads: usize,
}

impl Default for BoundOptions {
    fn default() -> Self {
        BoundOptions {
            max_iterations: 60,
            tolerance: 1e-6,
            regularization: 1e-7,
            num_threads: 0,
        }
    }
}

impl Gains for BoundOptions {
    const SETS: &'static [&'static str] = &["default"];

    fn for_preset(_preset: &str) -> Self {
        BoundOptions::default()
    }

    fn named(name: &str, _preset: &str) -> Option<Self> {
        (name == "default").then(BoundOptions::default)
    }
}

/// Iterations over which [`BoundOptions::tolerance`] measures the decrease of J.
pub const STALL_WINDOW: usize = 3;

/// Errors of the bound.
#[derive(Debug, thiserror::Error)]
pub enum BoundError {
    /// The episode could not be recorded or replayed, or the solve was cancelled
    /// ([`EnvError::Interrupted`], see [`crate::cancel`]).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// An option out of its range.
    #[error(transparent)]
    Options(#[from] GainsError),
    /// The QP solver failed.
    #[error("bound: the QP solver stopped with status {status} at SQP iteration {iteration}")]
    Solver {
        /// Clarabel's status.
        status: String,
        /// The SQP iteration.
        iteration: usize,
    },
    /// A bad argument.
    #[error("{argument}: {message}")]
    InvalidArgument {
        /// The argument.
        argument: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// The bound of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct BoundSolution {
    /// Pair-angle commands of every step, rad.
    pub commands_rad: Vec<[f64; 2]>,
    /// The same as actions (fractions of the limit, rounded to float32 like every
    /// policy's), which the env turns back into the commands.
    pub actions: Vec<[f64; 2]>,
    /// Predicted roll at the end of every step under `actions`, rad (what the env does).
    pub roll_rad: Vec<f64>,
    /// Roll at the episode's start, rad.
    pub initial_roll_rad: f64,
    /// (1/n) Σ φ² over the counted steps, rad².
    pub mean_square_roll_rad2: f64,
    /// J with the regulariser.
    pub objective: f64,
    /// J of the starting point.
    pub initial_objective: f64,
    /// SQP iterations done.
    pub iterations: usize,
    /// Whether the relative decrease fell below the tolerance (rather than the iteration
    /// limit stopping it).
    pub converged: bool,
    /// Wall time of the solve, s.
    pub solve_s: f64,
}

/// Number of derivatives of a [`Dual`]: roll, roll rate, the two fin angles at the step's
/// start, the two commands.
const ND: usize = 6;

/// A forward-mode dual number: a value and its derivatives with respect to the step's six
/// inputs.
#[derive(Clone, Copy, Debug)]
struct Dual {
    v: f64,
    g: [f64; ND],
}

impl Dual {
    fn seed(v: f64, i: usize) -> Dual {
        let mut g = [0.0; ND];
        g[i] = 1.0;
        Dual { v, g }
    }
}

impl Add for Dual {
    type Output = Dual;
    #[inline(always)]
    fn add(self, o: Dual) -> Dual {
        Dual {
            v: self.v + o.v,
            g: std::array::from_fn(|i| self.g[i] + o.g[i]),
        }
    }
}

impl Sub for Dual {
    type Output = Dual;
    #[inline(always)]
    fn sub(self, o: Dual) -> Dual {
        Dual {
            v: self.v - o.v,
            g: std::array::from_fn(|i| self.g[i] - o.g[i]),
        }
    }
}

impl Mul for Dual {
    type Output = Dual;
    #[inline(always)]
    #[allow(clippy::suspicious_arithmetic_impl)] // the product rule
    fn mul(self, o: Dual) -> Dual {
        Dual {
            v: self.v * o.v,
            g: std::array::from_fn(|i| self.g[i] * o.v + self.v * o.g[i]),
        }
    }
}

impl Neg for Dual {
    type Output = Dual;
    #[inline(always)]
    fn neg(self) -> Dual {
        Dual {
            v: -self.v,
            g: self.g.map(|x| -x),
        }
    }
}

impl RollScalar for Dual {
    #[inline(always)]
    fn constant(x: f64) -> Dual {
        Dual { v: x, g: [0.0; ND] }
    }
    #[inline(always)]
    fn value(self) -> f64 {
        self.v
    }
    #[inline(always)]
    fn abs(self) -> Dual {
        if self.v < 0.0 {
            -self
        } else {
            self
        }
    }
    #[inline(always)]
    fn clamp_select(self, lo: f64, hi: f64) -> Dual {
        let c = <f64 as RollScalar>::clamp_select(self.v, lo, hi);
        if c == self.v {
            self
        } else {
            Dual::constant(c)
        }
    }
}

/// A trajectory under a command sequence: the states at the step boundaries.
struct Trajectory {
    /// Roll, rate, front and rear fin angle at the start of each step and at the end
    /// (`steps + 1` rows).
    state: Vec<[f64; 4]>,
}

/// The episode and the constants of its problem.
pub(crate) struct Problem<'a> {
    inp: &'a EpisodeInputs,
    /// The episode's step at which the problem's first step is (0 for the bound; the
    /// current step for a receding horizon).
    k0: usize,
    /// Roll, rate, front and rear fin angle at the start of step `k0`.
    start: [f64; 4],
    /// Whether the roll at the end of each of the problem's steps is in the cost.
    counted: Vec<bool>,
    /// Weights of the squared roll (1/rad²) and roll rate (s²/rad²) at the last step's end
    /// (0 for the bound; a receding horizon's terminal cost).
    terminal: [f64; 2],
    /// 1/n of the counted steps.
    roll_weight: f64,
    /// ρ/N.
    fin_weight: f64,
    /// Largest move per step the QP allows, rad (a hair under r·dt, so that the servo
    /// reaches every command; +∞ without a rate limit).
    max_move: f64,
    /// [lo, hi] of each pair at each step, rad.
    boxes: Vec<[(f64, f64); 2]>,
}

impl<'a> Problem<'a> {
    fn new(inp: &'a EpisodeInputs, regularization: f64) -> Result<Self, BoundError> {
        let n = (0..inp.steps).filter(|&k| inp.counts(k)).count();
        if n == 0 {
            return Err(BoundError::InvalidArgument {
                argument: "config (sim.episode_s, sim.warmup_s)",
                message: "the episode has no step after the warm-up to minimise the roll over"
                    .into(),
            });
        }
        // The whole episode from its start, only the steps after the warm-up counted.
        let start = [inp.initial_roll_rad, inp.initial_roll_rate_rad_s, 0.0, 0.0];
        let mut pb = Problem::window(inp, 0, inp.steps, start, [0.0; 2], regularization);
        pb.counted = (0..inp.steps).map(|k| inp.counts(k)).collect();
        pb.roll_weight = 1.0 / n as f64;
        Ok(pb)
    }

    /// The steps `k0 .. k0 + n` from `start` (every step counted, the fin term weighted
    /// per step as in the whole episode's problem) with a terminal cost: a receding
    /// horizon's problem.
    pub(crate) fn window(
        inp: &'a EpisodeInputs,
        k0: usize,
        n: usize,
        start: [f64; 4],
        terminal: [f64; 2],
        regularization: f64,
    ) -> Self {
        Problem {
            inp,
            k0,
            start,
            counted: vec![true; n],
            terminal,
            roll_weight: 1.0 / n as f64,
            fin_weight: regularization / n as f64,
            max_move: if inp.rate_rad_s.is_finite() {
                inp.rate_rad_s * inp.dt_s * (1.0 - 1e-9)
            } else {
                f64::INFINITY
            },
            // The allowed intervals in every constraint mode: the bound never touches an
            // obstacle (in `penalize` and `terminate` modes the env would let it).
            boxes: inp.allowed_rad[k0..k0 + n].to_vec(),
        }
    }

    fn simulate(&self, u: &[[f64; 2]]) -> Trajectory {
        let inp = self.inp;
        let mut state = Vec::with_capacity(u.len() + 1);
        let mut s = self.start;
        state.push(s);
        for (k, c) in u.iter().enumerate() {
            let start = [s[2], s[3]];
            let (x, v) = inp.roll_step(self.k0 + k, (s[0], s[1]), start, *c);
            let f = inp.fin_at(start, *c, inp.dt_s);
            s = [x, v, f[0], f[1]];
            state.push(s);
        }
        Trajectory { state }
    }

    /// J of a trajectory and its commands.
    fn cost(&self, t: &Trajectory, u: &[[f64; 2]]) -> (f64, f64) {
        let mut roll = 0.0;
        for k in 0..u.len() {
            if self.counted[k] {
                let x = t.state[k + 1][0];
                roll += x * x;
            }
        }
        let end = t.state[u.len()];
        roll += (self.terminal[0] * end[0] * end[0] + self.terminal[1] * end[1] * end[1])
            / self.roll_weight;
        let fins: f64 = u.iter().map(|c| c[0] * c[0] + c[1] * c[1]).sum();
        let ms = roll * self.roll_weight;
        (ms + fins * self.fin_weight, ms)
    }

    /// The Jacobian of step k's end state (roll, rate, front, rear) with respect to its
    /// start state and commands: 4 × 6.
    fn jacobian(&self, k: usize, s: &[f64; 4], c: &[f64; 2]) -> [[f64; ND]; 4] {
        let inp = self.inp;
        let x = Dual::seed(s[0], 0);
        let v = Dual::seed(s[1], 1);
        let start = [Dual::seed(s[2], 2), Dual::seed(s[3], 3)];
        let cmd = [Dual::seed(c[0], 4), Dual::seed(c[1], 5)];
        let (x1, v1) = inp.roll_step(self.k0 + k, (x, v), start, cmd);
        let f = inp.fin_at(start, cmd, inp.dt_s);
        [x1.g, v1.g, f[0].g, f[1].g]
    }

    /// The Gauss–Newton curvature of J in one command, Σ_j w (∂φ_j/∂u_k)² for a step k
    /// in the middle of the episode (the scale of the Levenberg–Marquardt weight), from the
    /// linearised dynamics.
    #[allow(clippy::needless_range_loop)] // k indexes the steps of several arrays
    fn curvature_scale(&self, u: &[[f64; 2]], t: &Trajectory) -> f64 {
        let n = u.len();
        let k0 = n / 2;
        let j0 = self.jacobian(k0, &t.state[k0], &u[k0]);
        // Sensitivity of the state to the front command of step k0.
        let mut sens: [f64; 4] = std::array::from_fn(|i| j0[i][4]);
        let mut sum = 0.0;
        for k in k0 + 1..n {
            if self.counted[k - 1] {
                sum += self.roll_weight * sens[0] * sens[0];
            }
            let jk = self.jacobian(k, &t.state[k], &u[k]);
            sens = std::array::from_fn(|i| (0..4).map(|m| jk[i][m] * sens[m]).sum());
        }
        if sum > 0.0 && sum.is_finite() {
            sum
        } else {
            self.roll_weight
        }
    }

    /// Solves the QP of the step from `u` (trajectory `t`) with Levenberg–Marquardt weight
    /// `mu`; returns δu.
    #[allow(clippy::needless_range_loop)] // k and p index the steps and pairs of several arrays
    fn qp_step(
        &self,
        u: &[[f64; 2]],
        t: &Trajectory,
        mu: f64,
        iteration: usize,
        cancel: &Cancel,
    ) -> Result<Vec<[f64; 2]>, BoundError> {
        let n_steps = u.len();
        // Variables, per step k: [δu_f, δu_r, δx, δv] (roll and rate at the step's end).
        // The fin angles are not variables: under the rate constraint every command is
        // reached, so the fins start step k at u_{k−1}.
        let nv = 4 * n_steps;
        let col_u = |k: usize, p: usize| 4 * k + p;
        let col_s = |k: usize, i: usize| 4 * k + 2 + i; // state at the end of step k

        // On the enclosing pool's threads; outside any pool on this thread alone (never on
        // rayon's global pool, which does not survive fork). The same values either way.
        let jacobian = |k: usize| self.jacobian(k, &t.state[k], &u[k]);
        let jac: Vec<[[f64; ND]; 4]> = if rayon::current_thread_index().is_some() {
            (0..n_steps).into_par_iter().map(jacobian).collect()
        } else {
            (0..n_steps).map(jacobian).collect()
        };

        // Cost: ½ zᵀPz + qᵀz, P given by its upper triangle. The Levenberg–Marquardt term
        // μ/2 (δu_f + δu_r)² damps the pairs' sum only, the direction the roll sees; their
        // difference, which only the regulariser sees (but for the stall), takes its exact
        // step.
        let (mut pr, mut pc, mut pv) = (Vec::new(), Vec::new(), Vec::new());
        let mut q = vec![0.0; nv];
        for k in 0..n_steps {
            let (f, r) = (col_u(k, 0), col_u(k, 1));
            for (i, j, v) in [
                (f, f, 2.0 * self.fin_weight + mu),
                (r, r, 2.0 * self.fin_weight + mu),
                (f, r, mu),
            ] {
                pr.push(i);
                pc.push(j);
                pv.push(v);
            }
            for p in 0..2 {
                q[col_u(k, p)] = 2.0 * self.fin_weight * u[k][p];
            }
            if self.counted[k] {
                pr.push(col_s(k, 0));
                pc.push(col_s(k, 0));
                pv.push(2.0 * self.roll_weight);
                q[col_s(k, 0)] = 2.0 * self.roll_weight * t.state[k + 1][0];
            }
        }
        // The terminal cost on the last state (repeated triplets are added).
        let last = t.state[n_steps];
        for i in 0..2 {
            if self.terminal[i] > 0.0 {
                pr.push(col_s(n_steps - 1, i));
                pc.push(col_s(n_steps - 1, i));
                pv.push(2.0 * self.terminal[i]);
                q[col_s(n_steps - 1, i)] += 2.0 * self.terminal[i] * last[i];
            }
        }
        let p_mat = CscMatrix::new_from_triplets(nv, nv, pr, pc, pv);

        // Constraints, A z + s = b: equalities (the linearised dynamics), then inequalities
        // (s ≥ 0: box and rate).
        let (mut ri, mut ci, mut vv, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut row = 0;
        for (k, jk) in jac.iter().enumerate() {
            for (i, ji) in jk.iter().take(2).enumerate() {
                ri.push(row);
                ci.push(col_s(k, i));
                vv.push(1.0);
                if k > 0 {
                    for (j, &d) in ji.iter().enumerate().take(4) {
                        if d != 0.0 {
                            ri.push(row);
                            // Roll and rate, then the fins' start: the previous commands.
                            ci.push(if j < 2 {
                                col_s(k - 1, j)
                            } else {
                                col_u(k - 1, j - 2)
                            });
                            vv.push(-d);
                        }
                    }
                }
                for p in 0..2 {
                    if ji[4 + p] != 0.0 {
                        ri.push(row);
                        ci.push(col_u(k, p));
                        vv.push(-ji[4 + p]);
                    }
                }
                b.push(0.0);
                row += 1;
            }
        }
        let n_eq = row;
        for k in 0..n_steps {
            for p in 0..2 {
                let (lo, hi) = self.boxes[k][p];
                // δu ≤ hi − u and −δu ≤ u − lo.
                for (sign, rhs) in [(1.0, hi - u[k][p]), (-1.0, u[k][p] - lo)] {
                    ri.push(row);
                    ci.push(col_u(k, p));
                    vv.push(sign);
                    b.push(rhs.max(0.0));
                    row += 1;
                }
                if self.max_move.is_finite() {
                    let prev = if k > 0 {
                        u[k - 1][p]
                    } else {
                        self.start[2 + p]
                    };
                    let diff = u[k][p] - prev;
                    for (sign, rhs) in [(1.0, self.max_move - diff), (-1.0, self.max_move + diff)] {
                        ri.push(row);
                        ci.push(col_u(k, p));
                        vv.push(sign);
                        if k > 0 {
                            ri.push(row);
                            ci.push(col_u(k - 1, p));
                            vv.push(-sign);
                        }
                        b.push(rhs.max(0.0));
                        row += 1;
                    }
                }
            }
        }
        let a_mat = CscMatrix::new_from_triplets(row, nv, ri, ci, vv);
        let cones = [
            SupportedConeT::ZeroConeT(n_eq),
            SupportedConeT::NonnegativeConeT(row - n_eq),
        ];
        let failed = |status: &dyn std::fmt::Debug| BoundError::Solver {
            status: format!("{status:?}"),
            iteration,
        };
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(200)
            .tol_gap_abs(1e-7)
            .tol_gap_rel(1e-7)
            .tol_feas(1e-7)
            .build()
            .map_err(|e| failed(&e))?;
        let mut solver =
            DefaultSolver::new(&p_mat, &q, &a_mat, &b, &cones, settings).map_err(|e| failed(&e))?;
        if cancel.is_cancelled() {
            return Err(EnvError::Interrupted.into());
        }
        // Stops at the next interior-point iteration once cancelled (returning false, the
        // callback changes nothing else).
        let c = cancel.clone();
        solver.set_termination_callback(move |_| c.is_cancelled());
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::CallbackTerminated => return Err(EnvError::Interrupted.into()),
            s => return Err(failed(&s)),
        }
        let z = &solver.solution.x;
        Ok((0..n_steps)
            .map(|k| [z[col_u(k, 0)], z[col_u(k, 1)]])
            .collect())
    }

    /// u + α δu, kept in each pair's interval (the QP's solution is feasible to its
    /// tolerance; the clamp makes it exact).
    fn moved(&self, u: &[[f64; 2]], du: &[[f64; 2]], alpha: f64) -> Vec<[f64; 2]> {
        u.iter()
            .zip(du)
            .enumerate()
            .map(|(k, (c, d))| {
                [0, 1].map(|p| {
                    let (lo, hi) = self.boxes[k][p];
                    (c[p] + alpha * d[p]).clamp(lo, hi)
                })
            })
            .collect()
    }

    /// A feasible start from any sequence: clamped into the intervals, then rate-limited
    /// forward from the fins' start.
    fn feasible(&self, init: &[[f64; 2]]) -> Vec<[f64; 2]> {
        let mut prev = [self.start[2], self.start[3]];
        (0..self.boxes.len())
            .map(|k| {
                // Past the end of `init`, its last command held (none: zero).
                let want = init.get(k).or(init.last()).copied().unwrap_or([0.0; 2]);
                let c = [0, 1].map(|p| {
                    let (lo, hi) = self.boxes[k][p];
                    let m = (want[p] - prev[p]).clamp(-self.max_move, self.max_move);
                    (prev[p] + m).clamp(lo, hi)
                });
                prev = c;
                c
            })
            .collect()
    }
}

/// The action (float32 fractions of `max`, as every policy sends them) for the pair-angle
/// commands `c` (rad), each kept inside its pair's interval of `allowed` ([`inside`]).
pub(crate) fn action_for(c: [f64; 2], max: f64, allowed: [(f64, f64); 2]) -> [f64; 2] {
    let mut a = [0.0; 2];
    crate::write_action(c, max, &mut a);
    [0, 1].map(|p| inside(a[p], max, allowed[p]))
}

/// A float32 action `a` (as f64) whose command `a · max` lies in `[lo, hi]`: `a` itself, or
/// the nearest float32 towards the interval (rounding to float32 may put a command on an
/// interval's end a hair outside it, where the shield would move it).
pub(crate) fn inside(a: f64, max: f64, (lo, hi): (f64, f64)) -> f64 {
    let mut x = a as f32;
    for _ in 0..16 {
        // At least one float32 step (x.next_up/next_down need Rust 1.86).
        let ulp = (x.abs() * f32::EPSILON).max(f32::MIN_POSITIVE);
        let cmd = f64::from(x) * max;
        if cmd < lo && x < 1.0 {
            x = (x + ulp).min(1.0);
        } else if cmd > hi && x > -1.0 {
            x = (x - ulp).max(-1.0);
        } else {
            break;
        }
    }
    f64::from(x)
}

/// What an SQP run ends with.
pub(crate) struct SqpResult {
    /// The commands, rad.
    pub u: Vec<[f64; 2]>,
    /// J at the (feasible) start.
    pub initial: f64,
    /// Iterations done.
    pub iterations: usize,
    /// Whether the stopping rule (rather than the iteration limit) ended it.
    pub converged: bool,
}

/// The SQP of a problem from `init` (made feasible); stops with [`EnvError::Interrupted`]
/// once `cancel` is cancelled (checked at every iteration and inside every QP solve).
pub(crate) fn sqp(
    pb: &Problem<'_>,
    init: &[[f64; 2]],
    max_iterations: usize,
    tolerance: f64,
    cancel: &Cancel,
) -> Result<SqpResult, BoundError> {
    let mut u = pb.feasible(init);
    let mut traj = pb.simulate(&u);
    let (mut j, _) = pb.cost(&traj, &u);
    let initial = j;
    let scale = pb.curvature_scale(&u, &traj);
    let mut mu = 1e-2 * scale;
    let mut iterations = 0;
    let mut converged = false;
    // J after each iteration (failed ones repeat it), for the stopping rule.
    let mut history = vec![j];
    while iterations < max_iterations {
        cancel.check()?;
        iterations += 1;
        let du = pb.qp_step(&u, &traj, mu, iterations, cancel)?;
        // Backtracking on the true cost: any decrease (the QP's step is a descent
        // direction of the Gauss–Newton model where the dynamics are smooth; at the servo's
        // and the stall's kinks it may not be, and a larger μ shortens it).
        let mut alpha = 1.0;
        let mut accepted = None;
        for _ in 0..12 {
            let cand = pb.moved(&u, &du, alpha);
            let t = pb.simulate(&cand);
            let (jc, _) = pb.cost(&t, &cand);
            if jc < j {
                accepted = Some((cand, t, jc));
                break;
            }
            alpha *= 0.5;
        }
        match accepted {
            Some((cand, t, jc)) => {
                u = cand;
                traj = t;
                j = jc;
                // A full step: trust the model more; a shortened one: less.
                mu = if alpha == 1.0 {
                    (mu * 0.01).max(1e-12 * scale)
                } else {
                    mu * 10.0
                };
            }
            None => mu *= 1000.0,
        }
        history.push(j);
        let h = history.len();
        if h > STALL_WINDOW && (history[h - 1 - STALL_WINDOW] - j) <= tolerance * j {
            converged = true;
            break;
        }
        if mu > 1e9 * scale {
            // Not even a step damped a billion times gives a decrease: J is at a (local)
            // optimum to the model's precision.
            converged = true;
            break;
        }
    }
    Ok(SqpResult {
        u,
        initial,
        iterations,
        converged,
    })
}

/// A pool of `num_threads` threads of the bound's or the MPC's own (0: rayon's default
/// number, `RAYON_NUM_THREADS` or one per core; never rayon's global pool, which does not
/// survive `fork()`).
pub(crate) fn thread_pool(num_threads: usize) -> Result<ProcessPool, BoundError> {
    ProcessPool::new(num_threads, "finstab-solve").map_err(|e| BoundError::InvalidArgument {
        argument: "num_threads",
        message: e.to_string(),
    })
}

/// Runs `f` on the threads of the enclosing rayon pool, or, outside any pool, on a pool of
/// rayon's default size of its own.
fn in_pool<T: Send>(f: impl FnOnce() -> T + Send) -> Result<T, BoundError> {
    if rayon::current_thread_index().is_some() {
        return Ok(f());
    }
    Ok(thread_pool(0)?.current()?.install(f))
}

/// The bound of one recorded episode, starting from `init` (pair angles per step, rad;
/// made feasible; None: the fins at zero).
pub fn solve_inputs(
    inputs: &EpisodeInputs,
    init: Option<&[[f64; 2]]>,
    opts: &BoundOptions,
) -> Result<BoundSolution, BoundError> {
    solve_inputs_cancellable(inputs, init, opts, &Cancel::never())
}

/// [`solve_inputs`] that stops with [`EnvError::Interrupted`] once `cancel` is cancelled
/// (checked at every SQP iteration and interior-point iteration).
pub fn solve_inputs_cancellable(
    inputs: &EpisodeInputs,
    init: Option<&[[f64; 2]]>,
    opts: &BoundOptions,
    cancel: &Cancel,
) -> Result<BoundSolution, BoundError> {
    Gains::validate(opts)?;
    in_pool(|| solve_in_pool(inputs, init, opts, cancel))?
}

/// [`solve_inputs_cancellable`] on the current thread's pool.
fn solve_in_pool(
    inputs: &EpisodeInputs,
    init: Option<&[[f64; 2]]>,
    opts: &BoundOptions,
    cancel: &Cancel,
) -> Result<BoundSolution, BoundError> {
    let t0 = Instant::now();
    let pb = Problem::new(inputs, opts.regularization)?;
    let SqpResult {
        u,
        initial,
        iterations,
        converged,
    } = sqp(
        &pb,
        init.unwrap_or(&[]),
        opts.max_iterations,
        opts.tolerance,
        cancel,
    )?;
    // The actions as a policy sends them (float32 fractions), and the roll they give.
    let actions: Vec<[f64; 2]> = u
        .iter()
        .enumerate()
        .map(|(k, c)| action_for(*c, inputs.max_angle_rad, pb.boxes[k]))
        .collect();
    let commands: Vec<[f64; 2]> = actions
        .iter()
        .enumerate()
        .map(|(k, a)| inputs.command(k, *a))
        .collect();
    let t = pb.simulate(&commands);
    let (objective, ms) = pb.cost(&t, &commands);
    Ok(BoundSolution {
        roll_rad: t.state[1..].iter().map(|s| s[0]).collect(),
        initial_roll_rad: inputs.initial_roll_rad,
        commands_rad: commands,
        actions,
        mean_square_roll_rad2: ms,
        objective,
        initial_objective: initial,
        iterations,
        converged,
        solve_s: t0.elapsed().as_secs_f64(),
    })
}

/// The bound of the first episode of an env on `config` reset with `seed`.
pub fn solve(config: &Config, seed: u64, opts: &BoundOptions) -> Result<BoundSolution, BoundError> {
    solve_cancellable(config, seed, opts, &Cancel::never())
}

/// [`solve`] that stops with [`EnvError::Interrupted`] once `cancel` is cancelled.
pub fn solve_cancellable(
    config: &Config,
    seed: u64,
    opts: &BoundOptions,
    cancel: &Cancel,
) -> Result<BoundSolution, BoundError> {
    cancel.check()?;
    solve_inputs_cancellable(&record(config, seed)?, None, opts, cancel)
}

/// The clairvoyant bound as a [`Policy`] over a batch: env i plays the optimal commands of
/// the first episode of its config reset with seed `seed + i`, solved by [`Bound::prepare`].
/// It reads nothing of the observation but the roll, which [`Bound::check`] compares with
/// its prediction (a different seed or config is an error, not a silently wrong bound).
#[derive(Clone, Debug)]
pub struct Bound {
    configs: Vec<Config>,
    opts: BoundOptions,
    seed: Option<u64>,
    solutions: Vec<BoundSolution>,
    step: Vec<usize>,
}

/// How far an observed roll may be from the bound's prediction before [`Bound::check`]
/// refuses it, rad (the prediction is that of the float32 actions the bound sends; the
/// float32 observation rounds the roll by ~1e-8 rad).
pub const CHECK_TOLERANCE_RAD: f64 = 1e-6;

impl Bound {
    /// A bound over one env per config; nothing is solved until [`Bound::prepare`].
    pub fn new(configs: &[Config], opts: BoundOptions) -> Result<Bound, GainsError> {
        Gains::validate(&opts)?;
        Ok(Bound {
            configs: configs.to_vec(),
            opts,
            seed: None,
            solutions: Vec::new(),
            step: vec![0; configs.len()],
        })
    }

    /// Solves the first episode of every env (env i seeded `seed + i`) on the option's
    /// threads; a second call with the same seed does nothing.
    pub fn prepare(&mut self, seed: u64) -> Result<(), BoundError> {
        self.prepare_cancellable(seed, &Cancel::never())
    }

    /// [`Bound::prepare`] that stops with [`EnvError::Interrupted`] once `cancel` is
    /// cancelled; the bound then keeps what it had prepared before (its seed and solutions).
    pub fn prepare_cancellable(&mut self, seed: u64, cancel: &Cancel) -> Result<(), BoundError> {
        if self.seed == Some(seed) {
            return Ok(());
        }
        let (cfgs, opts) = (&self.configs, &self.opts);
        let work = || -> Result<Vec<BoundSolution>, BoundError> {
            (0..cfgs.len())
                .into_par_iter()
                .map(|i| solve_cancellable(&cfgs[i], seed.wrapping_add(i as u64), opts, cancel))
                .collect()
        };
        let sols = thread_pool(opts.num_threads)?.current()?.install(work)?;
        self.solutions = sols;
        self.seed = Some(seed);
        self.step.fill(0);
        Ok(())
    }

    /// The seed of the prepared episodes.
    pub fn seed(&self) -> Option<u64> {
        self.seed
    }

    /// The solutions, by env (empty before [`Bound::prepare`]).
    pub fn solutions(&self) -> &[BoundSolution] {
        &self.solutions
    }

    /// The options.
    pub fn options(&self) -> &BoundOptions {
        &self.opts
    }

    /// Checks the observations of the next [`Policy::act`] against the prediction: every
    /// env's roll must be the one its solved episode has at that step (within
    /// [`CHECK_TOLERANCE_RAD`]).
    pub fn check(&self, obs: &[f32]) -> Result<(), BoundError> {
        if self.seed.is_none() {
            return Err(BoundError::InvalidArgument {
                argument: "seed",
                message: "the bound is solved per episode: prepare it with the seed of the \
                          envs' reset (env i seeded seed + i) first"
                    .into(),
            });
        }
        for (i, sol) in self.solutions.iter().enumerate() {
            let k = self.step[i];
            let expect = match k {
                0 => Some(sol.initial_roll_rad),
                k if k <= sol.roll_rad.len() => Some(sol.roll_rad[k - 1]),
                _ => None,
            };
            let got = f64::from(crate::row(obs, i)[finstab_core::obs::ROLL]);
            if let Some(e) = expect {
                if (got - e).abs() > CHECK_TOLERANCE_RAD {
                    return Err(BoundError::InvalidArgument {
                        argument: "observation",
                        message: format!(
                            "env {i} rolls {got:.6} rad at step {k} where the bound of its \
                             episode (seed {}) rolls {e:.6} rad: the env was not reset with \
                             that seed on the bound's config",
                            self.seed.unwrap_or(0).wrapping_add(i as u64)
                        ),
                    });
                }
            }
        }
        Ok(())
    }
}

impl Policy for Bound {
    fn num_envs(&self) -> usize {
        self.configs.len()
    }
    fn reset_env(&mut self, i: usize) {
        self.step[i] = 0;
    }
    fn act(&mut self, _obs: &[f32], actions: &mut [f64]) {
        for i in 0..self.configs.len() {
            let k = self.step[i];
            let a = self
                .solutions
                .get(i)
                .and_then(|s| s.actions.get(k))
                .copied()
                .unwrap_or([0.0; 2]);
            actions[2 * i] = a[0];
            actions[2 * i + 1] = a[1];
            self.step[i] = k + 1;
        }
    }
}

/// Runs the bound's first episode of every env (env i seeded `seed + i`) in the env and
/// returns their records (the same as [`runner::evaluate`] with one episode).
pub fn evaluate(
    configs: &[Config],
    opts: &BoundOptions,
    seed: u64,
    num_threads: usize,
) -> Result<Vec<EpisodeRecord>, BoundError> {
    let mut b = Bound::new(configs, *opts)?;
    b.prepare(seed)?;
    Ok(runner::evaluate(configs, &mut b, 1, seed, num_threads)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float32_actions_on_an_intervals_end_stay_inside_it() {
        let max = 20f64.to_radians();
        let mut outside = 0;
        for i in 0..10_000 {
            let lo = -max + 2.0 * max * (i as f64 * 0.618_034).fract();
            let hi = (lo + 1e-6).min(max);
            for end in [lo, hi] {
                let plain = f64::from((end / max) as f32);
                if plain * max < lo || plain * max > hi {
                    outside += 1;
                }
                let a = inside(end / max, max, (lo, hi));
                let cmd = a * max;
                assert!(cmd >= lo && cmd <= hi, "{end}: {cmd} outside [{lo}, {hi}]");
                assert!((a - plain).abs() <= 4.0 * f64::from(f32::EPSILON));
            }
        }
        assert!(
            outside > 0,
            "no case where plain rounding leaves the interval"
        );
    }
}
