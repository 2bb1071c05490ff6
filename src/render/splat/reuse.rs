//! The forward's tile binning, kept for the backward of the same render.
//!
//! The backward needs the forward's depth-sorted tile lists. Their length is only known after
//! a device readback, so they cannot be outputs of the (statically shaped) fused op; instead
//! the CubeCL forward leaves them here and the backward takes them when its inputs are the
//! very buffers the forward binned (same allocation ids, offsets and grid). The entry holds
//! clones of those inputs, so their memory can be neither freed and reused nor mutated in
//! place while it waits: a match is exact. A miss (an evaluation render that is never
//! differentiated pushed it out) recomputes the binning, which gives the same lists because the
//! sorts are stable. Saves two radix sorts, the scans and a readback per training step
//! (docs/training_benchmark.md).

use burn_cubecl::tensor::CubeTensor;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Renders whose binning is kept: the training render plus a few untracked renders (evaluation,
/// another thread's work) issued before its backward runs.
pub const KEPT_BINNINGS: usize = 4;

/// Identity of a binning's inputs `[means2d, conics, opacities, depths]` as the op received
/// them (before they are made contiguous, which may copy) and the grid size.
pub(super) struct BinningKey {
    inputs: [CubeTensor; 4],
    grid: (u32, u32),
}

impl BinningKey {
    /// The key of binning `inputs` on a `width × height` image.
    pub(super) fn new(inputs: [&CubeTensor; 4], width: u32, height: u32) -> Self {
        Self {
            inputs: inputs.map(Clone::clone),
            grid: (width, height),
        }
    }

    fn matches(&self, other: &BinningKey) -> bool {
        self.grid == other.grid
            && self
                .inputs
                .iter()
                .zip(&other.inputs)
                .all(|(a, b)| same_buffer(a, b))
    }
}

/// Whether two tensors view the same bytes of the same allocation with the same layout.
fn same_buffer(a: &CubeTensor, b: &CubeTensor) -> bool {
    a.handle.service == b.handle.service
        && a.handle.memory.descriptor().id == b.handle.memory.descriptor().id
        && a.handle.offset_start == b.handle.offset_start
        && a.handle.offset_end == b.handle.offset_end
        && a.meta.shape() == b.meta.shape()
        && a.meta.strides() == b.meta.strides()
        && a.dtype == b.dtype
}

/// A small most-recent-first store of binnings `V` keyed by their inputs, shared by all threads
/// (fused ops may run on another thread than the one that issued them).
pub(super) struct BinningStore<V> {
    entries: Mutex<Vec<(BinningKey, V)>>,
    reused: AtomicU64,
}

impl<V> BinningStore<V> {
    /// An empty store.
    pub(super) const fn new() -> Self {
        Self {
            entries: Mutex::new(Vec::new()),
            reused: AtomicU64::new(0),
        }
    }

    /// Keeps `value` for `key`, dropping the oldest entry beyond [`KEPT_BINNINGS`].
    pub(super) fn put(&self, key: BinningKey, value: V) {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        entries.retain(|(k, _)| !k.matches(&key));
        entries.insert(0, (key, value));
        entries.truncate(KEPT_BINNINGS);
    }

    /// Removes and returns the binning of `key`, if kept (and counts the reuse).
    pub(super) fn take(&self, key: &BinningKey) -> Option<V> {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let at = entries.iter().position(|(k, _)| k.matches(key))?;
        self.reused.fetch_add(1, Ordering::Relaxed);
        Some(entries.remove(at).1)
    }

    /// How many binnings backward passes reused, over the whole process.
    pub(super) fn reused(&self) -> u64 {
        self.reused.load(Ordering::Relaxed)
    }
}
