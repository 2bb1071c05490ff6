//! Stage boundaries that follow the run's length.
//!
//! Every iteration constant of the staged schedule (mask start, coarse → fine switch, growth
//! windows, opacity resets, the harmonisation event and its window, warm-ups) has a built-in
//! default written for [`REFERENCE_RUN`] steps (the CPU schedule: the paper's constants × 0.1,
//! docs/method.md §1.1). A preset that sets `schedule.iterations` but not a boundary gets that
//! boundary at the same *fraction* of its run ([`fill_unset`]); shortening or lengthening a
//! configured run (`--iterations`, `--set schedule.iterations=…`) moves every boundary with it
//! ([`rescale`]); and a boundary the run never reaches is a configuration error naming its key
//! ([`check`]), never a silently skipped stage.

use super::TrainConfig;
use super::stages::Method;

/// Run length the built-in boundary defaults are written for: the CPU schedule (paper 30 000 ×
/// 0.1, docs/method.md §1.1).
pub const REFERENCE_RUN: usize = 3000;

/// What a boundary's value means, and so how the run's end bounds it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    /// Something starts here: it must come before the run's last step.
    Start,
    /// Something ends here: at most the run's last step.
    End,
    /// A length or period (warm-up, pause, decay constant): scales with the run, unchecked.
    Length,
}

/// Which methods read a boundary (only those are checked against the run's end).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Users {
    /// Plain 3DGS density control.
    Vanilla,
    /// Both masked methods (`mask`, `prisplat`).
    Masked,
    /// Only `prisplat`.
    Prisplat,
    /// Every method.
    All,
}

impl Users {
    fn include(self, method: Method) -> bool {
        match self {
            Users::Vanilla => method == Method::Vanilla,
            Users::Masked => method != Method::Vanilla,
            Users::Prisplat => method == Method::Prisplat,
            Users::All => true,
        }
    }
}

