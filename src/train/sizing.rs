//! Sizing a model by the scene: how many Gaussians, how many SH bands and how many steps a fit
//! spends, chosen from what each one buys on a training-view proxy (never the test views).
//!
//! The proxy is the mean PSNR of a fixed set of *check views* (training views spread evenly,
//! `sizing.check_views`), rendered every `sizing.window` steps after the parameter update and
//! before that step's density control. The same views every time, so two measurements differ
//! by the model's change alone. A measurement within `sizing.reset_recovery` steps after an
//! opacity reset is not used for decisions: the reset's transparent renders are not the
//! model's quality.
//!
//! - Gaussians (`model.max_gaussians = "auto"`): windows alternate between *grow* (the budget
//!   may rise by `growth_step` × the count) and *hold* (the budget stays at the count). The hold
//!   windows measure what optimisation alone gains at that point, so the marginal gain of the
//!   growth is `(ΔPSNR_grow − ΔPSNR_hold) / (ΔN / 1000)` dB per 1 000 added Gaussians, with
//!   `ΔPSNR_hold` the mean per-step gain of the hold windows on both sides of the grow window
//!   (× its length) — a controlled comparison, not the raw gain, which credits optimisation to
//!   growth (measured: without the hold windows the budget of a procedural scene grew to its
//!   cap, every raw gain 0.04–1.7 dB per 1 000; docs/sizing.md). After `growth_patience` scores
//!   in a row below `min_gain_db_per_1k` the budget goes back to the count before the first of
//!   those windows and freezes there, and the unpaid growth is undone at once
//!   (`sizing.unpaid_growth`, [`UnpaidGrowth`]): the model kept at that window's start is
//!   restored, with the step count rewound to it, or the excess is removed lowest accumulated
//!   blend weight first (`gaussian_cap` is the hard cap). Growth that paid, or that no
//!   window scored, is checked again after densification by paired shrink trials
//!   (`shrink_trials`, [`ShrinkTrial`], [`super::shrink_trial`]): the model and a copy shrunk
//!   by a growth step train the same steps from one state, and the smaller goes on unless the
//!   Gaussians it lacks paid on the validation views' static pixels ([`super::held_out`]). At
//!   the end, Gaussians whose accumulated blend weight over the training views is smallest are
//!   pruned, as many as keep every training render within `prune_min_psnr` dB of the unpruned
//!   one, the training photos within `max_loss_db`, and the validation views' static pixels
//!   within `max_drop_share` of what the pruned Gaussians bought ([`super::sizing_final`]).
//! - SH (`sizing.auto_sh`): at each ramp boundary the next band is raised only if the current
//!   band pays — rendering the SH check views with it raises their PSNR against the images,
//!   over their static pixels, by at least `sh_min_gain_db`; otherwise the degree waits for the next boundary. Under
//!   `sh_holdout` those views give the bands no gradient and train at the confirmed degree
//!   ([`SizingState::confirmed_sh_degree`]), so only view dependence that carries over to
//!   unseen views pays. On captures of at least `validation_min_views` views the check views
//!   are `validation_views` views that train with nothing. Captures too sparse for those
//!   (`sparse_sh`, [`SparseSh`]) let the bands follow the ramp up to `sparse_sh_degree`
//!   unchecked. After the fit,
//!   bands whose removal changes every training render by less than `sh_drop_psnr` (PSNR
//!   between the two renders), or gives back on the held-out static pixels at most
//!   `max_drop_share` of what the band bought, are dropped and the PLY is written at the lower
//!   degree.
//! - Steps (`schedule.iterations = "auto"`): once densification and the staged loop are over,
//!   the fit stops after `stop_patience` measurements in a row gain less than
//!   `stop_min_gain_db`; the position learning rate then decays to its final value over a
//!   cool-down of `cooldown_fraction` of the steps done (at least one window).
//!   `iteration_cap` is the hard cap.
//!
//! Every decision is kept in [`SizingState`] (checkpointed, so a resumed run decides the same)
//! and written to `metrics.json` as `"sizing"`.

use serde::{Deserialize, Serialize};

/// A count the configuration fixes (`1000`) or leaves to the fit (`"auto"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Count {
    /// This many.
    Fixed(usize),
    /// Chosen during the fit (see the module docs), up to a cap in `[sizing]`.
    Auto,
}

impl Count {
    /// The fixed value, or `cap` when automatic.
    pub fn or_cap(self, cap: usize) -> usize {
        match self {
            Count::Fixed(n) => n,
            Count::Auto => cap,
        }
    }

    /// Whether the fit chooses the value.
    pub fn is_auto(self) -> bool {
        self == Count::Auto
    }
}

impl From<usize> for Count {
    fn from(n: usize) -> Self {
        Count::Fixed(n)
    }
}

impl std::fmt::Display for Count {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Count::Fixed(n) => write!(f, "{n}"),
            Count::Auto => write!(f, "\"auto\""),
        }
    }
}

/// The word that selects [`Count::Auto`] in TOML.
const AUTO: &str = "auto";

impl Serialize for Count {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Count::Fixed(n) => s.serialize_u64(*n as u64),
            Count::Auto => s.serialize_str(AUTO),
        }
    }
}

impl<'de> Deserialize<'de> for Count {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = Count;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "a whole number ≥ 0 or \"{AUTO}\"")
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Count, E> {
                Ok(Count::Fixed(v as usize))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Count, E> {
                usize::try_from(v)
                    .map(Count::Fixed)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(v), &self))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Count, E> {
                if v == AUTO {
                    Ok(Count::Auto)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// How the Gaussians of growth that did not pay are removed (`sizing.unpaid_growth`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UnpaidGrowth {
    /// Remove the excess, lowest accumulated blend weight first, and keep the rest as trained
    /// (cheapest: no step is spent twice). On the procedural scene the trimmed 30 537 tested
    /// 38.27 dB at step 1 000, the rolled-back 30 565 37.24 dB; on 8 sparse views the trimmed
    /// 31 103 ended 0.3 dB below the rewound ones (docs/sizing.md).
    Trim,
    /// Restore the model (values and Adam moments) kept at the start of the first unpaid grow
    /// window, so the Gaussians it added and everything they did to the others are undone
    /// exactly; the schedule goes on from the decision's iteration, so the steps since are
    /// lost to the model. Falls back to `trim` when the kept model is missing (a run resumed
    /// after the window started). On 8 sparse views it tested as the trim did (30.55 against
    /// 30.53 dB at step 1 000).
    Rollback,
    /// Undo the unpaid windows completely: restore everything the steps since the start of the
    /// first unpaid grow window changed — the Gaussians with their Adam moments and density
    /// statistics, exposure, the mask MLP and its residual histogram, harmonised views, the
    /// sizing's later measurements and SH checks — and rewind the step count to that start, so
    /// the steps since are spent again at the frozen budget, as a run that never tried the
    /// growth would spend them. Costs the undone steps' time (recorded as
    /// [`GrowthStop::rewound_steps`]). Falls back to `trim` as `rollback` does. The default: on 8
    /// sparse views (`configs/bench-auto.toml`, 2 000 steps) it ended at 32.17 dB with 29 827
    /// Gaussians where `trim` ended at 31.85 with 30 765, and on the procedural scene at
    /// 40.49 dB with 29 011 where `trim` ended at 40.24 with 29 777 (docs/sizing.md).
    Rewind,
}

/// How a capture too sparse for validation views (fewer than `sizing.validation_min_views`)
/// sizes its SH bands under `sizing.auto_sh` (`sizing.sparse_sh`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SparseSh {
    /// The bands follow the ramp up to `sizing.sparse_sh_degree` with no check at the ramp and
    /// no view held out; after the fit a band goes only when it carries nothing on the
    /// training renders. The default: no view of a sparse capture reads a band without bias.
    /// On 8 views the held-out views read band 1 at −4.61 dB while it lifted the test views by
    /// +0.12 dB, and in the three sparse fits of 2026-12-19/20 with the hold-out band 1
    /// never rose for the held-out views (docs/sizing.md).
    Ramp,
    /// Check the bands as a denser capture without validation views does (under `sh_holdout`
    /// on held-out training views).
    Check,
}

