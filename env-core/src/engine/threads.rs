//! Splitting a step over threads.
//!
//! From [`MIN_PARALLEL_ENVS`] envs on, with more than one thread, the batch is cut into one
//! contiguous part per thread: the calling thread steps the first part itself while the
//! pool's workers step the others (one hand-off per worker and step; the caller is never
//! idle). A worker that was asleep starts late (waking a thread costs tens of µs on a VM), so
//! the caller's part is made larger by the workers' measured lateness, in envs (a moving
//! average). The split only decides which thread computes which env: results do not depend
//! on it.
//!
//! # Fork
//! A pool's worker threads do not survive `fork()`: in the child they do not exist, and a
//! job handed to them would wait forever. Every pool finstab uses is a [`ProcessPool`],
//! which knows the process that built it. In another process (a forked child) the batch's
//! read-only paths (the sensors' and the infos' parts, the renderer's pool) run every part
//! on the calling thread, and the next parallel step builds a new pool; the old one is leaked, never dropped (dropping it would signal threads
//! that are not there). Results do not depend on it. The check is one `getpid` per parallel
//! call, never per env.

use crate::error::EnvError;

use super::lanes::{Chunk, Shared};

/// Below this many envs a batch is stepped on the calling thread (the hand-off to the
/// worker threads costs more than it saves).
pub const MIN_PARALLEL_ENVS: usize = 512;

/// Most threads a batch may use (the calling thread included): more than any machine this
/// runs on has cores, few enough that a typo cannot spawn thousands of threads.
pub const MAX_THREADS: usize = 1024;

/// A rayon thread pool that knows which process built it, so that a forked child never
/// hands work to the parent's threads (see the [module docs](self)).
///
/// [`ProcessPool::get`] gives the pool only in the process that built it;
/// [`ProcessPool::current`] rebuilds it (same number of threads) in any other. A pool left
/// over from another process is leaked instead of dropped.
pub struct ProcessPool {
    /// Always Some but inside [`ProcessPool::current`] and `drop`.
    pool: Option<rayon::ThreadPool>,
    /// The process that built `pool`.
    pid: u32,
    /// Threads asked for (0: rayon's default, `RAYON_NUM_THREADS` or one per core).
    threads: usize,
    name: &'static str,
}

impl std::fmt::Debug for ProcessPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProcessPool")
            .field("name", &self.name)
            .field("threads", &self.num_threads())
            .field("pid", &self.pid)
            .finish()
    }
}

impl ProcessPool {
    /// A pool of `threads` worker threads named `name-0`, `name-1` … (0: rayon's default
    /// number, `RAYON_NUM_THREADS` if set, else one per core).
    pub fn new(threads: usize, name: &'static str) -> Result<Self, EnvError> {
        Ok(ProcessPool {
            pool: Some(Self::build(threads, name)?),
            pid: std::process::id(),
            threads,
            name,
        })
    }

    fn build(threads: usize, name: &'static str) -> Result<rayon::ThreadPool, EnvError> {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(move |i| format!("{name}-{i}"))
            .build()
            .map_err(|e| EnvError::ThreadPool(e.to_string()))
    }

    /// The pool, if this process built it (None in a forked child: run on the calling
    /// thread instead, or call [`ProcessPool::current`]).
    pub fn get(&self) -> Option<&rayon::ThreadPool> {
        match &self.pool {
            Some(p) if self.pid == std::process::id() => Some(p),
            _ => None,
        }
    }

    /// The pool, rebuilt first if another process built it (the old one is leaked).
    pub fn current(&mut self) -> Result<&rayon::ThreadPool, EnvError> {
        let pid = std::process::id();
        if self.pid != pid || self.pool.is_none() {
            let fresh = Self::build(self.threads, self.name)?;
            // The old pool's threads are not in this process: leak it, never drop it.
            std::mem::forget(self.pool.replace(fresh));
            self.pid = pid;
        }
        self.pool
            .as_ref()
            .ok_or_else(|| EnvError::ThreadPool("the pool is missing".into()))
    }

