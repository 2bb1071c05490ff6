//! Where a training step's time goes: an opt-in, per-stage wall-clock profile of
//! [`super::Trainer::step`] (render, mask features, losses, backward, Adam, read-back, density
//! control, …).
//!
//! Enabled by `schedule.profile_steps = true`. Each mark then waits for
//! the device (`Device::sync`), so a stage is charged for the kernels it queued, not for the
//! ones a later read-back happens to wait on. The syncs cost a little and stop CubeCL from
//! overlapping stages, so a profiled step is slightly slower than a plain one: read the shares,
//! and time plain runs for totals. Disabled (the default), a mark is one branch.
//!
//! The summary gives each stage's **median** over the steps that ran it: the first call of a
//! kernel shape compiles and autotunes (8.5 s once for the mask MLP's matmuls, measured), which
//! would dominate a mean over a short run.

use burn::tensor::Device;
use std::time::Instant;

/// Seconds of every profiled step per stage, stages in first-seen order.
#[derive(Debug, Clone, Default)]
pub struct StepProfile {
    enabled: bool,
    stages: Vec<(&'static str, Vec<f64>)>,
    steps: usize,
    last: Option<Instant>,
}

impl StepProfile {
    /// A profile that records when `enabled`.
    pub fn new(enabled: bool) -> Self {
        Self {
            enabled,
            ..Self::default()
        }
    }

    /// Whether marks record anything.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Starts a step: waits for `device` so that earlier work is not charged to the first
    /// stage, then starts the clock.
    pub fn begin_step(&mut self, device: &Device) {
        if !self.enabled {
            return;
        }
        device.sync().expect("device sync for the step profile");
        self.steps += 1;
        self.last = Some(Instant::now());
    }

    /// Ends stage `label`: waits for `device` and charges the time since the previous mark.
    pub fn mark(&mut self, label: &'static str, device: &Device) {
        if !self.enabled {
            return;
        }
        device.sync().expect("device sync for the step profile");
        let now = Instant::now();
        let seconds = self
            .last
            .map_or(0.0, |t| now.duration_since(t).as_secs_f64());
        self.last = Some(now);
        match self.stages.iter_mut().find(|(l, _)| *l == label) {
            Some((_, samples)) => samples.push(seconds),
            None => self.stages.push((label, vec![seconds])),
        }
    }

    /// Profiled steps so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// `(stage, median seconds over the steps that ran it)`, in first-seen order.
    pub fn per_step(&self) -> Vec<(&'static str, f64)> {
        self.stages
            .iter()
            .map(|(l, samples)| {
                let mut v = samples.clone();
                v.sort_by(f64::total_cmp);
                (*l, v[v.len() / 2])
            })
            .collect()
    }

    /// One line per stage — mean seconds per step and share of the profiled time — or `None`
    /// when nothing was profiled.
    pub fn summary(&self) -> Option<String> {
        if self.steps == 0 {
            return None;
        }
        let rows = self.per_step();
        let total: f64 = rows.iter().map(|(_, s)| s).sum();
        let mut out = format!(
            "step profile over {} steps (medians; {:.3} s per step with a sync after each stage):\n",
            self.steps, total
        );
        for (label, s) in rows {
            out.push_str(&format!(
                "  {label:<28} {s:>8.4} s  {:>5.1} %\n",
                100.0 * s / total.max(f64::MIN_POSITIVE)
            ));
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_disabled_profile_records_nothing() {
        let device = crate::device::cpu_device();
        let mut p = StepProfile::new(false);
        p.begin_step(&device);
        p.mark("render", &device);
        assert_eq!(p.steps(), 0);
        assert!(p.summary().is_none());
    }

    #[test]
    fn stages_accumulate_in_first_seen_order() {
        let device = crate::device::cpu_device();
        let mut p = StepProfile::new(true);
        for _ in 0..2 {
            p.begin_step(&device);
            std::thread::sleep(std::time::Duration::from_millis(2));
            p.mark("render", &device);
            p.mark("backward", &device);
        }
        let rows = p.per_step();
        assert_eq!(p.steps(), 2);
        assert_eq!(
            rows.iter().map(|r| r.0).collect::<Vec<_>>(),
            ["render", "backward"]
        );
        assert!(rows[0].1 >= 0.002, "{rows:?}");
        assert!(p.summary().unwrap().contains("render"));
    }
}