/// `[sizing]`: thresholds and caps of the automatic choices (see the module docs). The
/// defaults were set from the procedural benchmark fits (docs/sizing.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SizingConfig {
    /// Steps between proxy measurements.
    pub window: usize,
    /// Training views rendered for each measurement and SH check (spread evenly).
    pub check_views: usize,
    /// A measurement this many steps or fewer after an opacity reset is not scored.
    pub reset_recovery: usize,
    /// Hard cap on the Gaussians under `model.max_gaussians = "auto"`.
    pub gaussian_cap: usize,
    /// In each grow window the automatic budget may rise by this fraction of the count (1.0:
    /// double) until growth stops paying. Larger steps grow faster and resolve the count more
    /// coarsely: the budget kept is within a factor `1 + growth_step` of the count where growth
    /// stopped paying.
    pub growth_step: f64,
    /// Windows at the start of the fit that grow as one, before the first hold window: the
    /// budget allows all their growth from step 0, `(1 + growth_step)^initial_grow_windows` ×
    /// the initial count. A grow window is scored against hold windows that reset as it does,
    /// and the first window (no reset before the first measurement) has none, so its growth is
    /// never scored and holding it back only delays the model: on 8 sparse views growing
    /// 0–100 to 3× and 100–200 to 9× the initial count tested 0.3 dB below the fixed preset at
    /// step 1 000, and the 9× allowed from step 0 (the fixed preset's path) matched it
    /// (docs/sizing.md). 1: one growth step, then alternate.
    pub initial_grow_windows: usize,
    /// Growth stops when a window gains less than this many dB of proxy PSNR per 1 000
    /// Gaussians it added …
    pub min_gain_db_per_1k: f64,
    /// … this many scored windows in a row.
    pub growth_patience: usize,
    /// A window that grows the model by less than this fraction of its size is not scored for
    /// growth (its gain cannot be told from optimisation alone).
    pub min_growth_fraction: f64,
    /// How the growth that did not pay is removed when the budget freezes.
    pub unpaid_growth: UnpaidGrowth,
    /// Paired shrink trials after densification (0: none). Growth is scored at the end of
    /// densification, where a larger model is ahead by fitting faster: on fox the growth
    /// 300–400 (44 000 → 99 700) scored +0.020 dB per 1 000 at step 500, and a fixed 30 000
    /// caught up by step 1 250 and tested level at step 2 000 (docs/sizing.md). So a model
    /// that still holds growth that paid is checked again once densification is over: from
    /// one state, the model shrunk by a growth step (`count / (1 + growth_step)`, lowest blend
    /// weight first) and the model as it is each train `shrink_steps` steps on the same views,
    /// and the shrunk one goes on when the Gaussians it lacks lift the validation views (no
    /// step trains on them; the check views on captures without them) by less than
    /// `min_gain_db_per_1k` per 1 000; then the next trial starts from it. The branch that
    /// loses costs its steps ([`ShrinkTrial::steps`]; `src/train/shrink_trial.rs`).
    pub shrink_trials: usize,
    /// Steps each branch of a shrink trial trains before the two are compared (a multiple of
    /// `window`).
    pub shrink_steps: usize,
    /// Prune at the end of an `"auto"` budget fit (see `prune_min_psnr`).
    pub final_prune: bool,
    /// The pruned model's render of every training view stays at least this PSNR (dB) from
    /// the unpruned render.
    pub prune_min_psnr: f64,
    /// At most this fraction of the Gaussians is pruned at the end.
    pub prune_max_fraction: f64,
    /// The final prune, and an SH band dropped because the renders without it stay
    /// `sh_drop_psnr` from those with it, may lower the mean PSNR of the training views against
    /// their photos by at most this (dB). A bound on the render change alone is loose when the
    /// fit is good: at 41 dB a prune within 45 dB of the unpruned renders cost 0.95 dB of test
    /// PSNR on the procedural scene (docs/sizing.md).
    pub max_loss_db: f64,
    /// Raise SH bands only when they pay, drop the ones that do not after the fit.
    pub auto_sh: bool,
    /// A band pays when the SH check views' PSNR against their images, over their static
    /// pixels ([`super::held_out`]), rises by at least this (dB). Also the least a band is
    /// deemed to have bought when its drop is priced (`max_drop_share`).
    pub sh_min_gain_db: f64,
    /// Leave the SH check views (at most a quarter of the training views) out of the training
    /// of the bands 1.. until the degree is decided, so a band checked on them pays only with
    /// view dependence that carries over to views it did not fit (on training views it also
    /// "pays" by fitting per-view residuals).
    pub sh_holdout: bool,
    /// Under `auto_sh`, on captures of at least `validation_min_views` training views, this
    /// many views (spread evenly) are left out of all training and read for the SH decisions —
    /// the checks at the ramp and the after-fit drop — in place of the `sh_holdout` views. Those
    /// train at the confirmed degree, so their reading of the top band is biased against it:
    /// on the procedural scene band 3 read −0.63 dB on them and was dropped at a cost of
    /// 0.86 dB of test PSNR (docs/sizing.md). Views that train with nothing read every band
    /// alike. 0: never.
    pub validation_views: usize,
    /// Fewest training views for `validation_views` to apply: sparser captures cannot spare a
    /// view and size their bands by `sparse_sh`.
    pub validation_min_views: usize,
    /// How captures of fewer than `validation_min_views` views size their SH bands.
    pub sparse_sh: SparseSh,
    /// Under `sparse_sh = "ramp"`, the degree the bands ramp up to (at most `model.sh_degree`).
    /// 1: on 8 procedural views SH 1 tests +0.3 dB over SH 0 at step 750 (fixed budget) and a
    /// fixed SH 3 fit 0.6 dB below SH 1 (docs/sizing.md).
    pub sparse_sh_degree: u32,
    /// After the fit a band is dropped when the renders without it stay at least this PSNR
    /// (dB) from the renders with it, on every training view.
    pub sh_drop_psnr: f64,
    /// A pixel of a held-out view counts as static when the smallest of its residuals over the
    /// compared renders is at most `median + static_outlier_factor · 1.4826 · MAD` of the
    /// view's residuals over the method's fitted pixels (clamped to [0.1, 0.25]) and no
    /// neighbour's is above it
    /// (`src/train/held_out.rs`): a distractor in a view no step trained on is never fitted and
    /// stands far above that noise. 3: three standard deviations of the static noise.
    pub static_outlier_factor: f64,
    /// A removal — the final prune, an SH band drop, a shrink trial's shrink — is judged on
    /// the held-out static pixels only when they are at least this share of every held-out
    /// view's pixels; with fewer the evidence cannot tell a harmless removal from a costly one
    /// and the removal is not taken (a band goes then only when it changes no training render,
    /// `sh_drop_psnr`; a trial keeps the whole model).
    pub min_static_share: f64,
    /// A removal may give back on the held-out static pixels at most this share of what the
    /// removed part bought when it was added — an SH band its gain at its ramp check (the top
    /// band, never checked there, its gain on the training views), the Gaussians the growth
    /// threshold `min_gain_db_per_1k` per 1 000 — each at least the threshold that admitted
    /// it (`sh_min_gain_db`, `min_gain_db_per_1k`), and never more than `max_loss_db`.
    pub max_drop_share: f64,
    /// The decisions on the Gaussian count (the proxy's growth scores and stop, the shrink
    /// trials, the final prune) read each held-out view after a per-view, per-channel affine
    /// colour fit of the render to the photo over its static pixels (`src/train/held_out.rs`):
    /// a view no step trained on keeps its own exposure and white balance, which no count of
    /// Gaussians fits, and on the benchmark's exposure-jittered row that error hid what 20 000
    /// Gaussians bought (whole 26.05 dB, shrunk 26.07: two trials cut the model to 3 461 and
    /// the test views lost 0.22 dB against the fixed preset; docs/sizing.md). The SH decisions
    /// read without it: a band can fit exposure, and the fit would hide what that costs.
    pub held_out_colour_fit: bool,
    /// Hard cap on the steps under `schedule.iterations = "auto"`.
    pub iteration_cap: usize,
    /// No automatic stop before this iteration (nor before densification and the staged loop
    /// end).
    pub min_iterations: usize,
    /// The fit stops when a window gains less than this (dB of proxy PSNR) …
    pub stop_min_gain_db: f64,
    /// … this many scored windows in a row.
    pub stop_patience: usize,
    /// Cool-down after the stop decision, as a fraction of the steps done.
    pub cooldown_fraction: f64,
}

impl Default for SizingConfig {
    fn default() -> Self {
        Self {
            window: 100,
            check_views: 8,
            reset_recovery: 50,
            gaussian_cap: 300_000,
            growth_step: 0.5,
            initial_grow_windows: 2,
            min_gain_db_per_1k: 0.01,
            growth_patience: 2,
            min_growth_fraction: 0.05,
            unpaid_growth: UnpaidGrowth::Rewind,
            shrink_trials: 0,
            shrink_steps: 200,
            final_prune: true,
            prune_min_psnr: 45.0,
            prune_max_fraction: 0.5,
            max_loss_db: 0.02,
            auto_sh: false,
            sh_min_gain_db: 0.02,
            sh_holdout: true,
            validation_views: 2,
            validation_min_views: 16,
            sparse_sh: SparseSh::Ramp,
            sparse_sh_degree: 1,
            sh_drop_psnr: 45.0,
            static_outlier_factor: 3.0,
            held_out_colour_fit: true,
            min_static_share: 0.25,
            max_drop_share: 0.5,
            iteration_cap: 10_000,
            min_iterations: 0,
            stop_min_gain_db: 0.05,
            stop_patience: 2,
            cooldown_fraction: 0.1,
        }
    }
}

impl SizingConfig {
    /// Range checks; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("sizing.window", self.window),
            ("sizing.check_views", self.check_views),
            ("sizing.gaussian_cap", self.gaussian_cap),
            ("sizing.growth_patience", self.growth_patience),
            ("sizing.initial_grow_windows", self.initial_grow_windows),
            ("sizing.iteration_cap", self.iteration_cap),
            ("sizing.stop_patience", self.stop_patience),
        ];
        for (key, value) in positive {
            if value == 0 {
                return Err(format!("`{key}` = 0: must be ≥ 1"));
            }
        }
        let floats = [
            ("sizing.growth_step", self.growth_step, 1e-3, 100.0),
            (
                "sizing.min_gain_db_per_1k",
                self.min_gain_db_per_1k,
                0.0,
                1e3,
            ),
            (
                "sizing.min_growth_fraction",
                self.min_growth_fraction,
                0.0,
                1.0,
            ),
            ("sizing.prune_min_psnr", self.prune_min_psnr, 10.0, 200.0),
            (
                "sizing.prune_max_fraction",
                self.prune_max_fraction,
                0.0,
                1.0,
            ),
            ("sizing.sh_min_gain_db", self.sh_min_gain_db, 0.0, 100.0),
            ("sizing.max_loss_db", self.max_loss_db, 0.0, 10.0),
            ("sizing.sh_drop_psnr", self.sh_drop_psnr, 10.0, 200.0),
            (
                "sizing.static_outlier_factor",
                self.static_outlier_factor,
                0.5,
                100.0,
            ),
            ("sizing.min_static_share", self.min_static_share, 0.0, 1.0),
            ("sizing.max_drop_share", self.max_drop_share, 0.0, 1.0),
            ("sizing.stop_min_gain_db", self.stop_min_gain_db, 0.0, 100.0),
            ("sizing.cooldown_fraction", self.cooldown_fraction, 0.0, 1.0),
        ];
        for (key, value, low, high) in floats {
            if !(value.is_finite() && (low..=high).contains(&value)) {
                return Err(format!("`{key}` = {value}: must be in [{low}, {high}]"));
            }
        }
        if self.shrink_trials > 0
            && (self.shrink_steps == 0 || !self.shrink_steps.is_multiple_of(self.window))
        {
            return Err(format!(
                "`sizing.shrink_steps` = {}: must be a positive multiple of `sizing.window` ({}) \
                 when `sizing.shrink_trials` > 0",
                self.shrink_steps, self.window
            ));
        }
        if self.sparse_sh_degree > crate::gaussians::MAX_SH_DEGREE {
            return Err(format!(
                "`sizing.sparse_sh_degree` = {}: must be ≤ {}",
                self.sparse_sh_degree,
                crate::gaussians::MAX_SH_DEGREE
            ));
        }
        if self.validation_views > 0 && self.validation_min_views < 2 * self.validation_views {
            return Err(format!(
                "`sizing.validation_min_views` = {}: must be ≥ 2 × `sizing.validation_views` ({}), \
                 so that at least half the views train",
                self.validation_min_views, self.validation_views
            ));
        }
        Ok(())
    }
}

/// One proxy measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// Iteration it was taken at (after the update, before density control).
    pub iteration: usize,
    /// Mean PSNR of the proxy's views against their images, dB: the validation views' held-out
    /// static pixels where there are validation views, else the training check views' fitted
    /// pixels (`Trainer::check_view_scores`).
    pub psnr: f64,
    /// Gaussians at the measurement.
    pub gaussians: usize,
    /// Within `reset_recovery` steps after an opacity reset (not scored).
    pub recovering: bool,
    /// Whether densification was running.
    pub densifying: bool,
    /// Whether density control could add Gaussians in the window that ends here (the masked
    /// methods grow from `robust_densify.start` only, though their statistics accumulate from
    /// step 1). Only such windows count as initial grow windows. Older checkpoints lack it:
    /// `true`, as they counted every window.
    #[serde(default = "could_grow_default")]
    pub could_grow: bool,
    /// Opacity resets in the window that ends here, as offsets from its start (a reset at the
    /// start's iteration counts: the measurement there was taken before it). Two windows are
    /// compared only when they and the windows before them reset alike: a reset changes the
    /// level a window ends at and what the next window recovers.
    #[serde(default)]
    pub window_resets: Vec<usize>,
    /// The gain of the window that ends here scored on one set of pixels, dB: the check views'
    /// PSNR now minus that of the renders kept from the previous measurement (at iteration
    /// `gain_from`), both over the pixels the fit learns from now. A masked fit's masks change
    /// between two measurements, and the difference of two `psnr` levels then counts the
    /// masks' change as the model's (docs/sizing.md). `None`: no previous renders (the first
    /// measurement, or the first after a resume); the levels' difference is used.
    #[serde(default)]
    pub gain_db: Option<f64>,
    /// Iteration of the measurement `gain_db` is relative to.
    #[serde(default)]
    pub gain_from: Option<usize>,
    /// Read on validation views: the smallest view's share of held-out static pixels, in
    /// [0,1]. Below `sizing.min_static_share` the measurement is no evidence
    /// ([`Self::evidence`]). `None`: read on training views (no validation views, or an older
    /// checkpoint).
    #[serde(default)]
    pub static_share: Option<f64>,
}

impl Measurement {
    /// Whether this measurement's gain over `earlier` can be read: on training views (both
    /// read there) any pair, as before; on validation views only the gain scored against
    /// `earlier`'s own renders ([`Self::gain_db`]), since each level is read on the pixel set
    /// of its own comparison. A switch between the two kinds (a resume across the change)
    /// compares nothing.
    pub fn comparable_to(&self, earlier: &Measurement) -> bool {
        match (earlier.static_share, self.static_share) {
            (None, None) => true,
            (Some(_), Some(_)) => {
                self.gain_db.is_some() && self.gain_from == Some(earlier.iteration)
            }
            _ => false,
        }
    }

    /// Whether the measurement may take part in a decision: read on training views, or on
    /// enough held-out static pixels (`sizing.min_static_share` of every view). Growth a
    /// measurement without evidence would score stays unscored, and a stop waits: what cannot
    /// be judged is kept (docs/sizing.md).
    pub fn evidence(&self, config: &SizingConfig) -> bool {
        self.static_share
            .is_none_or(|share| share >= config.min_static_share)
    }

    /// The gain from measurement `earlier` to this one, dB: [`Self::gain_db`] when it was
    /// scored against `earlier`, else the difference of the two levels.
    pub fn gain_since(&self, earlier: &Measurement) -> f64 {
        match (self.gain_db, self.gain_from) {
            (Some(gain), Some(from)) if from == earlier.iteration => gain,
            _ => self.psnr - earlier.psnr,
        }
    }
}