    /// Test hook: makes the pool look built by another process (as in a forked child), so
    /// that the tests of the fallback and the rebuild run without forking. Its threads are
    /// leaked, as in a child.
    #[doc(hidden)]
    pub fn pretend_foreign_for_tests(&mut self) {
        self.pid = self.pid.wrapping_add(1);
    }

    /// Number of worker threads.
    pub fn num_threads(&self) -> usize {
        self.pool
            .as_ref()
            .map_or(self.threads, |p| p.current_num_threads())
    }
}

impl Drop for ProcessPool {
    fn drop(&mut self) {
        if self.pid != std::process::id() {
            std::mem::forget(self.pool.take());
        }
    }
}

/// The outcome of one part of a parallel step.
#[derive(Clone, Debug)]
struct PartResult {
    result: Result<(), EnvError>,
    /// When the part started, s after the step began (the caller's is 0).
    start_s: f64,
    used: bool,
}

impl Default for PartResult {
    fn default() -> Self {
        PartResult {
            result: Ok(()),
            start_s: 0.0,
            used: false,
        }
    }
}

/// The batch's threads: the calling thread and a pool of `count − 1` workers.
pub(crate) struct Threads {
    count: usize,
    pool: Option<ProcessPool>,
    /// One result per part of a parallel step (allocated with the pool, not per step).
    parts: Vec<PartResult>,
    /// Moving average of how late the workers start, in envs.
    lateness_envs: f64,
}

