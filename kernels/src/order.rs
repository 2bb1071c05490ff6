//! Sort keys that order rows by a float value, for the stable radix sort of [`crate::radix`]:
//! used outside the rasterizer to rank and compact rows on the device (density control).

use cubecl::prelude::*;

/// Sign bit of an `f32`.
const SIGN_BIT: u32 = 0x8000_0000;

/// For `i < n`: `keys[i]` sorts `values` from largest to smallest under an ascending unsigned
/// sort, `ids[i] = i`. The map is the usual order-preserving one (negative floats: all bits
/// flipped; non-negative: the sign bit set), complemented for the descending order. `values`
/// must hold no NaN (its bits would sort as the largest or smallest value by sign).
#[cube(launch)]
pub fn descending_keys(values: &[f32], keys: &mut [u32], ids: &mut [u32], n: u32) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        let bits = u32::reinterpret(values[i as usize]);
        let mut ascending = bits + SIGN_BIT;
        if bits >= SIGN_BIT {
            ascending = u32::MAX - bits;
        }
        keys[i as usize] = u32::MAX - ascending;
        ids[i as usize] = i;
    }
}

/// `flags[i] = 1` where `values[i] ≠ 0` (NaN counts as set), else 0, for `i < n`: the input of
/// a scan whose total counts the set rows.
#[cube(launch)]
pub fn nonzero_flags(values: &[f32], flags: &mut [u32], n: u32) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        let mut flag = 0u32;
        if values[i as usize] != 0.0 {
            flag = 1u32;
        }
        flags[i as usize] = flag;
    }
}