/// The decision that froze the Gaussian budget.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GrowthStop {
    /// Iteration of the decision.
    pub iteration: usize,
    /// The budget from then on.
    pub gaussians: usize,
    /// The last window's marginal gain, dB per 1 000 Gaussians.
    pub gain_db_per_1k: f64,
    /// Gaussians when the decision was taken: the growth of the windows that did not pay
    /// (`gaussians_at_decision − gaussians`) is removed, lowest blend weight first, at once.
    #[serde(default)]
    pub gaussians_at_decision: usize,
    /// Iteration of the measurement that started the first unpaid grow window: the model kept
    /// there holds `gaussians` Gaussians ([`UnpaidGrowth::Rollback`] restores it).
    #[serde(default)]
    pub from_iteration: Option<usize>,
    /// How the unpaid growth was removed, in words (set by the trainer when it acts).
    #[serde(default)]
    pub removal: Option<String>,
    /// Steps undone by [`UnpaidGrowth::Rewind`] (the decision's iteration minus
    /// `from_iteration`), spent again after it; 0 for the other removals.
    #[serde(default)]
    pub rewound_steps: usize,
    /// The proxy measurements of the undone steps (after `from_iteration`, up to the
    /// decision), kept for the record: the measurements list goes on from `from_iteration`.
    #[serde(default)]
    pub undone_measurements: Vec<Measurement>,
}

/// Where a shrink trial stands ([`SizingConfig::shrink_trials`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrialOutcome {
    /// The branches are training.
    Running,
    /// The shrunk model went on: the Gaussians it lacks lifted the check views by less than
    /// the threshold.
    Shrunk,
    /// The whole model went on: the Gaussians the shrunk one lacks paid.
    Kept,
    /// The run resumed during the trial (the other branch lived in memory only): the model the
    /// checkpoint held went on, and no further trial runs.
    Abandoned,
}

/// One paired shrink trial: from one state at `iteration`, the model shrunk to `shrunk_to`
/// and the whole model each trained `steps` steps on the same views, then compared on the
/// check views over the same pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShrinkTrial {
    /// Iteration both branches start from (a proxy measurement).
    pub iteration: usize,
    /// Steps each branch trains; the losing branch's are spent twice.
    pub steps: usize,
    /// Gaussians of the whole model.
    pub gaussians: usize,
    /// Gaussians of the shrunk model (lowest blend weight removed first).
    pub shrunk_to: usize,
    /// PSNR of the whole model's branch at the comparison on the views the trial is scored on
    /// (`validation`), dB.
    pub full_psnr: Option<f64>,
    /// The same for the shrunk model's branch (same views, same pixels), dB.
    pub shrunk_psnr: Option<f64>,
    /// `(full_psnr − shrunk_psnr) / (removed / 1000)`: what the removed Gaussians paid, dB per
    /// 1 000.
    pub gain_db_per_1k: Option<f64>,
    /// Scored on the validation views (no step trains on them); else on the check views.
    #[serde(default)]
    pub validation: bool,
    /// Where the trial stands.
    pub outcome: TrialOutcome,
    /// The proxy measurements of the losing branch, kept for the record.
    #[serde(default)]
    pub undone_measurements: Vec<Measurement>,
    /// The measurement at which a run resumed during the trial found it without branches and
    /// marked it abandoned (`None` otherwise).
    #[serde(default)]
    pub abandoned_at: Option<usize>,
}

/// The decision that ended an `"auto"` schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StopDecision {
    /// Iteration of the decision.
    pub iteration: usize,
    /// Last iteration of the run (the decision plus the cool-down, or the cap).
    pub end: usize,
    /// Why, in words, for the log and the report.
    pub reason: String,
}

/// One SH-band check at a ramp boundary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BandCheck {
    /// Iteration of the check.
    pub iteration: usize,
    /// The band checked (its degree).
    pub band: u32,
    /// PSNR of the check views with the band minus without it, dB.
    pub gain_db: f64,
    /// Whether the next band was raised.
    pub raised: bool,
}

/// Running state of the sizing decisions (checkpointed as JSON: floats round-trip exactly).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SizingState {
    /// Proxy measurements, in order.
    pub measurements: Vec<Measurement>,
    /// The automatic Gaussian budget now (`None` for a fixed budget).
    pub budget: Option<usize>,
    /// Whether the window now running holds the budget (automatic budget: windows alternate
    /// grow, hold, grow, …).
    pub holding: bool,
    /// Measurements at the start and end of the last grow window (`None` before the first
    /// grow window has both).
    pub grow_window: (Option<Measurement>, Option<Measurement>),
    /// Marginal growth gains (dB per 1 000 Gaussians) of the scored windows: `(iteration,
    /// gain)`.
    pub growth_gains: Vec<(usize, f64)>,
    /// Gaussians at the start of each scored grow window (parallel to `growth_gains`): where
    /// the budget goes back to when that window's growth did not pay.
    #[serde(default)]
    pub growth_from: Vec<usize>,
    /// Iteration of the measurement that started each scored grow window (parallel to
    /// `growth_gains`).
    #[serde(default)]
    pub growth_from_iteration: Vec<usize>,
    /// Measurements at the start and end of the hold window before the current grow window
    /// (with the one after it, the baseline that removes optimisation's linear trend).
    #[serde(default)]
    pub hold_before: Option<(Measurement, Measurement)>,
    /// Set when the budget went back below the count: the trainer removes the excess at the
    /// next measurement and clears it.
    #[serde(default)]
    pub trim_pending: bool,
    /// Set when the budget froze.
    pub growth_stop: Option<GrowthStop>,
    /// Set when the schedule's end was decided.
    pub stop: Option<StopDecision>,
    /// Highest SH degree the ramp may reach now (under `auto_sh`).
    pub sh_limit: Option<u32>,
    /// SH-band checks so far.
    pub band_checks: Vec<BandCheck>,
    /// Shrink trials so far ([`SizingConfig::shrink_trials`]).
    #[serde(default)]
    pub shrink_trials: Vec<ShrinkTrial>,
    /// Measurements at which a grow window was due but held, because the reset schedule left
    /// no hold window to score it against ([`Self::record_scheduled`]).
    #[serde(default)]
    pub unscorable_holds: Vec<usize>,
    /// Gaussians the fit started with under an automatic budget (`None`: a fixed budget, or
    /// an older checkpoint): the count unscored growth is measured from when growth ran from
    /// the first window on ([`Self::shrink_trial_due`]).
    #[serde(default)]
    pub initial_gaussians: Option<usize>,
}

/// The scheduled opacity resets of the two windows after a measurement at iteration `it`
/// (`[it, it + window)` and the next), as [`Measurement::window_resets`] offsets, and whether
/// the measurements ending them would be within `reset_recovery` of a reset: what a grow
/// window starting at `it` could be scored against.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UpcomingWindows {
    /// Reset offsets of the next window and of the one after it.
    pub resets: [Vec<usize>; 2],
    /// Whether the measurement ending each of them would be recovering from a reset.
    pub recovering: [bool; 2],
}

/// Fixed facts of the run the sizing decides within.
#[derive(Clone, Copy, Debug)]
pub struct RunFacts {
    /// Whether the Gaussian budget is automatic.
    pub auto_gaussians: bool,
    /// Whether the step count is automatic.
    pub auto_iterations: bool,
    /// No automatic stop before this iteration (densification and the stages are over).
    pub earliest_stop: usize,
    /// The hard cap on steps.
    pub iteration_cap: usize,
    /// The hard cap on Gaussians.
    pub gaussian_cap: usize,
}

impl SizingState {
    /// A fresh state. Under `auto_sh` the ramp may reach band 1 (whether a band pays is
    /// measured once it exists), capped by `max_degree`; with an automatic budget
    /// (`initial_budget = Some((n, cap))`: the initial count and the cap) the budget starts
    /// `initial_grow_windows` growth steps above the initial count.
    /// On a sparse capture under `sparse_sh = "ramp"` (`num_views`, [`sparse_sh_ceiling`]) the
    /// ramp may reach the sparse degree at once and is never checked.
    pub fn new(
        config: &SizingConfig,
        max_degree: u32,
        num_views: usize,
        initial_budget: Option<(usize, usize)>,
    ) -> Self {
        let sparse = sparse_sh_ceiling(config, num_views, max_degree);
        Self {
            sh_limit: config.auto_sh.then(|| sparse.unwrap_or(max_degree.min(1))),
            budget: initial_budget.map(|(n, cap)| {
                (0..config.initial_grow_windows).fold(n, |b, _| grown(b, config.growth_step, cap))
            }),
            initial_gaussians: initial_budget.map(|(n, _)| n),
            ..Self::default()
        }
    }

    /// Whether a proxy measurement is due at `iteration` (automatic budget or steps only).
    pub fn measurement_due(config: &SizingConfig, run: &RunFacts, iteration: usize) -> bool {
        (run.auto_gaussians || run.auto_iterations) && iteration.is_multiple_of(config.window)
    }

    /// Records a measurement and takes the decisions it allows, with no knowledge of the reset
    /// schedule ahead: every grow window grows ([`Self::record_scheduled`]).
    pub fn record(&mut self, config: &SizingConfig, run: &RunFacts, m: Measurement) {
        self.record_scheduled(config, run, m, None);
    }

    /// Records a measurement and takes the decisions it allows. `upcoming`: the scheduled
    /// resets of the two windows after `m`; a grow window that would start at `m` but could
    /// not be scored — neither hold window beside it resets as it and the window before it do
    /// ([`Self::score_growth`]) — holds instead while densification runs, and growth waits for
    /// a window it can be scored in (recorded in [`Self::unscorable_holds`]). Measured: with the masked methods'
    /// resets at 500 and 600 only, the growth 600–700 on the procedural scene (31 158 → 72 486)
    /// could not be scored, stayed, and a shrink trial then cut the model to 24 162, which
    /// tested 0.6–0.8 dB below the fixed 30 000 (docs/sizing.md).
    pub fn record_scheduled(
        &mut self,
        config: &SizingConfig,
        run: &RunFacts,
        m: Measurement,
        upcoming: Option<&UpcomingWindows>,
    ) {
        self.measurements.push(m.clone());
        if run.auto_gaussians && self.growth_stop.is_none() {
            if self.holding {
                // A hold window ended: score the grow window before it against the hold
                // windows on both sides of it.
                let (start, end) = self.grow_window.clone();
                if let (Some(a), Some(b)) = (start, end.clone()) {
                    let before = self.hold_before.clone();
                    self.score_growth(config, before.as_ref(), (&a, &b), &m);
                }
                self.hold_before = end.map(|b| (b, m.clone()));
                if self.growth_stop.is_none() {
                    // After densification nothing grows: no window waits for it.
                    if m.densifying && upcoming.is_some_and(|u| !self.growth_scorable(&m, u)) {
                        // Hold one more window: it is the baseline before the next grow window.
                        self.unscorable_holds.push(m.iteration);
                        self.grow_window = (None, Some(m.clone()));
                        self.budget = Some(m.gaussians.min(run.gaussian_cap));
                    } else {
                        self.grow_window = (Some(m.clone()), None);
                        self.budget =
                            Some(grown(m.gaussians, config.growth_step, run.gaussian_cap));
                        self.holding = false;
                    }
                }
            } else if self.measurements.iter().filter(|x| x.could_grow).count()
                < config.initial_grow_windows
            {
                // One of the first windows of densification ended: they grow as one, to the
                // budget set at the start (this one could not be scored against a hold window
                // that resets alike), so the next one keeps it. Windows before densification
                // starts (the masked methods' delayed growth) do not count: they cannot grow.
                self.grow_window = (Some(m.clone()), None);
            } else {
                // A grow window ended: hold the count for the next one.
                self.grow_window.1 = Some(m.clone());
                self.budget = Some(m.gaussians.min(run.gaussian_cap));
                self.holding = true;
            }
        }
        if run.auto_iterations && self.stop.is_none() && m.iteration >= run.earliest_stop {
            self.decide_stop(config, run);
        }
    }

