//! One pass of a stable least-significant-digit radix sort of `u32` keys with `u32` values.
//!
//! Per pass (digit = `(key >> shift) & (RADIX_BINS-1)`): [`radix_count`] writes a digit-major
//! histogram `hist[digit * num_blocks + block]`, the host scans it exclusively, and
//! [`radix_scatter`] moves every element to `hist[digit, block] + rank within its block`.
//! Ranks are stable because thread `t` owns the consecutive elements
//! `RADIX_ITEMS_PER_THREAD·t ..` of its block.
//!
//! Each thread keeps its keys and digits in registers and counts them there (fully unrolled
//! loops over compile-time indices): on lavapipe every shared- or global-memory access whose
//! index is not a compile-time constant is a loop over the SIMD lanes, so the per-digit
//! bookkeeping (a 16-entry table row per thread) is paid once per `RADIX_ITEMS_PER_THREAD`
//! elements, and no element is counted with a read-modify-write of shared memory.

use crate::constants::{RADIX_BINS, RADIX_BLOCK, RADIX_ITEMS_PER_THREAD, WORKGROUP};
use crate::scan::workgroup_inclusive_scan;
use cubecl::prelude::*;

/// This thread's keys (`u32::MAX` past `n`, never counted) and whether each is in range.
#[cube]
fn load_keys(keys: &[u32], n: u32) -> (Array<u32>, Array<u32>) {
    let items = comptime![RADIX_ITEMS_PER_THREAD as usize];
    let mut own = Array::<u32>::new(items);
    let mut valid = Array::<u32>::new(items);
    let base = CUBE_POS_X * RADIX_BLOCK + UNIT_POS * RADIX_ITEMS_PER_THREAD;
    #[unroll]
    for k in 0..items {
        let i = base + k as u32;
        own[k] = u32::MAX;
        valid[k] = 0u32;
        if i < n {
            own[k] = keys[i as usize];
            valid[k] = 1u32;
        }
    }
    (own, valid)
}

/// Per-thread digit counts of this block into `counts[digit * WORKGROUP + thread]`, counted in
/// registers from the thread's `digits` (`valid` marks the elements below `n`).
#[cube]
fn store_thread_digit_counts(digits: &Array<u32>, valid: &Array<u32>, counts: &mut Shared<[u32]>) {
    let t = UNIT_POS;
    let items = comptime![RADIX_ITEMS_PER_THREAD as usize];
    #[unroll]
    for d in 0..RADIX_BINS {
        let mut count = 0u32;
        #[unroll]
        for k in 0..items {
            if digits[k] == d {
                count += valid[k];
            }
        }
        counts[(d * WORKGROUP + t) as usize] = count;
    }
    sync_cube();
}

/// The digits of `keys` at `shift`.
#[cube]
fn digits_of(keys: &Array<u32>, shift: u32) -> Array<u32> {
    let items = comptime![RADIX_ITEMS_PER_THREAD as usize];
    let mut digits = Array::<u32>::new(items);
    #[unroll]
    for k in 0..items {
        digits[k] = (keys[k] >> shift) & (RADIX_BINS - 1);
    }
    digits
}

/// Digit histogram of each block: `hist[digit * num_blocks + block]`. Launch with `WORKGROUP`
/// threads and one cube per `RADIX_BLOCK` elements.
#[cube(launch)]
pub fn radix_count(keys: &[u32], hist: &mut [u32], n: u32, shift: u32, num_blocks: u32) {
    let mut counts = Shared::<[u32]>::new_slice((RADIX_BINS * WORKGROUP) as usize);
    let (own, valid) = load_keys(keys, n);
    let digits = digits_of(&own, shift);
    store_thread_digit_counts(&digits, &valid, &mut counts);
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
/// exclusively scanned digit-major histogram `offsets`. Same launch as [`radix_count`].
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
    let items = comptime![RADIX_ITEMS_PER_THREAD as usize];
    let mut counts = Shared::<[u32]>::new_slice((RADIX_BINS * WORKGROUP) as usize);
    let (own, valid) = load_keys(keys_in, n);
    let digits = digits_of(&own, shift);
    store_thread_digit_counts(&digits, &valid, &mut counts);

    // Exclusive scan of the digit-major count table (RADIX_BINS * WORKGROUP entries):
    // thread t owns entries [t*RADIX_BINS, (t+1)*RADIX_BINS).
    let chunk = t * RADIX_BINS;
    let mut chunk_sum = 0u32;
    for k in 0..RADIX_BINS {
        chunk_sum += counts[(chunk + k) as usize];
    }
    let mut totals = Shared::<[u32]>::new_slice(WORKGROUP as usize);
    let inclusive = workgroup_inclusive_scan(chunk_sum, &mut totals);
    let mut running = inclusive - chunk_sum;
    for k in 0..RADIX_BINS {
        let c = counts[(chunk + k) as usize];
        counts[(chunk + k) as usize] = running;
        running += c;
    }
    sync_cube();

    let base = block * RADIX_BLOCK + t * RADIX_ITEMS_PER_THREAD;
    #[unroll]
    for k in 0..items {
        if valid[k] == 1u32 {
            let d = digits[k];
            // Earlier elements of this thread with the same digit (registers only).
            let mut same_before = 0u32;
            #[unroll]
            for j in 0..k {
                if digits[j] == d {
                    same_before += 1u32;
                }
            }
            // Elements of this block with a smaller digit, then earlier threads with digit d.
            let before_in_block = counts[(d * WORKGROUP + t) as usize];
            let digit_start_in_block = counts[(d * WORKGROUP) as usize];
            let rank = before_in_block - digit_start_in_block + same_before;
            let dst = offsets[(d * num_blocks + block) as usize] + rank;
            keys_out[dst as usize] = own[k];
            values_out[dst as usize] = values_in[(base + k as u32) as usize];
        }
    }
}
