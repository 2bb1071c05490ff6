//! The log lines of the sizing's decisions in a step (growth frozen, shrink trials, the
//! schedule's end, SH band checks).

use crate::train::{StepResult, Trainer};

/// Log lines of the sizing decisions `step` took (growth frozen, schedule end decided, SH
/// band checked).
pub(super) fn sizing_log(trainer: &Trainer, step: &StepResult) -> Vec<String> {
    let mut lines = Vec::new();
    let s = &trainer.sizing;
    if let Some(m) = &step.measurement {
        // After a rewind the steps up to the decision run again: their measurements do not
        // decide again, and the log does not repeat the decision.
        let replayed = step.rewound_to.is_none()
            && s.growth_stop
                .as_ref()
                .is_some_and(|g| g.rewound_steps > 0 && m.iteration <= g.iteration);
        let score = s
            .growth_gains
            .last()
            .filter(|(at, _)| *at == m.iteration && !replayed)
            .map_or(String::new(), |(_, g)| {
                format!(", growth scored {g:+.4} dB per 1 000 added")
            });
        let read_on = match m.static_share {
            Some(share) if !m.evidence(&trainer.config.sizing) => format!(
                "validation views' static pixels (smallest share {:.0} % < {:.0} %: no evidence, not scored)",
                100.0 * share,
                100.0 * trainer.config.sizing.min_static_share
            ),
            Some(share) => format!(
                "validation views' static pixels (smallest share {:.0} %)",
                100.0 * share
            ),
            None => "check views".into(),
        };
        lines.push(format!(
            "sizing: {read_on} {:.2} dB at iteration {} with {} Gaussians{}{score}",
            m.psnr,
            m.iteration,
            m.gaussians,
            if m.recovering {
                " (recovering from a reset: not scored)"
            } else {
                ""
            }
        ));
        if s.unscorable_holds.last() == Some(&m.iteration) && !replayed {
            let w = trainer.config.sizing.window;
            lines.push(format!(
                "sizing: growth waits: no hold window beside {}–{} resets as it would, so its \
                 growth could not be scored; the count holds",
                m.iteration,
                m.iteration + w
            ));
        }
        if let Some(g) = s
            .growth_stop
            .as_ref()
            .filter(|g| g.iteration == m.iteration && !replayed)
        {
            lines.push(format!(
                "sizing: growth stops at {} Gaussians (iteration {}: {:.4} dB per 1 000 added, threshold {}); {}",
                g.gaussians,
                g.iteration,
                g.gain_db_per_1k,
                trainer.config.sizing.min_gain_db_per_1k,
                g.removal.clone().unwrap_or_else(|| "nothing to remove".into())
            ));
        }
        // A decision that shrinks starts the next trial at the same measurement: the last two
        // trials may both have news.
        let recent = s.shrink_trials.len().saturating_sub(2);
        for t in &s.shrink_trials[recent..] {
            lines.extend(shrink_trial_log(trainer, step, m, t));
        }
        if let Some(stop) = s.stop.as_ref().filter(|d| d.iteration == m.iteration) {
            lines.push(format!(
                "sizing: training ends at iteration {}: {}",
                stop.end, stop.reason
            ));
        }
    }
    if let Some(c) = &step.band_check {
        lines.push(format!(
            "sizing: SH band {} {} ({:+.3} dB on the check views, threshold {})",
            c.band,
            if c.raised {
                "pays: the next band may rise"
            } else {
                "does not pay yet: the degree waits"
            },
            c.gain_db,
            trainer.config.sizing.sh_min_gain_db
        ));
    }
    lines
}

/// The log lines of a shrink trial at measurement `m` (`sizing.shrink_trials`): its start, the
/// switch of branches, its decision.
fn shrink_trial_log(
    trainer: &Trainer,
    step: &StepResult,
    m: &crate::train::sizing::Measurement,
    t: &crate::train::sizing::ShrinkTrial,
) -> Option<String> {
    use crate::train::sizing::TrialOutcome;
    let end = t.iteration + t.steps;
    match t.outcome {
        TrialOutcome::Running if step.rewound_to == Some(t.iteration) => Some(format!(
            "sizing: shrink trial: the {} Gaussians reached {:.2} dB at iteration {end}; the whole \
             model ({}) trains {}–{end} again",
            t.shrunk_to, m.psnr, t.gaussians, t.iteration
        )),
        TrialOutcome::Running if m.iteration == t.iteration => Some(format!(
            "sizing: shrink trial from iteration {}: {} → {} Gaussians (lowest blend weight \
             first), then the whole model, each {} steps",
            t.iteration, t.gaussians, t.shrunk_to, t.steps
        )),
        TrialOutcome::Shrunk | TrialOutcome::Kept if m.iteration == end => Some(format!(
            "sizing: shrink trial: whole {:.2} dB, shrunk {:.2} dB: the {} removed paid {:+.4} dB \
             per 1 000 (threshold {}): the {} model goes on",
            t.full_psnr.unwrap_or(f64::NAN),
            t.shrunk_psnr.unwrap_or(f64::NAN),
            t.gaussians.saturating_sub(t.shrunk_to),
            t.gain_db_per_1k.unwrap_or(f64::NAN),
            trainer.config.sizing.min_gain_db_per_1k,
            if t.outcome == TrialOutcome::Shrunk {
                format!("shrunk {}", t.shrunk_to)
            } else {
                format!("whole {}", t.gaussians)
            }
        )),
        TrialOutcome::Abandoned if t.abandoned_at == Some(m.iteration) => Some(
            "sizing: shrink trial abandoned: the run resumed during it (its other branch was \
             in memory); the checkpoint's model goes on"
                .to_string(),
        ),
        _ => None,
    }
}