    /// Whether a grow window starting at measurement `a` (a hold window just ended there) could
    /// be scored by [`Self::score_growth`], from the scheduled resets of the grow window and
    /// the hold window after it (`upcoming`): `a` clean, and the hold window before it
    /// ([`Self::hold_before`]) or the one after it clean and resetting alike.
    fn growth_scorable(&self, a: &Measurement, upcoming: &UpcomingWindows) -> bool {
        let [grow, hold] = &upcoming.resets;
        let [grow_end_recovering, hold_end_recovering] = upcoming.recovering;
        if a.recovering || grow_end_recovering {
            return false;
        }
        let after = !hold_end_recovering && grow == &a.window_resets && hold == grow;
        let before = self.hold_before.as_ref().is_some_and(|(p, q)| {
            q.iteration == a.iteration
                && !p.recovering
                && p.window_resets == a.window_resets
                && &a.window_resets == grow
        });
        after || before
    }

    /// Scores the grow window `a → b` against the optimisation-only baseline: the mean per-step
    /// gain of the hold windows on both sides of it, `before` (`p → a`) and `b → c`, each used
    /// only when it is clean and resets alike (see [`Measurement::window_resets`]); the mean of
    /// the two removes a linear trend in what optimisation gains per step, where the hold after
    /// alone credits the trend's fall to growth. No comparable hold window: no score. The grow
    /// window's measurements must be clean and the growth large enough to measure;
    /// densification must have been running at `a` (the last grow window of densification is
    /// scored too).
    /// When `growth_patience` scores in a row are below the threshold, the budget freezes at
    /// the count before the first of them and the growth they scored is trimmed.
    fn score_growth(
        &mut self,
        config: &SizingConfig,
        before: Option<&(Measurement, Measurement)>,
        (a, b): (&Measurement, &Measurement),
        c: &Measurement,
    ) {
        // `b` and `c` carry the gains of the grow window and the hold after it; `a`'s own
        // gain enters only through the hold before it (`q`, below).
        let judged = |m: &Measurement| !m.recovering && m.evidence(config);
        if a.recovering || !judged(b) || !judged(c) || !a.densifying {
            return;
        }
        if !b.comparable_to(a) {
            return;
        }
        let added = b.gaussians as f64 - a.gaussians as f64;
        if added <= 0.0 || added < config.min_growth_fraction * a.gaussians as f64 {
            return;
        }
        let rate = |x: &Measurement, y: &Measurement| {
            y.gain_since(x) / (y.iteration - x.iteration).max(1) as f64
        };
        // A hold window is a baseline only if it and the window before it reset as the grow
        // window and the window before it did (the hold after a grow window that started with a
        // reset, past the last reset, gains the recovery: measured +4 dB where the grow window
        // gained +0.7).
        let alike = |x: &Measurement, y: &Measurement| {
            x.window_resets == a.window_resets && y.window_resets == b.window_resets
        };
        let mut holds = Vec::new();
        if let Some((p, q)) = before
            && judged(p)
            && judged(q)
            && q.iteration == a.iteration
            && q.comparable_to(p)
            && alike(p, q)
        {
            holds.push(rate(p, q));
        }
        if alike(b, c) && c.comparable_to(b) {
            holds.push(rate(b, c));
        }
        if holds.is_empty() {
            return;
        }
        let grow = rate(a, b);
        let hold = holds.iter().sum::<f64>() / holds.len() as f64;
        // Per-step rates times the grow window's length: optimisation's share removed.
        let span = (b.iteration - a.iteration) as f64;
        let gain = (grow - hold) * span / (added / 1000.0);
        self.growth_gains.push((c.iteration, gain));
        self.growth_from.push(a.gaussians);
        self.growth_from_iteration.push(a.iteration);
        let first = self
            .growth_gains
            .len()
            .saturating_sub(config.growth_patience);
        let recent = &self.growth_gains[first..];
        if recent.len() == config.growth_patience
            && recent.iter().all(|(_, g)| *g < config.min_gain_db_per_1k)
        {
            let keep = self.growth_from[first].min(c.gaussians);
            self.growth_stop = Some(GrowthStop {
                iteration: c.iteration,
                gaussians: keep,
                gain_db_per_1k: gain,
                gaussians_at_decision: c.gaussians,
                from_iteration: self.growth_from_iteration.get(first).copied(),
                removal: None,
                rewound_steps: 0,
                undone_measurements: Vec::new(),
            });
            self.budget = Some(keep);
            self.trim_pending = keep < c.gaussians;
        }
    }

