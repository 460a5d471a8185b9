//! The batch's integrator state in blocks of `L` lanes, and one pass of a step or a reset
//! over a contiguous chunk of envs.

use crate::env::observation::OBS_DIM;
use crate::env::{self, Cold, Consts, Hot, LaneMut, ACT_DIM};
use crate::error::{try_vec, EnvError};
use crate::kernel::{integrate, Block, Simd};
use crate::waves::{bank_len, init_bank};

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

/// The integrator state of a batch, in blocks of `L` envs.
#[derive(Clone)]
pub(crate) struct Lanes<const L: usize> {
    pub blocks: Vec<Block<L>>,
    /// Wave phasor banks, one per block, back to back ([`crate::waves`]).
    pub banks: Vec<f64>,
}

impl<const L: usize> Lanes<L> {
    pub fn new(n: usize, components: usize) -> Result<Self, EnvError> {
        let nblocks = n.div_ceil(L);
        let len = bank_len(components, L);
        let mut banks = try_vec(nblocks * len, 0.0, "num_envs", "the wave phasor banks")?;
        for bank in banks.chunks_exact_mut(len) {
            init_bank(bank, components, L);
        }
        Ok(Lanes {
            blocks: try_vec(nblocks, Block::inert(), "num_envs", "the integrator state")?,
            banks,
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
        env::reset_lane(
            k,
            LaneMut {
                block: &mut self.blocks[bi],
                bank: &mut self.banks[bi * len..(bi + 1) * len],
                lane,
                hot,
                cold,
                row,
            },
            seed,
        );
    }
}

/// Blocks of one env for small batches (no wasted lanes), of [`super::LANES`] otherwise.
#[derive(Clone)]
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
        let (h0, h1) = self.hot.split_at_mut(ne);
        let (c0, c1) = self.cold.split_at_mut(ne);
        let (o0, o1) = self.obs.split_at_mut(ne * OBS_DIM);
        let (a0, a1) = self.actions.split_at(ne * ACT_DIM);
        (
            Chunk {
                first_env: self.first_env,
                blocks: b0,
                banks: w0,
                hot: h0,
                cold: c0,
                obs: o0,
                actions: a0,
            },
            Chunk {
                first_env: self.first_env + ne,
                blocks: b1,
                banks: w1,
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
        let mut result = Ok(());
        let k0 = &sh.consts[0];
        for (bi, block) in self.blocks.iter_mut().enumerate() {
            let lo = bi * L;
            let hi = (lo + L).min(self.hot.len());
            let lane_hot = &mut self.hot[lo..hi];
            let bank = &mut self.banks[bi * len..(bi + 1) * len];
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
            integrate(sh.simd, block, bank, sh.components, k0.substeps, k0.dt);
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
                    h.has_final = ended;
                }
            }
        }
        result
    }
}
