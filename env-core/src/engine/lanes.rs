//! The batch's integrator state in blocks of `L` lanes, and one pass of a step or a reset
//! over a contiguous chunk of envs.

use serde::{Deserialize, Serialize};

use crate::env::observation::OBS_DIM;
use crate::env::{self, Cold, Consts, Hot, LaneMut, ACT_DIM};
use crate::error::{try_vec, EnvError};
use crate::kernel::{fill_slopes, fill_slopes_lane, integrate, Block, Simd};
use crate::waves::{bank_len, init_bank, SLOPE_BLOCK_STEPS};

use super::AutoresetMode;

/// Everything a chunk pass needs that the whole batch shares.
#[derive(Clone, Copy)]
pub(crate) struct Shared<'a> {
    /// The distinct configs' constants ([`Hot::consts_index`] points here).
    pub consts: &'a [Consts],
    pub mode: AutoresetMode,
    /// Wave components per env (the same for every env).
    pub components: usize,
    pub simd: Simd,
}

impl Shared<'_> {
    /// α_m values per control step: one per half-substep.
    fn half_steps(&self) -> usize {
        2 * self.consts[0].substeps as usize
    }

    /// Length of one block's slope buffer, values of `L` lanes.
    fn slopes_len(&self) -> usize {
        SLOPE_BLOCK_STEPS * self.half_steps()
    }
}

/// Where a block is in its buffer of α_m computed ahead ([`crate::waves`]): steps used and
/// steps buffered.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct SlopeCursor {
    pub(crate) pos: usize,
    pub(crate) len: usize,
}

/// The integrator state of a batch, in blocks of `L` envs.
#[derive(Clone, Serialize, Deserialize)]
pub(crate) struct Lanes<const L: usize> {
    pub blocks: Vec<Block<L>>,
    /// Wave phasor banks, one per block, back to back ([`crate::waves`]); each holds the
    /// phasors at the end of its block's buffered steps.
    pub banks: Vec<f64>,
    /// α_m computed ahead, one buffer per block: [step][half-substep][lane].
    #[serde(with = "crate::serde_lanes::lane_vec")]
    pub slopes: Vec<[f64; L]>,
    /// Each block's position in its buffer.
    pub cursors: Vec<SlopeCursor>,
}

impl<const L: usize> Lanes<L> {
    pub fn new(n: usize, components: usize, substeps: u32) -> Result<Self, EnvError> {
        let nblocks = n.div_ceil(L);
        let len = bank_len(components, L);
        let mut banks = try_vec(nblocks * len, 0.0, "num_envs", "the wave phasor banks")?;
        for bank in banks.chunks_exact_mut(len) {
            init_bank(bank, components, L);
        }
        let per = SLOPE_BLOCK_STEPS * 2 * substeps as usize;
        Ok(Lanes {
            blocks: try_vec(nblocks, Block::inert(), "num_envs", "the integrator state")?,
            banks,
            slopes: try_vec(nblocks * per, [0.0; L], "num_envs", "the wave slopes ahead")?,
            cursors: try_vec(
                nblocks,
                SlopeCursor::default(),
                "num_envs",
                "the wave slopes ahead",
            )?,
        })
    }

    /// The block of env `i` and its lane.
    pub fn lane(&self, i: usize) -> (&Block<L>, usize) {
        (&self.blocks[i / L], i % L)
    }

    /// Resets env `i`.
    pub fn reset(
        &mut self,
        sh: &Shared<'_>,
        i: usize,
        hot: &mut Hot,
        cold: &mut Cold,
        row: &mut [f32],
        seed: Option<u64>,
    ) {
        let len = bank_len(sh.components, L);
        let (bi, lane) = (i / L, i % L);
        let k = &sh.consts[hot.consts_index as usize];
        let bank = &mut self.banks[bi * len..(bi + 1) * len];
        env::reset_lane(
            k,
            LaneMut {
                block: &mut self.blocks[bi],
                bank,
                lane,
                hot,
                cold,
                row,
            },
            seed,
        );
        let per = sh.slopes_len();
        refill_lane(
            sh,
            bank,
            lane,
            &mut self.slopes[bi * per..(bi + 1) * per],
            self.cursors[bi],
        );
    }
}

/// After lane `lane` of a block was reset (its phasors now at the start of the new
/// episode), computes its α_m for the block's remaining buffered steps, which leaves its
/// phasors at the buffer's end like the other lanes'.
fn refill_lane<const L: usize>(
    sh: &Shared<'_>,
    bank: &mut [f64],
    lane: usize,
    slopes: &mut [[f64; L]],
    cursor: SlopeCursor,
) {
    let n2 = sh.half_steps();
    if cursor.pos < cursor.len {
        fill_slopes_lane(
            bank,
            sh.components,
            lane,
            &mut slopes[cursor.pos * n2..cursor.len * n2],
        );
    }
}

/// Blocks of one env for small batches (no wasted lanes), of [`super::LANES`] otherwise.
#[derive(Clone, Serialize, Deserialize)]
pub(crate) enum Engine {
    One(Lanes<1>),
    Wide(Lanes<{ super::LANES }>),
}

/// A contiguous run of whole blocks and their envs' state, outputs and actions.
pub(crate) struct Chunk<'a, const L: usize> {
    /// Index of the chunk's first env in the batch.
    pub first_env: usize,
    pub blocks: &'a mut [Block<L>],
    pub banks: &'a mut [f64],
    pub slopes: &'a mut [[f64; L]],
    pub cursors: &'a mut [SlopeCursor],
    pub hot: &'a mut [Hot],
    pub cold: &'a mut [Cold],
    pub obs: &'a mut [f32],
    pub actions: &'a [f64],
}