    fn decide_stop(&mut self, config: &SizingConfig, run: &RunFacts) {
        // Consecutive pairs of the measurements not recovering from a reset and read on enough
        // static pixels, both at or after the earliest stop.
        let clean: Vec<&Measurement> = self
            .measurements
            .iter()
            .filter(|m| !m.recovering && m.evidence(config) && m.iteration >= run.earliest_stop)
            .collect();
        let pairs: Vec<(&Measurement, &Measurement)> = clean
            .windows(2)
            .map(|w| (w[0], w[1]))
            .filter(|(a, b)| b.comparable_to(a))
            .collect();
        if pairs.len() < config.stop_patience {
            return;
        }
        let recent = &pairs[pairs.len() - config.stop_patience..];
        let gains: Vec<f64> = recent.iter().map(|(a, b)| b.gain_since(a)).collect();
        if gains.iter().all(|g| *g < config.stop_min_gain_db) {
            let at = recent[recent.len() - 1].1.iteration;
            let cooldown =
                ((at as f64 * config.cooldown_fraction).round() as usize).max(config.window);
            let end = (at + cooldown).min(run.iteration_cap);
            self.stop = Some(StopDecision {
                iteration: at,
                end,
                reason: format!(
                    "the proxy views' PSNR changed {} dB over the last {} windows of {} steps \
                     (threshold {} dB each); cool-down to {end}",
                    gains
                        .iter()
                        .map(|g| format!("{g:+.3}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                    config.stop_patience,
                    config.window,
                    config.stop_min_gain_db
                ),
            });
        }
    }

    /// The highest SH band whose check at a ramp boundary found it pays (0 before any):
    /// under `sizing.sh_holdout` the SH check views train at this degree, so the band under
    /// test, and the top band (checked only after the fit), never fit them.
    pub fn confirmed_sh_degree(&self) -> u32 {
        self.band_checks
            .iter()
            .filter(|c| c.raised)
            .map(|c| c.band)
            .max()
            .unwrap_or(0)
    }

    /// The state after the decision that froze the budget, rewound to `earlier`, the state
    /// kept at the start of the first unpaid grow window ([`UnpaidGrowth::Rewind`]): the
    /// decision and its scores stay (so growth stays frozen), with the steps undone and their
    /// measurements recorded in [`GrowthStop`]; everything decided after `earlier` (later
    /// measurements, SH checks and limit, a stop) is `earlier`'s again.
    pub fn rewound_to(&self, earlier: &SizingState) -> SizingState {
        let from = earlier.measurements.last().map_or(0, |m| m.iteration);
        let growth_stop = self.growth_stop.clone().map(|stop| GrowthStop {
            rewound_steps: stop.iteration.saturating_sub(from),
            undone_measurements: self
                .measurements
                .iter()
                .filter(|m| m.iteration > from)
                .cloned()
                .collect(),
            ..stop
        });
        SizingState {
            growth_gains: self.growth_gains.clone(),
            growth_from: self.growth_from.clone(),
            growth_from_iteration: self.growth_from_iteration.clone(),
            budget: self.budget,
            growth_stop,
            trim_pending: false,
            ..earlier.clone()
        }
    }

    /// Steps undone by a rewind ([`UnpaidGrowth::Rewind`]) and by the losing branches of
    /// decided shrink trials, spent again: the steps run are the iterations plus these.
    pub fn rewound_steps(&self) -> usize {
        self.growth_stop.as_ref().map_or(0, |s| s.rewound_steps)
            + self
                .shrink_trials
                .iter()
                .filter(|t| matches!(t.outcome, TrialOutcome::Shrunk | TrialOutcome::Kept))
                .map(|t| t.steps)
                .sum::<usize>()
    }

    /// The count a shrink trial starting at measurement `m` shrinks the model to, when one is
    /// due there ([`SizingConfig::shrink_trials`]): an automatic budget, densification over, no
    /// reset recovery, no stop decided, room for both branches before `end`, trials left, and
    /// either the previous trial shrank the model or, for the first, the model still holds the
    /// growth of a window that paid, or growth that no window scored (no score, no freeze, the
    /// initial windows over, and more than `min_growth_fraction` above the count before them:
    /// the initial windows' growth and any after it). A model whose scored growth was all
    /// undone holds the unscored initial budget only, and no trial starts: the freeze's score
    /// judged the growth there.
    pub fn shrink_trial_due(
        &self,
        config: &SizingConfig,
        run: &RunFacts,
        m: &Measurement,
        end: usize,
    ) -> Option<usize> {
        let eligible = run.auto_gaussians
            && config.shrink_trials > 0
            && self.shrink_trials.len() < config.shrink_trials
            && !m.densifying
            && !m.recovering
            && self.stop.is_none()
            && m.iteration + config.shrink_steps < end;
        // Growth undone by a freeze started at the first unpaid window; windows that paid
        // before it are still in the model.
        let undone_from = self
            .growth_stop
            .as_ref()
            .map(|s| s.from_iteration.unwrap_or(s.iteration));
        let kept_paid_growth = self
            .growth_gains
            .iter()
            .zip(&self.growth_from_iteration)
            .any(|(&(_, gain), &from)| {
                gain >= config.min_gain_db_per_1k && undone_from.is_none_or(|u| from < u)
            });
        // Growth that no score judged: the budget never froze and no window was scored, so
        // everything grown since the count before the initial windows is unjudged. Past the
        // initial windows (procedural medium, mask method: the growth 600–700 met resets on
        // both sides, no hold window compared alike, and 75 954 Gaussians stayed unchecked),
        // and the initial windows' own growth (every benchmark row with the mask method:
        // procedural 3 462 → 31 158, fox 18 008–20 265 → the cap of 100 000 in the windows
        // 300–500, kept to the end of the fit unscored; docs/sizing.md).
        let kept_unscored_growth = self.growth_stop.is_none()
            && self.growth_gains.is_empty()
            && self.initial_windows_gaussians(config).is_some()
            && m.gaussians as f64
                > self.count_before_growth() as f64 * (1.0 + config.min_growth_fraction);
        let previous_shrank = match self.shrink_trials.last() {
            Some(t) => t.outcome == TrialOutcome::Shrunk,
            None => kept_paid_growth || kept_unscored_growth,
        };
        let target = (m.gaussians as f64 / (1.0 + config.growth_step)).floor() as usize;
        (eligible && previous_shrank && target > 0 && target < m.gaussians).then_some(target)
    }

    /// Gaussians before the initial grow windows: those of the last measurement whose window
    /// could not grow before the first that could (the masked methods' delayed growth), else
    /// the count the fit started with ([`Self::initial_gaussians`]; 0 where unknown).
    fn count_before_growth(&self) -> usize {
        self.measurements
            .iter()
            .take_while(|m| !m.could_grow)
            .last()
            .map(|m| m.gaussians)
            .or(self.initial_gaussians)
            .unwrap_or(0)
    }

    /// Gaussians at the end of the initial grow windows (the measurement that completed
    /// `initial_grow_windows` windows in which density control could grow; with none, the
    /// first such window); `None` before it.
    fn initial_windows_gaussians(&self, config: &SizingConfig) -> Option<usize> {
        self.measurements
            .iter()
            .filter(|m| m.could_grow)
            .nth(config.initial_grow_windows.max(1) - 1)
            .map(|m| m.gaussians)
    }

    /// Decides the running shrink trial from the two branches' check-view PSNR over the same
    /// pixels (dB): the shrunk model goes on when the Gaussians it lacks paid less than
    /// `min_gain_db_per_1k` per 1 000 and `evidence` (the pixels were enough to read them on,
    /// `min_static_share`). Records the scores and the outcome; returns whether the shrunk
    /// model goes on. No running trial: `false`.
    pub fn decide_shrink_trial(
        &mut self,
        config: &SizingConfig,
        full_psnr: f64,
        shrunk_psnr: f64,
        evidence: bool,
    ) -> bool {
        let Some(t) = self
            .shrink_trials
            .last_mut()
            .filter(|t| t.outcome == TrialOutcome::Running)
        else {
            return false;
        };
        let removed = t.gaussians.saturating_sub(t.shrunk_to).max(1) as f64;
        let gain = psnr_difference(full_psnr, shrunk_psnr) / (removed / 1000.0);
        // Without enough static pixels to read them on, the removed Gaussians are kept.
        let shrink = evidence && gain < config.min_gain_db_per_1k;
        t.full_psnr = Some(full_psnr);
        t.shrunk_psnr = Some(shrunk_psnr);
        t.gain_db_per_1k = Some(gain);
        t.outcome = if shrink {
            TrialOutcome::Shrunk
        } else {
            TrialOutcome::Kept
        };
        shrink
    }

    /// Whether the measurement at `iteration` started a grow window that may be scored (the
    /// trainer keeps the model there for [`UnpaidGrowth::Rollback`] and
    /// [`UnpaidGrowth::Rewind`]).
    pub fn grow_window_starts_at(&self, iteration: usize) -> bool {
        self.growth_stop.is_none()
            && !self.holding
            && self
                .grow_window
                .0
                .as_ref()
                .is_some_and(|m| m.iteration == iteration)
    }

    /// Gaussian budget now: the automatic budget, else `cap`.
    pub fn gaussian_budget(&self, cap: usize) -> usize {
        self.budget.map_or(cap, |b| b.min(cap))
    }

    /// Last iteration of the run: the decided end, else the cap.
    pub fn end(&self, cap: usize) -> usize {
        self.stop.as_ref().map_or(cap, |s| s.end.min(cap))
    }
}

/// `n` grown by one step (`n · (1 + step)`, at least `n + 1000`), at most `cap`.
fn grown(n: usize, step: f64, cap: usize) -> usize {
    ((n as f64 * (1.0 + step)).ceil() as usize)
        .max(n + MIN_GROWTH)
        .min(cap)
}

/// `a − b` for two PSNRs (dB), 0 when they are equal: two exact renders (both +∞) differ by
/// nothing, where `∞ − ∞` would be NaN and fail every threshold.
pub fn psnr_difference(a: f64, b: f64) -> f64 {
    if a == b { 0.0 } else { a - b }
}

/// [`Measurement::could_grow`] of measurements recorded before it existed.
fn could_grow_default() -> bool {
    true
}

/// Smallest budget increase per window: a tiny initial cloud still grows.
const MIN_GROWTH: usize = 1000;

/// Under `auto_sh` and `sparse_sh = "ramp"`, on a capture of `num_views` training views too
/// sparse for validation views (fewer than `validation_min_views`): the degree the SH bands ramp
/// up to with no checks, `sparse_sh_degree` capped by `max_degree` (`model.sh_degree`). `None`
/// where the bands are checked.
pub fn sparse_sh_ceiling(config: &SizingConfig, num_views: usize, max_degree: u32) -> Option<u32> {
    (config.auto_sh
        && config.sparse_sh == SparseSh::Ramp
        && num_views < config.validation_min_views)
        .then(|| config.sparse_sh_degree.min(max_degree))
}

/// The views left out of all training, read by the proxy, the SH decisions and the after-fit
/// removals ([`SizingConfig::validation_views`]):
/// `validation_views` indices spread evenly over `num_views`, half a spacing from view 0 (so
/// they fall between the check views), or none when `auto_sh` is off or the capture has
/// fewer than `validation_min_views` views.
pub fn validation_views(config: &SizingConfig, num_views: usize) -> Vec<usize> {
    let k = config.validation_views;
    if !config.auto_sh || k == 0 || num_views < config.validation_min_views.max(2 * k) {
        return Vec::new();
    }
    (0..k).map(|i| (2 * i + 1) * num_views / (2 * k)).collect()
}

/// Indices of `count` training views spread evenly over `num_views` (all when fewer).
pub fn check_views(num_views: usize, count: usize) -> Vec<usize> {
    if num_views <= count {
        return (0..num_views).collect();
    }
    (0..count).map(|i| i * num_views / count).collect()
}

/// Which of `scores` (per-Gaussian importance, e.g. accumulated blend weight) to try to
/// remove, lowest first, at most `max_fraction` of them: the candidate order of the final prune.
pub fn prune_order(scores: &[f32], max_fraction: f64) -> Vec<u32> {
    let mut order: Vec<u32> = (0..scores.len() as u32).collect();
    order.sort_by(|&a, &b| {
        scores[a as usize]
            .total_cmp(&scores[b as usize])
            .then(a.cmp(&b))
    });
    order.truncate((scores.len() as f64 * max_fraction).floor() as usize);
    order
}

/// The largest `k ≤ candidates` for which `acceptable(k)` holds, given that it holds for 0 and
/// is monotone (true up to some k, false after): binary search, `O(log candidates)` calls.
pub fn largest_acceptable(candidates: usize, mut acceptable: impl FnMut(usize) -> bool) -> usize {
    if candidates == 0 || acceptable(candidates) {
        return candidates;
    }
    let (mut good, mut bad) = (0usize, candidates);
    while bad - good > 1 {
        let mid = good + (bad - good) / 2;
        if acceptable(mid) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    good
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_before_densification_starts_leave_the_initial_grow_windows_to_it() {
        // The masked methods densify from step 333: the measurements at 100–300 find nothing
        // grown and must not use up the two initial grow windows, so the budget allowed from
        // the start stays until two windows of densification have ended.
        let config = SizingConfig {
            growth_step: 2.0,
            ..SizingConfig::default()
        };
        let facts = run(true, false, 0);
        let mut state = SizingState::new(&config, 0, 32, Some((3462, 100_000)));
        assert_eq!(state.budget, Some(31_158));
        // Their statistics accumulate from step 1 (`densifying`); growth starts at 333.
        for (iteration, could_grow, gaussians) in [
            (100, false, 3462),
            (200, false, 3462),
            (300, false, 3462),
            (400, true, 20_000),
        ] {
            let m = Measurement {
                could_grow,
                ..measured(iteration, 20.0, gaussians)
            };
            state.record(&config, &facts, m);
            assert!(!state.holding, "still growing at {iteration}");
            assert_eq!(state.budget, Some(31_158), "at {iteration}");
        }
        state.record(&config, &facts, measured(500, 22.0, 31_000));
        assert!(state.holding, "two windows of densification ended: hold");
        assert_eq!(state.budget, Some(31_000));
    }

    #[test]
    fn growth_waits_for_a_window_a_hold_window_can_score() {
        // The masked schedule: resets at 500 and 600 only. At 600 a grow window 600–700 (a
        // reset at its start, after the window 500–600 with one) has no hold window beside it
        // that resets alike (400–500 none, 700–800 none): it holds instead.
        let config = SizingConfig {
            growth_step: 2.0,
            ..SizingConfig::default()
        };
        let facts = run(true, false, 0);
        let with_resets = |iteration: usize, resets: &[usize], gaussians: usize| Measurement {
            window_resets: resets.to_vec(),
            ..measured(iteration, 20.0, gaussians)
        };
        let upcoming = |a: &[usize], b: &[usize]| UpcomingWindows {
            resets: [a.to_vec(), b.to_vec()],
            recovering: [false, false],
        };
        let mut state = SizingState {
            holding: true,
            budget: Some(31_158),
            grow_window: (
                Some(with_resets(300, &[], 3462)),
                Some(with_resets(400, &[], 31_158)),
            ),
            ..SizingState::default()
        };
        // 500: the hold 400–500 ends; the grow window 500–600 resets at its start, the window
        // before it did not, and neither does 600–700 reset as it alike: hold.
        state.record_scheduled(
            &config,
            &facts,
            with_resets(500, &[], 31_158),
            Some(&upcoming(&[0], &[0])),
        );
        assert!(state.holding, "500–600 cannot be scored");
        assert_eq!(state.unscorable_holds, vec![500]);
        assert_eq!(state.budget, Some(31_158));
        // 600: 600–700 and 700–800 reset at their start and 500–600 did: the hold after the
        // grow window compares alike, so it grows.
        let mut alike = state.clone();
        alike.record_scheduled(
            &config,
            &facts,
            with_resets(600, &[0], 31_158),
            Some(&upcoming(&[0], &[0])),
        );
        assert!(!alike.holding, "the hold window after it resets alike");
        assert_eq!(alike.budget, Some(93_474));
        assert_eq!(
            alike
                .hold_before
                .as_ref()
                .map(|(p, q)| (p.iteration, q.iteration)),
            Some((500, 600)),
            "the window that held is the baseline before the grow window"
        );
        // The masked schedule: 700–800 has no reset: hold again.
        state.record_scheduled(
            &config,
            &facts,
            with_resets(600, &[0], 31_158),
            Some(&upcoming(&[0], &[])),
        );
        assert!(state.holding);
        assert_eq!(state.unscorable_holds, vec![500, 600]);
        // A recovering grow window end cannot be scored either.
        let mut recovering = alike.clone();
        recovering.holding = true;
        recovering.record_scheduled(
            &config,
            &facts,
            with_resets(800, &[], 90_000),
            Some(&UpcomingWindows {
                recovering: [true, false],
                ..upcoming(&[], &[])
            }),
        );
        assert!(recovering.holding);
        // After densification nothing can grow: no window is recorded as waiting.
        let mut done = state.clone();
        done.record_scheduled(
            &config,
            &facts,
            Measurement {
                densifying: false,
                ..with_resets(700, &[0], 31_158)
            },
            Some(&upcoming(&[], &[])),
        );
        assert_eq!(done.unscorable_holds, vec![500, 600]);
        // Without the schedule (`record`), every grow window grows, as before.
        let mut blind = state.clone();
        blind.record(&config, &facts, with_resets(700, &[0], 31_158));
        assert!(!blind.holding);
    }

    #[test]
    fn the_benchmark_schedules_wait_only_where_no_hold_window_can_score() {
        // The reset schedules the runs of 2026-12-21 measured (`window_resets`, `densifying`,
        // `could_grow` of their metrics.json), replayed with and without the schedule ahead:
        // fox, vanilla (a reset at the start of every window of 100–500) decides exactly as
        // before; the masked procedural run (resets at 500 and 600 only) waits at 600 only.
        let config = SizingConfig {
            growth_step: 2.0,
            ..SizingConfig::default()
        };
        let facts = run(true, false, 0);
        let replay = |schedule: &[(usize, &[usize], bool, bool)], ahead: bool| {
            let mut state = SizingState::new(&config, 0, 32, Some((3462, 100_000)));
            for (i, &(iteration, resets, densifying, could_grow)) in schedule.iter().enumerate() {
                let next = |k: usize| schedule.get(i + k).map_or(Vec::new(), |s| s.1.to_vec());
                let m = Measurement {
                    window_resets: resets.to_vec(),
                    densifying,
                    could_grow,
                    ..measured(iteration, 20.0 + i as f64, state.budget.unwrap_or(0))
                };
                let upcoming = UpcomingWindows {
                    resets: [next(1), next(2)],
                    recovering: [false, false],
                };
                state.record_scheduled(&config, &facts, m, ahead.then_some(&upcoming));
            }
            state
        };
        let fox: &[(usize, &[usize], bool, bool)] = &[
            (100, &[], true, true),
            (200, &[0], true, true),
            (300, &[0], true, true),
            (400, &[0], true, true),
            (500, &[0], false, true),
            (600, &[], false, false),
            (700, &[], false, false),
            (800, &[], false, false),
        ];
        let blind = replay(fox, false);
        let scheduled = replay(fox, true);
        assert!(scheduled.unscorable_holds.is_empty());
        assert_eq!(scheduled, blind, "vanilla: the same decisions");
        assert_eq!(
            scheduled.growth_gains.len(),
            1,
            "the growth 300–400, scored at 500"
        );
        let masked: &[(usize, &[usize], bool, bool)] = &[
            (100, &[], true, false),
            (200, &[], true, false),
            (300, &[], true, false),
            (400, &[], true, true),
            (500, &[], true, true),
            (600, &[0], true, true),
            (700, &[0], false, true),
            (800, &[], false, false),
            (900, &[], false, false),
        ];
        let scheduled = replay(masked, true);
        assert_eq!(scheduled.unscorable_holds, vec![600]);
        assert!(replay(masked, false).unscorable_holds.is_empty());
    }

    /// The sizing of the shrink-trial tests: two trials of 200 steps, growth steps of 2×.
    fn trial_config() -> SizingConfig {
        SizingConfig {
            shrink_trials: 2,
            shrink_steps: 200,
            growth_step: 2.0,
            ..SizingConfig::default()
        }
    }

    /// A measurement of 99 000 Gaussians at 25 dB.
    fn trial_measurement(iteration: usize, densifying: bool, recovering: bool) -> Measurement {
        Measurement {
            recovering,
            densifying,
            ..measured(iteration, 25.0, 99_000)
        }
    }

    /// Sizing state whose growth 300–500 (from 44 000) paid 0.02 dB per 1 000.
    fn paid_growth() -> SizingState {
        SizingState {
            growth_gains: vec![(500, 0.02)],
            growth_from: vec![44_000],
            growth_from_iteration: vec![300],
            ..SizingState::default()
        }
    }

    /// The masked procedural run: initial windows 300–500 (densification from 333) that end
    /// at `gaussians`.
    fn initial_windows_ending_at(gaussians: usize) -> SizingState {
        SizingState {
            measurements: [
                (300, false, 3462),
                (400, true, 20_000),
                (500, true, gaussians),
            ]
            .into_iter()
            .map(|(iteration, could_grow, n)| Measurement {
                could_grow,
                ..measured(iteration, 25.0, n)
            })
            .collect(),
            ..SizingState::default()
        }
    }

    /// A growth stop at 500 that rewound the growth 300–500 to `gaussians`.
    fn freeze_at(gaussians: usize) -> Option<GrowthStop> {
        Some(GrowthStop {
            iteration: 500,
            gaussians,
            gain_db_per_1k: -0.01,
            gaussians_at_decision: 90_000,
            from_iteration: Some(300),
            removal: None,
            rewound_steps: 200,
            undone_measurements: Vec::new(),
        })
    }

    #[test]
    fn a_shrink_trial_is_due_after_paid_growth_outside_densification_and_resets() {
        let (config, facts) = (trial_config(), run(true, false, 0));
        let at = trial_measurement;
        let paid = paid_growth();
        let due = |s: &SizingState, m: &Measurement| s.shrink_trial_due(&config, &facts, m, 2000);
        assert_eq!(
            due(&paid, &at(600, false, false)),
            Some(33_000),
            "a growth step down"
        );
        assert_eq!(due(&paid, &at(400, true, false)), None, "densifying");
        assert_eq!(
            due(&paid, &at(600, false, true)),
            None,
            "recovering from a reset"
        );
        assert_eq!(
            due(&paid, &at(1800, false, false)),
            None,
            "no room for both branches"
        );
        assert_eq!(
            due(&SizingState::default(), &at(600, false, false)),
            None,
            "no growth was scored and no initial windows ended"
        );
        let off = SizingConfig {
            shrink_trials: 0,
            ..config.clone()
        };
        assert_eq!(
            paid.shrink_trial_due(&off, &facts, &at(600, false, false), 2000),
            None
        );
    }

    #[test]
    fn a_shrink_trial_is_due_after_unscored_growth_unless_a_freeze_judged_it() {
        let (config, facts) = (trial_config(), run(true, false, 0));
        let at = trial_measurement;
        let due = |s: &SizingState, m: &Measurement| s.shrink_trial_due(&config, &facts, m, 2000);
        // The masked procedural run: the initial windows end at 31 158; the growth 600–700
        // to 75 954 met resets on both sides and was never scored.
        let mut unscored = at(800, false, false);
        unscored.gaussians = 75_954;
        assert_eq!(
            due(&initial_windows_ending_at(31_158), &unscored),
            Some(25_318),
            "unscored growth past the initial windows is tried"
        );
        // The fox rows: the initial windows grew from 3 462 (before them) to the cap, and no
        // window after them could grow or be scored.
        let mut at_cap = at(800, false, false);
        at_cap.gaussians = 99_386;
        assert_eq!(
            due(&initial_windows_ending_at(99_955), &at_cap),
            Some(33_128),
            "the initial windows' own unscored growth is tried"
        );
        let mut nothing_grew = at(800, false, false);
        nothing_grew.gaussians = 3_500;
        assert_eq!(
            due(&initial_windows_ending_at(3_500), &nothing_grew),
            None,
            "within min_growth_fraction of the count before the initial windows: nothing grew"
        );
        assert_eq!(
            due(
                &SizingState {
                    measurements: initial_windows_ending_at(99_955).measurements[..2].to_vec(),
                    ..SizingState::default()
                },
                &at_cap
            ),
            None,
            "the initial windows have not ended"
        );
        // Growth from the first window on (vanilla): measured from the count the fit
        // started with.
        let from_the_start = |initial: usize| SizingState {
            measurements: [(100, 20_000), (200, 60_000)]
                .into_iter()
                .map(|(iteration, n)| measured(iteration, 25.0, n))
                .collect(),
            initial_gaussians: Some(initial),
            ..SizingState::default()
        };
        let mut grown_from_start = at(800, false, false);
        grown_from_start.gaussians = 60_000;
        assert_eq!(
            due(&from_the_start(5_000), &grown_from_start),
            Some(20_000),
            "grown from 5 000 unscored"
        );
        assert_eq!(
            due(&from_the_start(60_000), &grown_from_start),
            None,
            "started at this count: nothing grew"
        );
        // The growth 300–500 scored below the threshold at 500 and was rewound to `gaussians`.
        let unscored_then_frozen = SizingState {
            growth_stop: freeze_at(31_158),
            ..initial_windows_ending_at(31_158)
        };
        assert_eq!(
            due(&unscored_then_frozen, &unscored),
            None,
            "a freeze judged the growth"
        );
        let frozen = SizingState {
            growth_stop: freeze_at(30_000),
            ..paid_growth()
        };
        assert_eq!(
            due(&frozen, &at(600, false, false)),
            None,
            "the growth was undone"
        );
        let paid_then_frozen = SizingState {
            growth_gains: vec![(300, 0.05), (500, -0.01)],
            growth_from: vec![10_000, 30_000],
            growth_from_iteration: vec![100, 300],
            ..frozen.clone()
        };
        assert_eq!(
            due(&paid_then_frozen, &at(600, false, false)),
            Some(33_000),
            "the growth 100–200 paid and stays"
        );
        let unpaid = SizingState {
            growth_gains: vec![(500, 0.005)],
            ..paid_growth()
        };
        assert_eq!(
            due(&unpaid, &at(600, false, false)),
            None,
            "below the threshold"
        );
    }

    #[test]
    fn a_shrink_trial_decides_by_what_the_removed_gaussians_paid() {
        let (config, facts) = (trial_config(), run(true, false, 0));
        let at = trial_measurement;
        let mut paid = paid_growth();
        let due = |s: &SizingState, m: &Measurement| s.shrink_trial_due(&config, &facts, m, 2000);
        // 66 000 removed: they must have paid 0.01 dB per 1 000, i.e. 0.66 dB.
        let trial = |s: &mut SizingState| {
            s.shrink_trials.push(ShrinkTrial {
                iteration: 600,
                steps: 200,
                gaussians: 99_000,
                shrunk_to: 33_000,
                full_psnr: None,
                shrunk_psnr: None,
                gain_db_per_1k: None,
                validation: false,
                outcome: TrialOutcome::Running,
                undone_measurements: Vec::new(),
                abandoned_at: None,
            })
        };
        let mut kept = paid.clone();
        trial(&mut kept);
        assert_eq!(
            due(&kept, &at(800, false, false)),
            None,
            "one trial at a time"
        );
        assert!(
            !kept.decide_shrink_trial(&config, 26.0, 25.0, true),
            "1 dB paid"
        );
        let t = kept.shrink_trials[0].clone();
        assert_eq!(t.outcome, TrialOutcome::Kept);
        assert!((t.gain_db_per_1k.unwrap() - 1.0 / 66.0).abs() < 1e-12);
        assert_eq!(kept.rewound_steps(), 200);
        assert_eq!(
            due(&kept, &at(800, false, false)),
            None,
            "none after a kept one"
        );
        let mut unread = paid.clone();
        trial(&mut unread);
        assert!(
            !unread.decide_shrink_trial(&config, 25.5, 25.0, false),
            "too few static pixels keep the whole model"
        );
        assert_eq!(unread.shrink_trials[0].outcome, TrialOutcome::Kept);
        trial(&mut paid);
        assert!(
            paid.decide_shrink_trial(&config, 25.5, 25.0, true),
            "0.5 dB did not pay"
        );
        assert_eq!(paid.shrink_trials[0].outcome, TrialOutcome::Shrunk);
        let mut shrunk_m = at(800, false, false);
        shrunk_m.gaussians = 33_000;
        assert_eq!(
            due(&paid, &shrunk_m),
            Some(11_000),
            "the next trial from the shrunk model"
        );
        trial(&mut paid);
        assert!(paid.decide_shrink_trial(&config, f64::INFINITY, f64::INFINITY, true));
        assert_eq!(due(&paid, &shrunk_m), None, "the trials are spent");
        assert!(
            !paid.decide_shrink_trial(&config, 1.0, 0.0, true),
            "no running trial"
        );
        let bad = SizingConfig {
            shrink_steps: 150,
            ..config.clone()
        };
        assert!(bad.validate().unwrap_err().contains("sizing.shrink_steps"));
    }

    fn run(auto_gaussians: bool, auto_iterations: bool, earliest_stop: usize) -> RunFacts {
        RunFacts {
            auto_gaussians,
            auto_iterations,
            earliest_stop,
            iteration_cap: 10_000,
            gaussian_cap: 300_000,
        }
    }

    /// Records `count` measurements 100 steps apart; `model(w, budget)` gives (PSNR,
    /// Gaussians, recovering) of measurement `w` given the budget before it; stops when
    /// `until(state)` holds.
    fn feed(
        run: &RunFacts,
        count: usize,
        model: impl Fn(usize, Option<usize>) -> (f64, usize, bool),
        until: impl Fn(&SizingState) -> bool,
    ) -> SizingState {
        // Alternating from the first window, as these hand-made cases were written for.
        let config = SizingConfig {
            initial_grow_windows: 1,
            ..SizingConfig::default()
        };
        let mut state = SizingState::new(
            &config,
            0,
            32,
            run.auto_gaussians.then_some((1000, run.gaussian_cap)),
        );
        for w in 0..count {
            let (psnr, gaussians, recovering) = model(w, state.budget);
            let iteration = (w + 1) * config.window;
            assert_eq!(
                SizingState::measurement_due(&config, run, iteration),
                run.auto_gaussians || run.auto_iterations
            );
            state.record(
                &config,
                run,
                Measurement {
                    iteration,
                    psnr,
                    gaussians,
                    recovering,
                    densifying: true,
                    could_grow: true,
                    window_resets: Vec::new(),
                    gain_db: None,
                    gain_from: None,
                    static_share: None,
                },
            );
            if until(&state) {
                break;
            }
        }
        state
    }

    /// Runs the growth decision on a scene whose check-view PSNR after `w` windows with `n`
    /// Gaussians is `psnr(w, n)`, with densification filling whatever budget it is given;
    /// `recovering(w)` marks measurements after a reset. Returns the state after `count`.
    fn grow(
        growth_step: f64,
        count: usize,
        psnr: impl Fn(usize, usize) -> f64,
        recovering: impl Fn(usize) -> bool,
    ) -> SizingState {
        let config = SizingConfig {
            growth_step,
            initial_grow_windows: 1,
            ..SizingConfig::default()
        };
        let facts = run(true, false, 0);
        let mut state = SizingState::new(&config, 0, 32, Some((1000, facts.gaussian_cap)));
        for w in 0..count {
            let n = state.budget.unwrap();
            state.record(
                &config,
                &facts,
                Measurement {
                    iteration: (w + 1) * 100,
                    psnr: psnr(w, n),
                    gaussians: n,
                    recovering: recovering(w),
                    densifying: true,
                    could_grow: true,
                    window_resets: Vec::new(),
                    gain_db: None,
                    gain_from: None,
                    static_share: None,
                },
            );
        }
        state
    }

    #[test]
    fn growth_stops_near_the_count_the_scene_needs() {
        // A scene that needs N = 20 000 Gaussians: each pays 0.2 dB per 1 000 up to N, nothing
        // after; optimisation alone adds 0.5 dB per window on top (what the raw gain would
        // credit to growth), fading slowly.
        let needed = 20_000usize;
        let model = |w: usize, n: usize| {
            20.0 + 0.2 * (n.min(needed) as f64 / 1000.0) + 0.5 * w as f64 * 0.98f64.powi(w as i32)
        };
        for growth_step in [0.25, 0.5, 1.0] {
            let state = grow(growth_step, 120, model, |_| false);
            let stop = state.growth_stop.clone().unwrap_or_else(|| {
                panic!(
                    "step {growth_step}: growth should stop: {:?}",
                    state.growth_gains
                )
            });
            // The budget goes back to the start of the first unpaid grow window: the one
            // that straddles N (if its partial gain fails) or the first past N.
            let (low, high) = (
                needed as f64 / (1.0 + growth_step),
                needed as f64 * (1.0 + growth_step),
            );
            assert!(
                (low..=high).contains(&(stop.gaussians as f64)),
                "step {growth_step}: kept {} (bounds {low:.0}–{high:.0})",
                stop.gaussians
            );
            assert!(stop.gaussians_at_decision > stop.gaussians && state.trim_pending);
            assert_eq!(state.gaussian_budget(300_000), stop.gaussians);
        }
    }

    #[test]
    fn the_rollback_point_is_a_kept_grow_window_start_and_a_rewind_keeps_the_decision() {
        // The trainer keeps the model at every measurement where `grow_window_starts_at` holds;
        // the growth stop must name one of those, holding exactly the budget it goes back to.
        let needed = 20_000usize;
        let config = SizingConfig::default();
        let facts = run(true, false, 0);
        let mut state = SizingState::new(&config, 0, 32, Some((1000, facts.gaussian_cap)));
        let mut kept = Vec::new();
        let mut snapshots = Vec::new();
        for w in 0..120 {
            let n = state.budget.unwrap();
            let iteration = (w + 1) * 100;
            state.record(
                &config,
                &facts,
                Measurement {
                    iteration,
                    psnr: 20.0 + 0.2 * (n.min(needed) as f64 / 1000.0) + 0.1 * w as f64,
                    gaussians: n,
                    recovering: false,
                    densifying: true,
                    could_grow: true,
                    window_resets: Vec::new(),
                    gain_db: None,
                    gain_from: None,
                    static_share: None,
                },
            );
            if state.grow_window_starts_at(iteration) {
                kept.push((iteration, n));
                snapshots.push(state.clone());
            }
            if state.growth_stop.is_some() {
                break;
            }
        }
        let stop = state
            .growth_stop
            .clone()
            .expect("growth stops past the needed count");
        let from = stop
            .from_iteration
            .expect("a scored window names its start");
        assert!(
            kept.contains(&(from, stop.gaussians)),
            "rollback to {from} with {} Gaussians; kept {kept:?}",
            stop.gaussians
        );
        // Once frozen, no later measurement starts a grow window.
        assert!(!state.grow_window_starts_at(stop.iteration));

        // A rewind to that start keeps the decision and its scores, records the undone steps
        // and their measurements, and takes the rest from the state kept there.
        let earlier = snapshots
            .iter()
            .find(|s| s.measurements.last().map(|m| m.iteration) == Some(from))
            .expect("a state kept at the start");
        let rewound = state.rewound_to(earlier);
        let undone = rewound.growth_stop.as_ref().unwrap();
        assert_eq!(undone.rewound_steps, stop.iteration - from);
        assert_eq!(rewound.rewound_steps(), stop.iteration - from);
        assert_eq!(
            undone
                .undone_measurements
                .iter()
                .map(|m| m.iteration)
                .collect::<Vec<_>>(),
            ((from + 100)..=stop.iteration)
                .step_by(100)
                .collect::<Vec<_>>()
        );
        assert_eq!(rewound.measurements, earlier.measurements);
        assert_eq!(rewound.growth_gains, state.growth_gains);
        assert_eq!(rewound.gaussian_budget(300_000), stop.gaussians);
        assert!(!rewound.trim_pending);
        // The steps spent again measure again and never grow.
        let mut again = rewound.clone();
        for iteration in ((from + 100)..=stop.iteration + 300).step_by(100) {
            again.record(&config, &facts, measured(iteration, 30.0, stop.gaussians));
            assert_eq!(again.gaussian_budget(300_000), stop.gaussians);
            assert!(!again.grow_window_starts_at(iteration));
        }
        let iterations: Vec<usize> = again.measurements.iter().map(|m| m.iteration).collect();
        assert!(
            iterations.windows(2).all(|w| w[0] < w[1]),
            "one measurement per iteration: {iterations:?}"
        );
    }

    #[test]
    fn the_raw_gain_would_credit_optimisation_to_growth() {
        // Growth that pays nothing at all while optimisation gains 1 dB per window: the
        // controlled score is ≈ 0 and growth stops at once.
        let state = grow(0.5, 20, |w, _| 20.0 + w as f64, |_| false);
        assert!(state.growth_gains.iter().all(|(_, g)| g.abs() < 1e-9));
        let stop = state.growth_stop.expect("stops");
        assert!(stop.gaussians < 10_000, "{stop:?}");
    }

    #[test]
    fn a_fading_optimisation_gain_is_not_credited_to_growth() {
        // Growth pays nothing; optimisation gains less every window (10 · 0.7^w dB). Against
        // the hold window after it alone, every grow window looks like it paid (its own
        // window gained more than the next); against both neighbours it does not.
        let psnr = |w: usize, _| 30.0 - 10.0 / 0.3 * 0.7f64.powi(w as i32);
        let state = grow(1.0, 12, psnr, |_| false);
        let stop = state.growth_stop.expect("growth that pays nothing stops");
        assert!(
            state.growth_gains.iter().skip(1).all(|(_, g)| *g <= 0.0),
            "{:?}",
            state.growth_gains
        );
        // Back to where the first scored-and-failed window started; the excess is trimmed.
        let patience = SizingConfig::default().growth_patience;
        let from = &state.growth_from;
        assert_eq!(stop.gaussians, from[from.len() - patience]);
        assert!(state.trim_pending);
        // What the hold-after-only score would have credited to growth.
        let after_only = {
            let (a, b, c) = (psnr(2, 0), psnr(3, 0), psnr(4, 0));
            (b - a) - (c - b)
        };
        assert!(after_only > 0.5, "{after_only}");
    }

    /// Records `measurements` with growth patience 1 from a budget of 1 000 and returns the
    /// state.
    fn record_all(measurements: Vec<Measurement>) -> SizingState {
        let config = SizingConfig {
            growth_patience: 1,
            initial_grow_windows: 1,
            ..SizingConfig::default()
        };
        let facts = run(true, false, 0);
        let mut state = SizingState::new(&config, 0, 32, Some((1000, facts.gaussian_cap)));
        for m in measurements {
            state.record(&config, &facts, m);
        }
        state
    }

    /// A clean measurement while densifying, without resets or a one-mask gain.
    fn measured(iteration: usize, psnr: f64, gaussians: usize) -> Measurement {
        Measurement {
            iteration,
            psnr,
            gaussians,
            recovering: false,
            densifying: true,
            could_grow: true,
            window_resets: Vec::new(),
            gain_db: None,
            gain_from: None,
            static_share: None,
        }
    }

    /// The growth scores of (iteration, level, Gaussians, one-mask gain over the previous
    /// window) measurements.
    fn growth_scores(rows: &[(usize, f64, usize, Option<f64>)]) -> Vec<f64> {
        let measurements = rows
            .iter()
            .map(|&(iteration, psnr, gaussians, gain_db)| Measurement {
                gain_db,
                gain_from: gain_db.map(|_| iteration - 100),
                static_share: None,
                ..measured(iteration, psnr, gaussians)
            })
            .collect();
        let state = record_all(measurements);
        state.growth_gains.iter().map(|(_, g)| *g).collect()
    }

    #[test]
    fn a_mask_that_forms_in_a_hold_window_is_not_credited_against_growth() {
        // Grow windows 0–100, 200–300, 400–500; the model gains 1.2 dB in each and 0.2 dB in
        // each hold window, on one set of pixels. In the hold window 300–400 the masks form,
        // and the level of the check views jumps by 4 dB more (procedural medium, mask method:
        // 18.3 → 22.1 dB between steps 300 and 400).
        let rows = |one_mask: bool| {
            let gain = |g: f64| one_mask.then_some(g);
            growth_scores(&[
                (100, 20.0, 1000, gain(1.2)),
                (200, 20.2, 1000, gain(0.2)),
                (300, 21.4, 2000, gain(1.2)),
                (400, 25.6, 2000, gain(0.2)),
                (500, 26.8, 4000, gain(1.2)),
                (600, 27.0, 4000, gain(0.2)),
            ])
        };
        // On one mask: (1.2 − 0.2) dB per 1 000 added, then per 2 000 added.
        let scored = rows(true);
        assert_eq!(scored.len(), 2, "{scored:?}");
        assert!((scored[0] - 1.0).abs() < 1e-9, "{scored:?}");
        assert!((scored[1] - 0.5).abs() < 1e-9, "{scored:?}");
        // From the levels alone the 4 dB of the masks is optimisation's, and growth does not
        // pay: (1.2 − (0.2 + 4.2) / 2) dB per 1 000; the budget freezes at the first score.
        let levels = rows(false);
        assert_eq!(levels.len(), 1, "{levels:?}");
        assert!((levels[0] + 1.0).abs() < 1e-9, "{levels:?}");
    }

    #[test]
    fn a_hold_window_that_resets_otherwise_is_not_the_baseline() {
        // Resets at the start of every window while densifying (from window 2 on), none after
        // iteration 500. The last grow window (400–500, starts with a reset) gains 1.5 dB, the
        // hold before it (same resets) 1 dB, the hold after it (no reset: pure recovery) 4 dB.
        let reset = vec![0];
        let state = record_all(
            [
                (100, 20.0, 1500, vec![]),
                (200, 21.0, 1500, reset.clone()),
                (300, 23.0, 3000, reset.clone()),
                (400, 24.0, 3000, reset.clone()),
                (500, 25.5, 6000, reset.clone()),
                (600, 29.5, 6000, vec![]),
            ]
            .into_iter()
            .map(|(iteration, psnr, gaussians, window_resets)| Measurement {
                densifying: iteration <= 500,
                could_grow: true,
                window_resets,
                ..measured(iteration, psnr, gaussians)
            })
            .collect(),
        );
        // 200–300 against 300–400 only (100–200 follows a window without a reset): (2 − 1) dB
        // per 1 500 added; 400–500 against 300–400 only: (1.5 − 1) dB per 3 000 added.
        let gains: Vec<f64> = state.growth_gains.iter().map(|(_, g)| *g).collect();
        assert_eq!(gains.len(), 2, "{gains:?}");
        assert!((gains[0] - 1.0 / 1.5).abs() < 1e-9, "{gains:?}");
        assert!((gains[1] - 0.5 / 3.0).abs() < 1e-9, "{gains:?}");
        assert!(
            state.growth_stop.is_none(),
            "the recovery is not optimisation's gain"
        );
    }

    #[test]
    fn a_measurement_after_a_reset_does_not_stop_growth() {
        // Growth pays 0.2 dB per 1 000, but every 6th measurement falls right after a reset and
        // collapses: the windows around it are not scored.
        let state = grow(
            0.5,
            12,
            |w, n| {
                20.0 + 0.2 * (n.min(60_000) as f64 / 1000.0) - if w % 6 == 2 { 8.0 } else { 0.0 }
            },
            |w| w % 6 == 2,
        );
        assert!(state.growth_stop.is_none(), "{:?}", state.growth_stop);
        assert!(!state.growth_gains.is_empty());
        assert!(
            state.growth_gains.iter().all(|(_, g)| *g > 0.1),
            "{:?}",
            state.growth_gains
        );
    }

    #[test]
    fn fixed_budgets_and_schedules_take_no_decision() {
        let state = feed(
            &run(false, false, 0),
            30,
            |_, _| (25.0, 1000, false),
            |_| false,
        );
        assert!(state.growth_stop.is_none() && state.stop.is_none() && state.budget.is_none());
        assert_eq!(state.end(3000), 3000);
        assert_eq!(state.gaussian_budget(3000), 3000);
        assert!(!SizingState::measurement_due(
            &SizingConfig::default(),
            &run(false, false, 0),
            100
        ));
    }

    #[test]
    fn the_schedule_stops_when_the_proxy_flattens_after_the_earliest_stop() {
        // Gains 0.5 dB per window, flat from measurement 20 on.
        let model = |w: usize, _| (20.0 + 0.5 * w.min(20) as f64, 1000, false);
        let state = feed(&run(false, true, 100), 60, model, |s| s.stop.is_some());
        let stop = state.stop.expect("should stop");
        // Flat pairs (20,21) and (21,22): the decision at measurement 22 (iteration 2 300).
        assert_eq!(stop.iteration, 2300);
        assert_eq!(stop.end, 2300 + 230, "10 % cool-down");
        assert!(stop.reason.contains("threshold"), "{}", stop.reason);
        // Flat from the start, but not before the earliest stop.
        let flat = feed(
            &run(false, true, 500),
            60,
            |_, _| (20.0, 1000, false),
            |s| s.stop.is_some(),
        );
        assert_eq!(flat.stop.expect("should stop").iteration, 700);
    }

    #[test]
    fn measurements_without_enough_static_pixels_neither_stop_nor_freeze() {
        let config = SizingConfig {
            initial_grow_windows: 1,
            ..SizingConfig::default()
        };
        // Flat from the start on validation views whose static share is `share`: a stop and a
        // growth freeze are due at once when the share is enough.
        let replay = |share: f64| {
            let facts = run(true, true, 0);
            let mut state = SizingState::new(&config, 0, 32, Some((1000, facts.gaussian_cap)));
            for w in 0..12 {
                let n = state.budget.unwrap();
                // Each gain scored against the previous measurement's renders, as on
                // validation views.
                state.record(
                    &config,
                    &facts,
                    Measurement {
                        static_share: Some(share),
                        densifying: true,
                        gain_db: (w > 0).then_some(0.0),
                        gain_from: (w > 0).then_some(w * 100),
                        ..measured((w + 1) * 100, 20.0, n)
                    },
                );
            }
            state
        };
        let judged = replay(config.min_static_share);
        assert!(judged.stop.is_some(), "a flat proxy on enough pixels stops");
        assert!(
            judged.growth_stop.is_some(),
            "growth that buys nothing freezes"
        );
        let unjudged = replay(config.min_static_share - 0.01);
        assert!(unjudged.stop.is_none(), "no evidence: the run goes on");
        assert!(
            unjudged.growth_stop.is_none(),
            "no evidence: the growth is not judged"
        );
        assert!(unjudged.growth_gains.is_empty());
        let training_views = Measurement {
            static_share: None,
            ..measured(100, 20.0, 1000)
        };
        assert!(
            training_views.evidence(&config),
            "training views are read as before"
        );
        // On validation views only a gain scored against the earlier renders compares.
        let earlier = Measurement {
            static_share: Some(0.5),
            ..measured(100, 20.0, 1000)
        };
        let scored = Measurement {
            static_share: Some(0.5),
            gain_db: Some(0.1),
            gain_from: Some(100),
            ..measured(200, 25.0, 1000)
        };
        assert!(scored.comparable_to(&earlier));
        let unscored = Measurement {
            gain_db: None,
            gain_from: None,
            ..scored.clone()
        };
        assert!(
            !unscored.comparable_to(&earlier),
            "levels of two pixel sets"
        );
        assert!(
            !scored.comparable_to(&training_views),
            "training then validation views"
        );
        let flat = replay_unscored(&config);
        assert!(
            flat.stop.is_none(),
            "levels alone do not stop a run read on validation views"
        );
    }

    /// [`measurements_without_enough_static_pixels_neither_stop_nor_freeze`]'s flat run on
    /// validation views with no gain scored against earlier renders (a resume every window).
    fn replay_unscored(config: &SizingConfig) -> SizingState {
        let facts = run(true, true, 0);
        let mut state = SizingState::new(config, 0, 32, Some((1000, facts.gaussian_cap)));
        for w in 0..12 {
            let n = state.budget.unwrap();
            state.record(
                config,
                &facts,
                Measurement {
                    static_share: Some(1.0),
                    densifying: true,
                    ..measured((w + 1) * 100, 20.0, n)
                },
            );
        }
        state
    }

    #[test]
    fn the_state_round_trips_through_json_exactly() {
        let model = |w: usize, _| (20.0 + 0.37 * w as f64 / 3.0, 1000 + 77 * w, w == 4);
        let state = feed(&run(true, true, 50), 17, model, |_| false);
        let text = serde_json::to_string(&state).unwrap();
        let back: SizingState = serde_json::from_str(&text).unwrap();
        assert_eq!(back, state);
    }

    #[test]
    fn counts_parse_from_numbers_and_auto_only() {
        #[derive(Deserialize, Serialize)]
        struct T {
            n: Count,
        }
        assert_eq!(toml::from_str::<T>("n = 5").unwrap().n, Count::Fixed(5));
        assert_eq!(toml::from_str::<T>("n = \"auto\"").unwrap().n, Count::Auto);
        for bad in ["n = -1", "n = \"automatic\"", "n = 1.5"] {
            assert!(toml::from_str::<T>(bad).is_err(), "{bad}");
        }
        let text = toml::to_string(&T { n: Count::Auto }).unwrap();
        assert_eq!(toml::from_str::<T>(&text).unwrap().n, Count::Auto);
    }

    #[test]
    fn bad_thresholds_are_errors_naming_the_key() {
        for (change, key) in [
            (
                (|c: &mut SizingConfig| c.min_gain_db_per_1k = f64::NAN) as fn(&mut SizingConfig),
                "sizing.min_gain_db_per_1k",
            ),
            (|c| c.prune_min_psnr = 5.0, "sizing.prune_min_psnr"),
            (|c| c.window = 0, "sizing.window"),
            (|c| c.cooldown_fraction = 2.0, "sizing.cooldown_fraction"),
            (|c| c.sh_drop_psnr = f64::INFINITY, "sizing.sh_drop_psnr"),
            (|c| c.growth_step = 0.0, "sizing.growth_step"),
            (|c| c.max_loss_db = -1.0, "sizing.max_loss_db"),
            (
                |c| c.static_outlier_factor = f64::NAN,
                "sizing.static_outlier_factor",
            ),
            (|c| c.min_static_share = 1.5, "sizing.min_static_share"),
            (|c| c.max_drop_share = -0.1, "sizing.max_drop_share"),
            (
                |c| c.validation_min_views = 3,
                "sizing.validation_min_views",
            ),
            (|c| c.sparse_sh_degree = 4, "sizing.sparse_sh_degree"),
        ] {
            let mut config = SizingConfig::default();
            change(&mut config);
            let err = config.validate().unwrap_err();
            assert!(err.contains(key), "{err}");
        }
        assert!(SizingConfig::default().validate().is_ok());
    }

    #[test]
    fn the_binary_search_finds_the_largest_acceptable_prune() {
        for limit in [0usize, 1, 7, 63, 64, 100] {
            let mut calls = 0;
            let k = largest_acceptable(100, |k| {
                calls += 1;
                k <= limit
            });
            assert_eq!(k, limit);
            assert!(calls <= 9, "{calls} calls");
        }
        assert_eq!(prune_order(&[0.5, 0.1, 0.3, 0.0], 0.5), vec![3, 1]);
        assert_eq!(check_views(20, 8), vec![0, 2, 5, 7, 10, 12, 15, 17]);
        assert_eq!(check_views(3, 8), vec![0, 1, 2]);
    }

    #[test]
    fn the_first_grow_windows_grow_as_one_then_alternate() {
        // The benchmark schedule: a reset every 100 steps from step 100, so every window but
        // the first starts with one. With two initial grow windows the budget allows both
        // windows' growth from step 0, holds over 200–300, and the first growth scored is
        // 300–400's, at 500, against the holds on both sides of it.
        let config = SizingConfig {
            growth_step: 2.0,
            initial_grow_windows: 2,
            growth_patience: 1,
            ..SizingConfig::default()
        };
        let facts = run(true, false, 0);
        let mut state = SizingState::new(&config, 0, 32, Some((1000, facts.gaussian_cap)));
        let mut budgets = vec![state.budget.unwrap()];
        for w in 0..5 {
            let n = state.budget.unwrap();
            let resets = if w == 0 { Vec::new() } else { vec![0] };
            let m = Measurement {
                window_resets: resets,
                ..measured((w + 1) * 100, 20.0 + w as f64, n)
            };
            state.record(&config, &facts, m);
            budgets.push(state.budget.unwrap());
        }
        // 1 000 → 9 000 from step 0 (0–200) → held (200–300) → 27 000 (300–400) → held
        // (400–500) → back to 9 000 at 500, where growth 300–400 scored below the threshold.
        assert_eq!(budgets, vec![9000, 9000, 9000, 27000, 27000, 9000]);
        // Growth 100–200 has no hold that resets alike (0–100 had no reset): not scored; 300–400
        // is, at step 500 (+1 dB a window in every window: growth paid nothing).
        assert_eq!(state.growth_gains.len(), 1, "{:?}", state.growth_gains);
        assert_eq!(state.growth_gains[0].0, 500);
        assert!(state.growth_gains[0].1.abs() < 1e-9);
        assert_eq!(state.growth_stop.as_ref().map(|s| s.gaussians), Some(9000));
    }

    #[test]
    fn validation_views_fall_between_check_views_and_only_where_views_are_spare() {
        let config = SizingConfig {
            auto_sh: true,
            ..SizingConfig::default()
        };
        assert_eq!(validation_views(&config, 32), vec![8, 24]);
        assert_eq!(validation_views(&config, 16), vec![4, 12]);
        // Sparse captures keep every view for training (their bands follow `sparse_sh`).
        assert!(validation_views(&config, 15).is_empty());
        assert!(validation_views(&config, 8).is_empty());
        // Nothing is left out when the SH degree is not decided.
        let fixed = SizingConfig {
            auto_sh: false,
            ..config.clone()
        };
        assert!(validation_views(&fixed, 32).is_empty());
        let none = SizingConfig {
            validation_views: 0,
            ..config
        };
        assert!(validation_views(&none, 32).is_empty());
    }

    #[test]
    fn sparse_captures_ramp_their_bands_unchecked_up_to_the_sparse_degree() {
        let config = SizingConfig {
            auto_sh: true,
            ..SizingConfig::default()
        };
        // Too few views for validation views: ramp to `sparse_sh_degree`, capped by the model.
        assert_eq!(sparse_sh_ceiling(&config, 8, 3), Some(1));
        assert_eq!(sparse_sh_ceiling(&config, 15, 3), Some(1));
        assert_eq!(sparse_sh_ceiling(&config, 8, 0), Some(0));
        let two = SizingConfig {
            sparse_sh_degree: 2,
            ..config.clone()
        };
        assert_eq!(sparse_sh_ceiling(&two, 8, 3), Some(2));
        // From `validation_min_views` on, the bands are checked (on the validation views).
        assert_eq!(sparse_sh_ceiling(&config, 16, 3), None);
        // `check` keeps the checks on sparse captures; a fixed degree has none to skip.
        let check = SizingConfig {
            sparse_sh: SparseSh::Check,
            ..config.clone()
        };
        assert_eq!(sparse_sh_ceiling(&check, 8, 3), None);
        let fixed = SizingConfig {
            auto_sh: false,
            ..config.clone()
        };
        assert_eq!(sparse_sh_ceiling(&fixed, 8, 3), None);
        // The state starts the ramp's limit at the sparse degree, else at band 1.
        assert_eq!(SizingState::new(&two, 3, 8, None).sh_limit, Some(2));
        assert_eq!(SizingState::new(&two, 3, 32, None).sh_limit, Some(1));
        // The TOML spelling.
        #[derive(Deserialize)]
        struct T {
            s: SparseSh,
        }
        assert_eq!(
            toml::from_str::<T>("s = \"ramp\"").unwrap().s,
            SparseSh::Ramp
        );
        assert_eq!(
            toml::from_str::<T>("s = \"check\"").unwrap().s,
            SparseSh::Check
        );
        assert!(toml::from_str::<T>("s = \"holdout\"").is_err());
    }
}