/// A boundary's value in its config field.
enum Slot<'a> {
    /// One iteration.
    Step(&'a mut usize),
    /// `[from, to)`: a start and an end.
    Window(&'a mut [usize; 2]),
    /// A list of iterations (extra opacity resets).
    Steps(&'a mut Vec<usize>),
    /// A decay constant in steps.
    Span(&'a mut f32),
}

/// One stage boundary: its dotted key, where it lives, what it means, who reads it.
struct Boundary<'a> {
    key: &'static str,
    slot: Slot<'a>,
    role: Role,
    users: Users,
}

/// Every stage boundary of `c`, each once.
fn boundaries(c: &mut TrainConfig) -> Vec<Boundary<'_>> {
    let b = |key, slot, role, users| Boundary {
        key,
        slot,
        role,
        users,
    };
    use Role::*;
    use Slot::*;
    use Users::*;
    vec![
        b("densify.start", Step(&mut c.densify.start), Start, Vanilla),
        b("densify.stop", Step(&mut c.densify.stop), End, Vanilla),
        b(
            "densify.opacity_reset_interval",
            Step(&mut c.densify.opacity_reset_interval),
            Length,
            All,
        ),
        b(
            "model.point_bootstrap_iterations",
            Step(&mut c.model.point_bootstrap_iterations),
            // The bootstrap's steps count inside the run (fit::bootstrap::masked_fit_config).
            Start,
            Masked,
        ),
        b(
            "stages.mask_start",
            Step(&mut c.stages.mask_start),
            Start,
            Masked,
        ),
        b(
            "stages.bootstrap",
            Step(&mut c.stages.bootstrap),
            End,
            Masked,
        ),
        b(
            "stages.prior_decay",
            Span(&mut c.stages.prior_decay),
            Length,
            Masked,
        ),
        b(
            "stages.harmonize_at",
            Step(&mut c.stages.harmonize_at),
            Start,
            Prisplat,
        ),
        b(
            "stages.harmonize_end",
            Step(&mut c.stages.harmonize_end),
            End,
            Prisplat,
        ),
        b(
            "stages.mlp_pause_after_reset",
            Step(&mut c.stages.mlp_pause_after_reset),
            Length,
            Masked,
        ),
        b(
            "harmonize.warmup",
            Step(&mut c.harmonize.warmup),
            Length,
            Prisplat,
        ),
        b(
            "robust_densify.start",
            Step(&mut c.robust_densify.start),
            Start,
            Masked,
        ),
        b(
            "robust_densify.stop",
            Step(&mut c.robust_densify.stop),
            End,
            Masked,
        ),
        b(
            "robust_densify.reset_start",
            Step(&mut c.robust_densify.reset_start),
            Start,
            Masked,
        ),
        b(
            "robust_densify.extra_resets",
            Steps(&mut c.robust_densify.extra_resets),
            Start,
            Masked,
        ),
        b(
            "robust_densify.fine_window",
            Window(&mut c.robust_densify.fine_window),
            Start,
            Masked,
        ),
    ]
}

/// The run length boundaries are scaled from and checked against: `schedule.iterations`, or
/// under `"auto"` the CPU schedule's length within `sizing.iteration_cap` (an automatic run
/// may stop before its cap, so its stages keep the schedule they were written for).
pub fn nominal_length(c: &TrainConfig) -> usize {
    if c.schedule.iterations.is_auto() {
        REFERENCE_RUN.min(c.sizing.iteration_cap)
    } else {
        c.iteration_cap()
    }
}

/// `value · to / from`, rounded to the nearest step.
fn scale_step(value: usize, from: usize, to: usize) -> usize {
    ((value as f64) * (to as f64) / (from.max(1) as f64)).round() as usize
}

/// Scales one boundary's value; a length of at least one step stays at least one step (a
/// schedule compressed to a few steps would otherwise give a 0-step warm-up, which the
/// configuration refuses).
fn scale_slot(slot: &mut Slot<'_>, role: Role, from: usize, to: usize) {
    match slot {
        Slot::Step(v) if role == Role::Length && **v > 0 => **v = scale_step(**v, from, to).max(1),
        Slot::Step(v) => **v = scale_step(**v, from, to),
        Slot::Window(w) => w.iter_mut().for_each(|v| *v = scale_step(*v, from, to)),
        Slot::Steps(list) => list.iter_mut().for_each(|v| *v = scale_step(*v, from, to)),
        Slot::Span(v) => **v = (**v as f64 * to as f64 / from.max(1) as f64) as f32,
    }
}

/// Drops the extra opacity resets that would come sooner than `spacing` steps after the one
/// before (kept in order). An opacity reset needs a number of steps to recover that is set by
/// the opacity learning rate, not by the run's length: compressed with a short run, the CPU
/// schedule's resets 100 steps apart (1 000 … 1 400) came 33 steps apart in a 1 000-step run,
/// the renders never recovered (training PSNR 6–10 dB from step 350 on, Sacre Coeur,
/// `fast.toml`, mask), and the mask MLP, trained on those dark renders, marked half of every
/// view a distractor (docs/history/notebook-2026-12.md#stage-boundaries).
fn thin_resets(resets: &mut Vec<usize>, spacing: usize) {
    let mut last: Option<usize> = None;
    resets.retain(|&r| {
        let keep = last.is_none_or(|l| r >= l + spacing);
        if keep {
            last = Some(r);
        }
        keep
    });
}

/// Sets every boundary whose key `given` does not name to its built-in default at the same
/// fraction of this run ([`nominal_length`] / [`REFERENCE_RUN`]); `given(key)` says whether the
/// preset set `section.key`. In a run shorter than the CPU schedule, scaled extra resets closer
/// than the reset interval (at least [`MIN_RESET_SPACING`]) are dropped ([`thin_resets`]).
pub fn fill_unset(c: &mut TrainConfig, given: impl Fn(&str) -> bool) {
    let run = nominal_length(c);
    if run == REFERENCE_RUN {
        return;
    }
    let thin = run < REFERENCE_RUN && !given("robust_densify.extra_resets");
    let mut defaults = TrainConfig::default();
    let mut from_defaults = boundaries(&mut defaults);
    for (target, default) in boundaries(c).iter_mut().zip(from_defaults.iter_mut()) {
        if given(target.key) {
            continue;
        }
        scale_slot(&mut default.slot, default.role, REFERENCE_RUN, run);
        match (&mut target.slot, &default.slot) {
            (Slot::Step(t), Slot::Step(d)) => **t = **d,
            (Slot::Window(t), Slot::Window(d)) => **t = **d,
            (Slot::Steps(t), Slot::Steps(d)) => **t = (*d).clone(),
            (Slot::Span(t), Slot::Span(d)) => **t = **d,
            _ => unreachable!("boundaries() lists the same slots in the same order"),
        }
    }
    if thin {
        let spacing = reset_spacing(c);
        thin_resets(&mut c.robust_densify.extra_resets, spacing);
    }
}

/// The CPU schedule's spacing of its extra resets (the reference code's 1 000 steps × 0.1): a
/// compressed schedule keeps its extra resets at least this far apart.
const MIN_RESET_SPACING: usize = 100;

/// How far apart a compressed schedule keeps its extra resets: the reset interval, and never
/// less than [`MIN_RESET_SPACING`].
fn reset_spacing(c: &TrainConfig) -> usize {
    c.densify.opacity_reset_interval.max(MIN_RESET_SPACING)
}

/// Moves every boundary by `to / from`: the same recipe over a run of `to` steps instead of
/// `from` (`--iterations`, `--set schedule.iterations=…`). When the run gets shorter, extra
/// resets that come closer than the reset interval (at least [`MIN_RESET_SPACING`]) are
/// dropped ([`thin_resets`]).
pub fn rescale(c: &mut TrainConfig, from: usize, to: usize) {
    if from == to {
        return;
    }
    for mut boundary in boundaries(c) {
        scale_slot(&mut boundary.slot, boundary.role, from, to);
    }
    if to < from {
        let spacing = reset_spacing(c);
        thin_resets(&mut c.robust_densify.extra_resets, spacing);
    }
}

/// The first boundary of this method that its run never reaches, as a message naming the key;
/// `Ok` when every stage of the method happens.
pub fn check(c: &TrainConfig) -> Result<(), String> {
    let run = c.iteration_cap();
    let method = c.stages.method;
    // A window `start < it < stop` with nothing inside it is switched off on purpose (e.g.
    // `densify.stop = 0`), not skipped: only an open window's start must fall inside the run.
    let growth_off = |start: usize, stop: usize| stop <= start + 1;
    let vanilla_off = growth_off(c.densify.start, c.densify.stop);
    let robust_off = growth_off(c.robust_densify.start, c.robust_densify.stop);
    let mut copy = c.clone();
    for boundary in boundaries(&mut copy) {
        if !boundary.users.include(method) || boundary.role == Role::Length {
            continue;
        }
        if (boundary.key.starts_with("densify.") && vanilla_off)
            || (boundary.key.starts_with("robust_densify.") && robust_off)
        {
            continue;
        }
        let values: Vec<(usize, Role)> = match &boundary.slot {
            Slot::Step(v) => vec![(**v, boundary.role)],
            Slot::Window(w) => vec![(w[0], Role::Start), (w[1], Role::End)],
            Slot::Steps(list) => list.iter().map(|v| (*v, Role::Start)).collect(),
            Slot::Span(_) => Vec::new(),
        };
        for (value, role) in values {
            let past = match role {
                Role::Start => value >= run,
                Role::End => value > run,
                Role::Length => false,
            };
            if past {
                let what = if role == Role::Start {
                    "starts at or after"
                } else {
                    "ends after"
                };
                return Err(format!(
                    "`{}` = {value} {what} the run's last step ({run}: `schedule.iterations`, \
                     or `sizing.iteration_cap` when automatic), so the `{}` method would skip it; \
                     lower it, or leave it out of the preset to get it at the same fraction of \
                     the run as in the CPU schedule",
                    boundary.key,
                    format!("{method:?}").to_lowercase(),
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unset_boundaries_take_the_cpu_schedules_fractions() {
        let mut c = TrainConfig::default();
        c.schedule.iterations = 1000.into();
        fill_unset(&mut c, |key| key == "stages.harmonize_at");
        assert_eq!(c.stages.harmonize_at, 1000, "a given key is kept");
        assert_eq!(c.stages.mask_start, 17);
        assert_eq!(c.robust_densify.start, 333);
        assert_eq!(c.robust_densify.stop, 667);
        assert_eq!(c.robust_densify.fine_window, [333, 500]);
        // [333, 367, 400, 433, 467, 900] scaled, thinned to the reset interval (300 → 100).
        assert_eq!(c.robust_densify.extra_resets, vec![333, 433, 900]);
        assert!((c.stages.prior_decay - 66.666_67).abs() < 1e-3);
        assert_eq!(c.densify.stop, 500);
    }

    #[test]
    fn a_length_compressed_to_a_few_steps_stays_at_least_one_step() {
        let mut c = TrainConfig::default();
        let warmup = c.harmonize.warmup;
        assert!(warmup > 0);
        // 3 000 → 2 steps: the warm-up would round to 0, which validation refuses.
        rescale(&mut c, REFERENCE_RUN, 2);
        assert_eq!(c.harmonize.warmup, 1);
        let mut off = TrainConfig::default();
        off.stages.mlp_pause_after_reset = 0;
        rescale(&mut off, REFERENCE_RUN, 2);
        assert_eq!(off.stages.mlp_pause_after_reset, 0, "a length of 0 stays 0");
    }

    #[test]
    fn compressed_resets_keep_the_reset_interval_apart() {
        let mut resets = vec![333, 367, 400, 433, 467, 900];
        thin_resets(&mut resets, 300);
        assert_eq!(resets, vec![333, 900]);
        let mut c = TrainConfig::default();
        c.schedule.iterations = 1000.into();
        c.densify.opacity_reset_interval = 300;
        fill_unset(&mut c, |key| key == "densify.opacity_reset_interval");
        assert_eq!(c.robust_densify.extra_resets, vec![333, 900]);
        let mut given = TrainConfig::default();
        given.schedule.iterations = 1000.into();
        given.robust_densify.extra_resets = vec![10, 20];
        fill_unset(&mut given, |key| key == "robust_densify.extra_resets");
        assert_eq!(
            given.robust_densify.extra_resets,
            vec![10, 20],
            "a preset's own list is kept"
        );
    }

    #[test]
    fn a_longer_run_keeps_every_reset() {
        let mut c = TrainConfig::default();
        c.schedule.iterations = 30000.into();
        c.densify.opacity_reset_interval = 3000;
        fill_unset(&mut c, |key| key == "densify.opacity_reset_interval");
        assert_eq!(
            c.robust_densify.extra_resets,
            vec![10000, 11000, 12000, 13000, 14000, 27000],
            "the paper schedule's resets 1 000 apart"
        );
    }

    #[test]
    fn the_reference_length_changes_nothing() {
        let mut c = TrainConfig::default();
        fill_unset(&mut c, |_| false);
        assert_eq!(c, TrainConfig::default());
    }

    #[test]
    fn rescaling_moves_every_boundary_and_check_names_the_key_a_run_never_reaches() {
        let mut c = TrainConfig::default();
        c.stages.method = Method::Prisplat;
        assert!(check(&c).is_ok(), "{:?}", check(&c));
        c.schedule.iterations = 300.into();
        let err = check(&c).unwrap_err();
        assert!(
            err.contains("`densify.start`") || err.contains("`stages."),
            "{err}"
        );
        rescale(&mut c, 3000, 300);
        assert!(check(&c).is_ok(), "{:?}", check(&c));
        assert_eq!(c.stages.harmonize_at, 100);
        assert_eq!(c.robust_densify.start, 100);
        c.stages.harmonize_at = 300;
        let err = check(&c).unwrap_err();
        assert!(err.contains("`stages.harmonize_at` = 300"), "{err}");
    }

    #[test]
    fn a_switched_off_growth_window_is_not_an_error() {
        let mut c = TrainConfig::default();
        c.schedule.iterations = 100.into();
        c.densify.start = 500;
        c.densify.stop = 0;
        assert!(check(&c).is_ok(), "{:?}", check(&c));
        c.densify.stop = 600;
        assert!(check(&c).unwrap_err().contains("`densify.start`"));
    }
}