impl Threads {
    /// `num_threads` threads (0 = one per core), at most [`MAX_THREADS`].
    pub fn new(num_threads: usize) -> Result<Self, EnvError> {
        if num_threads > MAX_THREADS {
            return Err(EnvError::InvalidArgument {
                argument: "num_threads",
                message: format!(
                    "{num_threads} is more than {MAX_THREADS} (0 = one per core, 1 = the \
                     calling thread only)"
                ),
            });
        }
        let count = if num_threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            num_threads
        };
        // The calling thread steps one part of the batch itself: the pool holds the others.
        let pool = if count > 1 {
            Some(ProcessPool::new(count - 1, "finstab")?)
        } else {
            None
        };
        Ok(Threads {
            count,
            pool,
            parts: vec![PartResult::default(); count],
            lateness_envs: 0.0,
        })
    }

    /// Number of threads, the calling thread included.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Test hook: see [`ProcessPool::pretend_foreign_for_tests`].
    pub fn pretend_forked_for_tests(&mut self) {
        if let Some(p) = &mut self.pool {
            p.pretend_foreign_for_tests();
        }
    }

    /// Runs `f(first, part)` over `items` cut into one contiguous part per thread (the
    /// calling thread takes the first), or over all of them on the calling thread when there
    /// are fewer than [`MIN_PARALLEL_ENVS`] items or no workers. `first` is the index of the
    /// part's first item.
    pub fn for_each_part<T: Send>(&self, items: &mut [T], f: impl Fn(usize, &mut [T]) + Sync) {
        let per = self.part_len(items.len());
        if per >= items.len() {
            return f(0, items);
        }
        let mut parts: Vec<(usize, &mut [T])> = items
            .chunks_mut(per)
            .enumerate()
            .map(|(k, part)| (k * per, part))
            .collect();
        self.run_parts(&mut parts, |(first, part)| f(*first, part));
    }

    /// The part length [`Threads::for_each_part`] would cut `n` items into (`n` itself when
    /// they stay on the calling thread).
    pub fn part_len(&self, n: usize) -> usize {
        match &self.pool {
            Some(_) if n >= MIN_PARALLEL_ENVS => n.div_ceil(self.count),
            _ => n,
        }
    }

    /// Runs `f` on every part of `parts`, each on its own thread (the calling thread takes
    /// the first), as cut by [`Threads::part_len`]: at most [`Threads::count`] parts.
    /// In a forked child, before the next step has rebuilt the pool, every part runs on
    /// the calling thread.
    pub fn run_parts<P: Send>(&self, parts: &mut [P], f: impl Fn(&mut P) + Sync) {
        let pool = match &self.pool {
            Some(p) if parts.len() > 1 => p.get(),
            _ => None,
        };
        let Some(pool) = pool else {
            return parts.iter_mut().for_each(f);
        };
        let f = &f;
        pool.in_place_scope(|scope| {
            let mut it = parts.iter_mut();
            let first = it.next();
            for p in it {
                scope.spawn(move |_| f(p));
            }
            if let Some(p) = first {
                f(p);
            }
        });
    }

    /// The worker pool, if any and if this process built it (the renderer draws on it).
    #[cfg(feature = "render")]
    pub fn pool(&self) -> Option<&rayon::ThreadPool> {
        self.pool.as_ref().and_then(ProcessPool::get)
    }

    /// Steps a whole batch (`chunk`), in parallel when it has at least
    /// [`MIN_PARALLEL_ENVS`] envs and there are workers (in a forked child, on a pool
    /// rebuilt first). Fails without any change if that pool cannot be built.
    pub fn step<const L: usize>(
        &mut self,
        sh: &Shared<'_>,
        chunk: Chunk<'_, L>,
    ) -> Result<(), EnvError> {
        let num_envs = chunk.hot.len();
        let pool = match &mut self.pool {
            Some(p) if num_envs >= MIN_PARALLEL_ENVS => p.current()?,
            _ => return chunk.step(sh),
        };
        let nblocks = chunk.blocks.len();
        let t = self.parts.len().max(1);
        // Blocks of the caller's part and of each worker's.
        let shift = (self.lateness_envs / L as f64).round() as usize;
        let caller = ((nblocks + (t - 1) * shift).div_ceil(t)).clamp(1, nblocks);
        let worker = (nblocks - caller).div_ceil(t - 1).max(1);
        for p in self.parts.iter_mut() {
            *p = PartResult::default();
        }
        let t0 = std::time::Instant::now();
        let mut caller_time = 0.0;
        let mut caller_envs = 0usize;
        let parts = &mut self.parts[..];
        pool.in_place_scope(|scope| {
            let mut rest = chunk;
            let mut res = &mut parts[..];
            let mut mine = None;
            while !rest.blocks.is_empty() && !res.is_empty() {
                let nb = if mine.is_none() { caller } else { worker };
                let (part, tail) = rest.split_blocks(nb, sh);
                let Some((r0, r1)) = res.split_first_mut() else {
                    break;
                };
                if mine.is_none() {
                    mine = Some((part, r0));
                } else {
                    scope.spawn(move |_| {
                        r0.start_s = t0.elapsed().as_secs_f64();
                        r0.used = true;
                        r0.result = part.step(sh);
                    });
                }
                (rest, res) = (tail, r1);
            }
            if let Some((part, r)) = mine {
                let s = std::time::Instant::now();
                caller_envs = part.hot.len();
                r.used = true;
                r.result = part.step(sh);
                caller_time = s.elapsed().as_secs_f64();
            }
        });
        // Update the lateness estimate (in envs of the caller's measured speed).
        let late: Vec<f64> = self
            .parts
            .iter()
            .skip(1)
            .filter(|p| p.used)
            .map(|p| p.start_s)
            .collect();
        if !late.is_empty() && caller_envs > 0 && caller_time > 0.0 {
            let per_env = caller_time / caller_envs as f64;
            let mean = late.iter().sum::<f64>() / late.len() as f64;
            let target = (mean / per_env).min(max_lateness_envs(nblocks * L, t));
            self.lateness_envs = 0.8 * self.lateness_envs + 0.2 * target;
        }
        // The first error in env order (the parts are in env order).
        self.parts
            .iter()
            .find(|r| r.result.is_err())
            .map_or(Ok(()), |r| r.result.clone())
    }
}

/// The largest lateness worth compensating, envs: the caller never takes more than all but
/// one block per worker of the `n` envs.
fn max_lateness_envs(n: usize, threads: usize) -> f64 {
    (n as f64) * (threads as f64 - 1.0) / threads as f64
}