impl<'a, const L: usize> Chunk<'a, L> {
    /// Splits off the first `blocks` blocks (and their envs) as a chunk of its own.
    pub fn split_blocks(self, blocks: usize, sh: &Shared<'_>) -> (Chunk<'a, L>, Chunk<'a, L>) {
        let nb = blocks.min(self.blocks.len());
        let ne = (nb * L).min(self.hot.len());
        let (b0, b1) = self.blocks.split_at_mut(nb);
        let (w0, w1) = self.banks.split_at_mut(nb * bank_len(sh.components, L));
        let (s0, s1) = self.slopes.split_at_mut(nb * sh.slopes_len());
        let (u0, u1) = self.cursors.split_at_mut(nb);
        let (h0, h1) = self.hot.split_at_mut(ne);
        let (c0, c1) = self.cold.split_at_mut(ne);
        let (o0, o1) = self.obs.split_at_mut(ne * OBS_DIM);
        let (a0, a1) = self.actions.split_at(ne * ACT_DIM);
        (
            Chunk {
                first_env: self.first_env,
                blocks: b0,
                banks: w0,
                slopes: s0,
                cursors: u0,
                hot: h0,
                cold: c0,
                obs: o0,
                actions: a0,
            },
            Chunk {
                first_env: self.first_env + ne,
                blocks: b1,
                banks: w1,
                slopes: s1,
                cursors: u1,
                hot: h1,
                cold: c1,
                obs: o1,
                actions: a1,
            },
        )
    }

    /// Steps every env of the chunk. Returns the first error in env order (the other envs
    /// complete the step).
    pub fn step(self, sh: &Shared<'_>) -> Result<(), EnvError> {
        let len = bank_len(sh.components, L);
        let (n2, per) = (sh.half_steps(), sh.slopes_len());
        let mut result = Ok(());
        let k0 = &sh.consts[0];
        for (bi, block) in self.blocks.iter_mut().enumerate() {
            let lo = bi * L;
            let hi = (lo + L).min(self.hot.len());
            let lane_hot = &mut self.hot[lo..hi];
            let bank = &mut self.banks[bi * len..(bi + 1) * len];
            let slopes = &mut self.slopes[bi * per..(bi + 1) * per];
            let cursor = &mut self.cursors[bi];
            if cursor.pos == cursor.len {
                // The first pass of each block is shortened by its index, so that the passes
                // of a large batch are spread over the steps rather than all in one.
                let count = if cursor.len == 0 {
                    SLOPE_BLOCK_STEPS - (self.first_env / L + bi) % SLOPE_BLOCK_STEPS
                } else {
                    SLOPE_BLOCK_STEPS
                };
                fill_slopes(sh.simd, bank, sh.components, &mut slopes[..count * n2]);
                *cursor = SlopeCursor { pos: 0, len: count };
            }
            let mut pending = [false; L];
            for (l, h) in lane_hot.iter_mut().enumerate() {
                h.was_reset = false;
                h.has_final = false;
                if h.ended && sh.mode == AutoresetMode::NextStep {
                    pending[l] = true;
                    continue;
                }
                let k = &sh.consts[h.consts_index as usize];
                let a = (lo + l) * ACT_DIM;
                env::command(k, block, l, h, &self.actions[a..a + ACT_DIM]);
            }
            block.fin_prev = block.fin;
            let now = &slopes[cursor.pos * n2..(cursor.pos + 1) * n2];
            integrate(sh.simd, block, now, k0.substeps, k0.dt);
            cursor.pos += 1;
            for (l, h) in lane_hot.iter_mut().enumerate() {
                let k = &sh.consts[h.consts_index as usize];
                let c = &mut self.cold[lo + l];
                let row = &mut self.obs[(lo + l) * OBS_DIM..(lo + l + 1) * OBS_DIM];
                // The lane as one struct, built afresh for each call.
                macro_rules! this_lane {
                    () => {
                        LaneMut {
                            block,
                            bank,
                            lane: l,
                            hot: h,
                            cold: c,
                            row,
                        }
                    };
                }
                if pending[l] {
                    env::reset_lane(k, this_lane!(), None);
                    refill_lane(sh, bank, l, slopes, *cursor);
                    h.reward = 0.0;
                    h.terminated = false;
                    h.truncated = false;
                    continue;
                }
                let blown = match env::finish_step(k, this_lane!(), self.first_env + lo + l) {
                    Ok(()) => false,
                    Err(e) => {
                        if result.is_ok() {
                            result = Err(e);
                        }
                        true
                    }
                };
                let ended = !blown && (h.terminated || h.truncated);
                if ended {
                    h.ended = true;
                    if sh.mode == AutoresetMode::SameStep {
                        c.final_obs.copy_from_slice(row);
                        c.final_info = env::info::compute(k, block, l, h);
                    }
                }
                // `SameStep` starts the next episode of an ended env now — and of one that
                // blew up, so that the batch recovers (`NextStep` does both on the next step;
                // `Disabled` waits for a masked reset).
                if sh.mode == AutoresetMode::SameStep && (ended || blown) {
                    env::reset_lane(k, this_lane!(), None);
                    refill_lane(sh, bank, l, slopes, *cursor);
                    h.has_final = ended;
                }
            }
        }
        result
    }
}
