//! Switches of the tile and SSIM kernels for A/B runs of one binary, and the binning's stage
//! timer: plain values carried by each render's options (and by a run's `[kernels]` section,
//! written to its `config.toml`), never read from the environment inside the library.
//!
//! Every refinement is on by default; each was kept because it measured faster on the training
//! step (docs/rasterizer.md). Results with one off are the same up to float summation order.

use prisplat_kernels::constants::ROWS_PER_THREAD;
use serde::{Deserialize, Serialize};

/// Pixel rows per thread the direct kernels may be built with (the tile's 16 rows split
/// evenly).
pub const ALLOWED_ROWS_PER_THREAD: [u32; 5] = [1, 2, 4, 8, 16];

/// Smallest `kernels.max_intersections` a config may set: 65 536 intersections, a 1080p
/// image's 8 160 tiles at 8 Gaussians each. Renders with less per pass would split into
/// hundreds of passes; tests set smaller limits on [`KernelTuning`] directly.
pub const MIN_PASS_INTERSECTIONS: u64 = 1 << 16;

/// One kernel refinement that can be switched off.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Refinement {
    /// The direct forward blends two pixel columns per thread (one Gaussian load serves 32
    /// pixels), else one.
    TwoColumns,
    /// The same for the direct backward.
    TwoColumnsBackward,
    /// The direct backward keeps one running sum per pixel for the α-gradient instead of three
    /// colour buffers.
    MergedBuffer,
    /// `TileKernel::Auto` picks `DirectPlanes` where the adapter has fixed-size planes, else
    /// `Direct`.
    PlaneOps,
    /// The fused SSIM passes compute `SSIM_RUN` outputs per thread, else one.
    SsimRuns,
}

impl Refinement {
    /// Every refinement, in the order of docs/rasterizer.md.
    pub const ALL: [Refinement; 5] = [
        Refinement::TwoColumns,
        Refinement::TwoColumnsBackward,
        Refinement::MergedBuffer,
        Refinement::PlaneOps,
        Refinement::SsimRuns,
    ];

    /// Its name in configs and on command lines (`two_columns`, …).
    pub fn name(self) -> &'static str {
        match self {
            Refinement::TwoColumns => "two_columns",
            Refinement::TwoColumnsBackward => "two_columns_backward",
            Refinement::MergedBuffer => "merged_buffer",
            Refinement::PlaneOps => "plane_ops",
            Refinement::SsimRuns => "ssim_runs",
        }
    }

    /// The refinement called `name`, or an error listing the names.
    pub fn parse(name: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|r| r.name() == name.trim())
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|r| r.name()).collect();
                format!(
                    "unknown kernel refinement `{name}` (known: {})",
                    names.join(", ")
                )
            })
    }
}

/// `[kernels]`: which refinements are off, the direct kernels' rows per thread, and whether
/// the binning prints its stage times.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KernelTuning {
    /// Refinements switched off (default: none).
    pub off: Vec<Refinement>,
    /// Pixel rows per thread of the direct kernels, one of [`ALLOWED_ROWS_PER_THREAD`]; 0 =
    /// the built-in `ROWS_PER_THREAD` (16).
    pub rows_per_thread: u32,
    /// Sync after each binning and blending stage and print its time to stderr (slow; for
    /// kernel work).
    pub profile_stages: bool,
    /// The deterministic mode: the backward sums each Gaussian's gradient in a fixed order
    /// (per-tile partials in thread order, then each Gaussian's tiles in emission order; no
    /// float atomics), so the same inputs give the same bits on every run. Runs the direct
    /// kernels on every adapter (on GPUs the shared-memory pair is faster); its cost is
    /// measured in docs/rasterizer.md.
    pub deterministic: bool,
    /// Most tile intersections one binning pass holds; 0 (default) = what one storage binding
    /// of the device holds (33.5 M `u32` keys at 128 MiB). A render that needs more is split
    /// into tile-aligned regions binned one after another (`crate::render::regions`), with
    /// the same pixels and gradients up to float rounding. Lower it to bound a pass's memory
    /// (each intersection costs about 20 bytes in the binning's buffers).
    pub max_intersections: u64,
}

impl KernelTuning {
    /// Whether `refinement` is on.
    pub fn is_on(&self, refinement: Refinement) -> bool {
        !self.off.contains(&refinement)
    }

    /// This tuning with `refinement` also off.
    pub fn without(&self, refinement: Refinement) -> Self {
        let mut t = self.clone();
        if t.is_on(refinement) {
            t.off.push(refinement);
        }
        t
    }

    /// Rows per thread the direct kernels are launched with.
    pub fn rows_per_thread(&self) -> u32 {
        if self.rows_per_thread == 0 {
            ROWS_PER_THREAD
        } else {
            self.rows_per_thread
        }
    }

    /// Checks `rows_per_thread` and `max_intersections` (the message names the key).
    pub fn validate(&self) -> Result<(), String> {
        if self.max_intersections != 0 && self.max_intersections < MIN_PASS_INTERSECTIONS {
            return Err(format!(
                "kernels.max_intersections = {}: must be 0 (the device's limit) or at least \
                 {MIN_PASS_INTERSECTIONS} (fewer splits a render into a pass per few tiles)",
                self.max_intersections
            ));
        }
        if self.rows_per_thread != 0 && !ALLOWED_ROWS_PER_THREAD.contains(&self.rows_per_thread) {
            return Err(format!(
                "kernels.rows_per_thread = {}: must be 0 (built-in) or one of {ALLOWED_ROWS_PER_THREAD:?}",
                self.rows_per_thread
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_known_ones() {
        for r in Refinement::ALL {
            assert_eq!(Refinement::parse(r.name()), Ok(r));
            let toml = toml::to_string(&KernelTuning {
                off: vec![r],
                ..KernelTuning::default()
            })
            .unwrap();
            assert!(toml.contains(r.name()), "{toml}");
        }
        let err = Refinement::parse("two_colums").unwrap_err();
        assert!(
            err.contains("two_colums") && err.contains("merged_buffer"),
            "{err}"
        );
    }

    #[test]
    fn defaults_are_everything_on_at_the_built_in_rows() {
        let t = KernelTuning::default();
        assert!(Refinement::ALL.iter().all(|&r| t.is_on(r)));
        assert_eq!(t.rows_per_thread(), ROWS_PER_THREAD);
        assert!(!t.without(Refinement::PlaneOps).is_on(Refinement::PlaneOps));
        assert_eq!(
            t.without(Refinement::PlaneOps)
                .without(Refinement::PlaneOps)
                .off,
            vec![Refinement::PlaneOps]
        );
        assert!(t.validate().is_ok());
        let bad = KernelTuning {
            rows_per_thread: 3,
            ..KernelTuning::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .contains("kernels.rows_per_thread")
        );
        let tiny_pass = KernelTuning {
            max_intersections: 1000,
            ..KernelTuning::default()
        };
        assert!(
            tiny_pass
                .validate()
                .unwrap_err()
                .contains("kernels.max_intersections")
        );
        let bounded = KernelTuning {
            max_intersections: MIN_PASS_INTERSECTIONS,
            ..KernelTuning::default()
        };
        assert!(bounded.validate().is_ok());
    }
}
