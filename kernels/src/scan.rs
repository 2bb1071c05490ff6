//! Exclusive prefix sum of `u32` values, in blocks of [`BLOCK`] elements.
//!
//! The host calls [`scan_blocks`] (each block scanned locally, its total written out), scans the
//! block totals recursively, then adds them back with [`add_block_offsets`].

use crate::constants::{BLOCK, ITEMS_PER_THREAD, WORKGROUP};
use cubecl::prelude::*;

/// Inclusive scan of one value per thread over the workgroup (Hillis–Steele in shared memory).
/// Returns the inclusive prefix for this thread; `totals[WORKGROUP-1]` is the block sum after it.
#[cube]
pub fn workgroup_inclusive_scan(value: u32, totals: &mut Shared<[u32]>) -> u32 {
    let t = UNIT_POS as usize;
    totals[t] = value;
    sync_cube();
    let mut offset = 1usize;
    while offset < WORKGROUP as usize {
        let mut v = totals[t];
        if t >= offset {
            v += totals[t - offset];
        }
        sync_cube();
        totals[t] = v;
        sync_cube();
        offset *= 2;
    }
    totals[t]
}

/// Block-local exclusive scan: `output[i] = Σ_{block start ≤ j < i} input[j]`, and
/// `block_sums[block] = Σ block`. Launch with `WORKGROUP` threads and one cube per block.
#[cube(launch)]
pub fn scan_blocks(input: &[u32], output: &mut [u32], block_sums: &mut [u32], n: u32) {
    let t = UNIT_POS;
    let block = CUBE_POS_X;
    let base = block * BLOCK + t * ITEMS_PER_THREAD;
    let mut local = 0u32;
    for k in 0..ITEMS_PER_THREAD {
        let i = base + k;
        if i < n {
            local += input[i as usize];
        }
    }
    let mut totals = Shared::<[u32]>::new_slice(WORKGROUP as usize);
    let inclusive = workgroup_inclusive_scan(local, &mut totals);
    let mut running = inclusive - local;
    for k in 0..ITEMS_PER_THREAD {
        let i = base + k;
        if i < n {
            let v = input[i as usize];
            output[i as usize] = running;
            running += v;
        }
    }
    if t == WORKGROUP - 1 {
        block_sums[block as usize] = totals[(WORKGROUP - 1) as usize];
    }
}

/// `data[i] += offsets[i / BLOCK]` for `i < n`: turns block-local scans into a global scan.
#[cube(launch)]
pub fn add_block_offsets(data: &mut [u32], offsets: &[u32], n: u32) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        data[i as usize] += offsets[(i / BLOCK) as usize];
    }
}
