//! One pass of a stable least-significant-digit radix sort of `u32` keys with `u32` values.
//!
//! Per pass (digit = `(key >> shift) & (RADIX_BINS-1)`): [`radix_count`] writes a digit-major
//! histogram `hist[digit * num_blocks + block]`, the host scans it exclusively, and
//! [`radix_scatter`] moves every element to `hist[digit, block] + rank within its block`.
//! Ranks are stable because thread `t` owns the consecutive elements `4t..4t+3` of its block.

use crate::constants::{BLOCK, ITEMS_PER_THREAD, RADIX_BINS, WORKGROUP};
use crate::scan::workgroup_inclusive_scan;
use cubecl::prelude::*;

/// Per-thread digit counts of this block into `counts[digit * WORKGROUP + thread]`.
#[cube]
fn count_thread_digits(keys: &[u32], n: u32, shift: u32, counts: &mut Shared<[u32]>) {
    let t = UNIT_POS;
    for d in 0..RADIX_BINS {
        counts[(d * WORKGROUP + t) as usize] = 0u32;
    }
    let base = CUBE_POS_X * BLOCK + t * ITEMS_PER_THREAD;
    for k in 0..ITEMS_PER_THREAD {
        let i = base + k;
        if i < n {
            let d = (keys[i as usize] >> shift) & (RADIX_BINS - 1);
            counts[(d * WORKGROUP + t) as usize] += 1u32;
        }
    }
    sync_cube();
}

/// Digit histogram of each block: `hist[digit * num_blocks + block]`.
#[cube(launch)]
pub fn radix_count(keys: &[u32], hist: &mut [u32], n: u32, shift: u32, num_blocks: u32) {
    let mut counts = Shared::<[u32]>::new_slice((RADIX_BINS * WORKGROUP) as usize);
    count_thread_digits(keys, n, shift, &mut counts);
    let t = UNIT_POS;
    if t < RADIX_BINS {
        let mut sum = 0u32;
        for j in 0..WORKGROUP {
            sum += counts[(t * WORKGROUP + j) as usize];
        }
        hist[(t * num_blocks + CUBE_POS_X) as usize] = sum;
    }
}

/// Stable scatter of keys and values to their sorted position of this pass, given the
/// exclusively scanned digit-major histogram `offsets`.
#[cube(launch)]
pub fn radix_scatter(
    keys_in: &[u32],
    values_in: &[u32],
    keys_out: &mut [u32],
    values_out: &mut [u32],
    offsets: &[u32],
    n: u32,
    shift: u32,
    num_blocks: u32,
) {
    let t = UNIT_POS;
    let block = CUBE_POS_X;
    let mut counts = Shared::<[u32]>::new_slice((RADIX_BINS * WORKGROUP) as usize);
    count_thread_digits(keys_in, n, shift, &mut counts);

    // Exclusive scan of the digit-major count table (RADIX_BINS * WORKGROUP entries):
    // thread t owns entries [t*RADIX_BINS, (t+1)*RADIX_BINS).
    let chunk = t * RADIX_BINS;
    let mut own = 0u32;
    for k in 0..RADIX_BINS {
        own += counts[(chunk + k) as usize];
    }
    let mut totals = Shared::<[u32]>::new_slice(WORKGROUP as usize);
    let inclusive = workgroup_inclusive_scan(own, &mut totals);
    let mut running = inclusive - own;
    for k in 0..RADIX_BINS {
        let c = counts[(chunk + k) as usize];
        counts[(chunk + k) as usize] = running;
        running += c;
    }
    sync_cube();

    let base = block * BLOCK + t * ITEMS_PER_THREAD;
    for k in 0..ITEMS_PER_THREAD {
        let i = base + k;
        if i < n {
            let key = keys_in[i as usize];
            let d = (key >> shift) & (RADIX_BINS - 1);
            // Earlier elements of this thread with the same digit.
            let mut same_before = 0u32;
            for j in 0..k {
                if ((keys_in[(base + j) as usize] >> shift) & (RADIX_BINS - 1)) == d {
                    same_before += 1u32;
                }
            }
            // Elements of this block with a smaller digit, then earlier threads with digit d.
            let before_in_block = counts[(d * WORKGROUP + t) as usize];
            let digit_start_in_block = counts[(d * WORKGROUP) as usize];
            let rank = before_in_block - digit_start_in_block + same_before;
            let dst = offsets[(d * num_blocks + block) as usize] + rank;
            keys_out[dst as usize] = key;
            values_out[dst as usize] = values_in[i as usize];
        }
    }
}
