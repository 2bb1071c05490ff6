//! Fine-tuning the harmonizer on the scene it fills, at the harmonisation event (issue 42 §2;
//! LaCT is a test-time-training model, and this is its slow-weight form). Before the real
//! fill, the geometry harmonizer trains `harmonize.tune_steps` steps on the event's own groups
//! (each harmonised target with the supports the event chose for it, at the harmonizer's S, with
//! the event's renders of colour and depth): a random mask ([`random_static_mask`], as in
//! offline training) is laid over the target's pixels that the frozen mask calls static, the
//! model fills it, and the loss compares the fill with the photo *only on those static pixels*,
//! whose truth is known. The distractor pixels (frozen mask 0) are hidden from the model's input
//! and carry no loss weight, so they are never read as truth.
//!
//! Zero steps leaves the offline model untouched.

use crate::camera::Camera;
use crate::harmonizer::masks::random_static_mask;
use crate::harmonizer::warp::GeometryView;
use crate::harmonizer::{GeometryInput, Harmonizer};
use anyhow::Result;
use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// Random masks drawn for one step before it gives up on a group whose static pixels none of
/// them cover (tiny or almost fully masked targets).
const MASK_DRAWS: usize = 8;

/// Adam's second-moment decay of the fine-tuning (the offline training's, `harmonizer::train`).
const BETA_2: f32 = 0.95;

/// Gradient-norm clip of the fine-tuning (the offline presets' `grad_clip`).
const GRAD_CLIP: f32 = 1.0;

/// One view at the harmonizer's S×S.
#[derive(Clone)]
pub struct SquareView {
    /// Its camera scaled to S×S.
    pub camera: Camera,
    /// `[S·S·3]` photo in [0,1].
    pub rgb: Vec<f32>,
    /// `[S·S]` eroded frozen mask (1 = static).
    pub mask: Vec<f32>,
}

/// The event's render of one view at S×S.
#[derive(Clone)]
pub struct SquareRender {
    /// `[S·S·3]` colour.
    pub rgb: Vec<f32>,
    /// `[S·S]` depth.
    pub depth: Vec<f32>,
    /// `[S·S]` opacity.
    pub alpha: Vec<f32>,
}

/// A target and its supports as the event fills it: `squares[0]` / `renders[0]` the target.
#[derive(Clone)]
pub struct GroupInputs {
    /// The target then its supports.
    pub squares: Vec<SquareView>,
    /// Their renders, same order.
    pub renders: Vec<SquareRender>,
}

impl GroupInputs {
    /// The geometry input of member 0 with `target_mask` (`[S·S]`, 1 = visible) as its static
    /// mask; the supports keep their frozen masks.
    pub fn input(&self, target_mask: &[f32]) -> Result<GeometryInput> {
        self.input_with_render(target_mask, &self.renders[0].rgb)
    }

    /// [`Self::input`] with `render_rgb` (`[S·S·3]`) as the target's render.
    pub fn input_with_render(
        &self,
        target_mask: &[f32],
        render_rgb: &[f32],
    ) -> Result<GeometryInput> {
        let names: Vec<String> = (0..self.squares.len())
            .map(|k| format!("view {k} of the group"))
            .collect();
        let supports: Vec<GeometryView> = (1..self.squares.len())
            .map(|k| self.view(k, &names[k], &self.squares[k].mask))
            .collect();
        let target = self.view(0, &names[0], target_mask);
        GeometryInput::build(&target, render_rgb, &supports)
    }

    /// Member `k` as the warps read it, with `mask` as its static mask.
    fn view<'a>(&'a self, k: usize, name: &'a str, mask: &'a [f32]) -> GeometryView<'a> {
        GeometryView {
            name,
            camera: &self.squares[k].camera,
            rgb: &self.squares[k].rgb,
            depth: &self.renders[k].depth,
            static_mask: mask,
        }
    }
}

/// How the event fine-tunes (from `[harmonize]`).
#[derive(Clone, Debug)]
pub struct TuneSettings {
    /// Optimisation steps (0: the offline model as it is).
    pub steps: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// Weight of the loss inside the random mask beside the loss over every known pixel.
    pub masked_weight: f32,
    /// Seed of the random masks.
    pub seed: u64,
    /// Replace the target's render inside each random mask ([`TuneExample::new`]).
    pub withhold_render: bool,
}

/// What a fine-tuning did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TuneReport {
    /// Steps taken.
    pub steps: usize,
    /// Groups it trained on.
    pub groups: usize,
    /// Mean loss of its first tenth of the steps (at least one).
    pub first_loss: f32,
    /// Mean loss of its last tenth.
    pub last_loss: f32,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// One fine-tuning example: the input with a random mask over the target's static pixels, the
/// photo, and the pixels whose truth is known.
pub struct TuneExample {
    /// What the model sees (the frozen mask's distractor pixels hidden as in the real fill,
    /// and the random mask's).
    pub input: GeometryInput,
    /// `[S·S·3]` the target's photo.
    pub truth: Vec<f32>,
    /// `[S·S]` 1 on the target's static pixels (frozen mask 1): the only pixels the loss reads.
    pub known: Vec<f32>,
    /// `[S·S]` 1 on the static pixels the random mask hid: what the model had to fill.
    pub hidden_known: Vec<f32>,
}

impl TuneExample {
    /// The example of `group` with random static mask `random` (`[S·S]`, 1 = visible);
    /// `None` when the random mask hides none of the target's static pixels. With
    /// `withhold_render` the target's render inside the random mask is replaced by the mean
    /// colour of the render's visible pixels: the Gaussians were fitted to the pixels a
    /// fine-tuning hides, so their render there is nearly the photo, which a real distractor
    /// region's render is not.
    pub fn new(group: &GroupInputs, random: &[f32], withhold_render: bool) -> Result<Option<Self>> {
        let target = &group.squares[0];
        let known: Vec<f32> = target
            .mask
            .iter()
            .map(|&m| if m >= 0.5 { 1.0 } else { 0.0 })
            .collect();
        let hidden_known: Vec<f32> = known
            .iter()
            .zip(random)
            .map(|(&k, &r)| if r < 0.5 { k } else { 0.0 })
            .collect();
        if hidden_known.iter().all(|&h| h == 0.0) {
            return Ok(None);
        }
        let visible: Vec<f32> = known.iter().zip(random).map(|(&k, &r)| k * r).collect();
        let render = &group.renders[0].rgb;
        let input = if withhold_render {
            group.input_with_render(&visible, &withheld(render, random))?
        } else {
            group.input(&visible)?
        };
        Ok(Some(Self {
            input,
            truth: target.rgb.clone(),
            known,
            hidden_known,
        }))
    }

    /// The loss of `prediction` (`[S,S,3]`): the mean squared error over the known pixels plus
    /// `masked_weight` × that over the known pixels the random mask hid (the offline
    /// training's form, restricted to pixels with a known truth).
    pub fn loss(&self, prediction: Tensor<3>, masked_weight: f32, device: &Device) -> Tensor<1> {
        let [s, _, _] = prediction.dims();
        let truth = Tensor::<3>::from_data(TensorData::new(self.truth.clone(), [s, s, 3]), device);
        let weights =
            |w: &[f32]| Tensor::<3>::from_data(TensorData::new(w.to_vec(), [s, s, 1]), device);
        let squared = (prediction - truth).powi_scalar(2);
        let mean_over = |w: &[f32]| {
            let count = w.iter().sum::<f32>().max(1.0);
            (squared.clone() * weights(w)).sum().div_scalar(3.0 * count)
        };
        mean_over(&self.known) + mean_over(&self.hidden_known).mul_scalar(masked_weight)
    }
}

/// `render` (`[S·S·3]`) with the pixels `random` hides (`< 0.5`) set to the mean colour of the
/// others.
fn withheld(render: &[f32], random: &[f32]) -> Vec<f32> {
    let mut mean = [0.0f64; 3];
    let mut count = 0usize;
    for (p, &r) in random.iter().enumerate() {
        if r >= 0.5 {
            count += 1;
            for c in 0..3 {
                mean[c] += f64::from(render[p * 3 + c]);
            }
        }
    }
    let mean = mean.map(|m| (m / count.max(1) as f64) as f32);
    let mut out = render.to_vec();
    for (p, &r) in random.iter().enumerate() {
        if r < 0.5 {
            out[p * 3..p * 3 + 3].copy_from_slice(&mean);
        }
    }
    out
}

/// Fine-tunes `model` (trainable, on the autodiff `device`) on `groups` for `settings.steps`
/// steps; returns the model without gradients for the fill, and what it did. The groups are
/// taken in turn; each step draws a random mask (a function of the seed and the step).
pub fn tune(
    mut model: Harmonizer,
    device: &Device,
    groups: &[GroupInputs],
    settings: &TuneSettings,
) -> Result<(Harmonizer, TuneReport)> {
    let started = std::time::Instant::now();
    let mut optimizer = AdamWConfig::new()
        .with_beta_2(BETA_2)
        .with_weight_decay(0.0)
        .with_grad_clipping(Some(burn::grad_clipping::GradientClippingConfig::Norm(
            GRAD_CLIP,
        )))
        .init();
    let mut losses = Vec::with_capacity(settings.steps);
    let size = model.image_size();
    for step in 0..settings.steps {
        if groups.is_empty() {
            break;
        }
        let mut rng = StdRng::seed_from_u64(
            settings.seed ^ (step as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let group = &groups[step % groups.len()];
        let mut example = None;
        for _ in 0..MASK_DRAWS {
            let random = random_static_mask(size, &mut rng);
            example = TuneExample::new(group, &random, settings.withhold_render)?;
            if example.is_some() {
                break;
            }
        }
        let Some(example) = example else {
            continue;
        };
        let prediction = model.forward_geometry(&example.input, device)?;
        let loss = example.loss(prediction, settings.masked_weight, device);
        losses.push(crate::host::to_host(loss.clone(), "the fine-tuning loss")?[0]);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optimizer.step(settings.lr, model, grads);
    }
    let tenth = (losses.len() / 10).max(1);
    let mean = |values: &[f32]| values.iter().fold(0.0, |a, b| a + b) / values.len().max(1) as f32;
    let report = TuneReport {
        steps: losses.len(),
        groups: groups.len(),
        first_loss: mean(&losses[..tenth.min(losses.len())]),
        last_loss: mean(&losses[losses.len().saturating_sub(tenth)..]),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((model.valid(), report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::harmonizer::HarmonizerConfig;

    /// Side of the test's squares (the tiny harmonizer's S).
    const S: usize = 32;

    /// A target and two supports looking at the origin from 3 units, depth 3 everywhere,
    /// pseudo-random photos; the target's left quarter is a distractor (frozen mask 0).
    fn group() -> GroupInputs {
        let n = S * S;
        let square = |k: usize| {
            let camera = crate::synthetic::look_at(
                glam::Vec3::new(0.2 * k as f32, 0.0, -3.0),
                glam::Vec3::ZERO,
                S as u32,
                S as u32,
                S as f32,
            );
            let mask = (0..n)
                .map(|p| if k == 0 && p % S < S / 4 { 0.0 } else { 1.0 })
                .collect();
            SquareView {
                camera,
                rgb: crate::synthetic::noise(3 * n, k as u64 + 1),
                mask,
            }
        };
        let render = |k: usize| SquareRender {
            rgb: crate::synthetic::noise(3 * n, k as u64 + 11),
            depth: vec![3.0; n],
            alpha: vec![1.0; n],
        };
        GroupInputs {
            squares: (0..3).map(square).collect(),
            renders: (0..3).map(render).collect(),
        }
    }

    /// A random static mask hiding the middle third of the rows (1 = visible).
    fn band() -> Vec<f32> {
        (0..S * S)
            .map(|p| {
                let y = p / S;
                if (S / 3..2 * S / 3).contains(&y) {
                    0.0
                } else {
                    1.0
                }
            })
            .collect()
    }

    fn tiny_model(device: &Device) -> Harmonizer {
        let config = HarmonizerConfig {
            dim: 32,
            layers: 1,
            attention_head_dim: 16,
            image_size: S,
            geometry: true,
            ..HarmonizerConfig::small_cpu()
        };
        Harmonizer::new(&config, device).unwrap()
    }

    #[test]
    fn the_fine_tuning_never_reads_a_distractor_pixel_as_truth() {
        let device = crate::device::cpu_device();
        let plain = group();
        let mut repainted = plain.clone();
        for (p, &m) in plain.squares[0].mask.iter().enumerate() {
            if m < 0.5 {
                repainted.squares[0].rgb[p * 3..p * 3 + 3].copy_from_slice(&[1.0, 0.0, 1.0]);
            }
        }
        let a = TuneExample::new(&plain, &band(), false)
            .unwrap()
            .expect("hides static pixels");
        let b = TuneExample::new(&repainted, &band(), false)
            .unwrap()
            .unwrap();
        for (p, &m) in plain.squares[0].mask.iter().enumerate() {
            if m < 0.5 {
                assert_eq!(a.known[p], 0.0, "pixel {p} is a distractor");
                assert_eq!(a.hidden_known[p], 0.0);
                assert_eq!(a.input.target_static[p], 0.0, "hidden from the model");
            }
            assert!(a.hidden_known[p] <= a.known[p]);
        }
        assert!(a.hidden_known.iter().sum::<f32>() > 0.0);
        assert_eq!(
            a.input.target_rgb, b.input.target_rgb,
            "the input ignores them"
        );
        let prediction = |seed| {
            Tensor::<3>::from_data(
                TensorData::new(crate::synthetic::noise(3 * S * S, seed), [S, S, 3]),
                &device,
            )
        };
        let loss = |e: &TuneExample| {
            crate::host::to_host(e.loss(prediction(7), 1.0, &device), "loss").unwrap()[0]
        };
        assert_eq!(loss(&a), loss(&b), "the loss ignores them");
        // The loss does read the static pixels the random mask hid.
        let mut moved = plain.clone();
        let hidden = a.hidden_known.iter().position(|&h| h > 0.0).unwrap();
        moved.squares[0].rgb[hidden * 3] += 0.5;
        let c = TuneExample::new(&moved, &band(), false).unwrap().unwrap();
        assert_ne!(loss(&a), loss(&c));
        // With the render withheld the model cannot read the render where it must fill.
        let mut rerendered = plain.clone();
        for (p, &r) in band().iter().enumerate() {
            if r < 0.5 {
                rerendered.renders[0].rgb[p * 3..p * 3 + 3].copy_from_slice(&[0.0, 1.0, 0.0]);
            }
        }
        let w = TuneExample::new(&plain, &band(), true).unwrap().unwrap();
        let v = TuneExample::new(&rerendered, &band(), true)
            .unwrap()
            .unwrap();
        assert_eq!(w.input.render_rgb, v.input.render_rgb);
        assert_ne!(
            w.input.render_rgb, a.input.render_rgb,
            "the render is withheld"
        );
        // A random mask over distractor pixels only hides nothing whose truth is known.
        let over_distractor: Vec<f32> = plain.squares[0].mask.clone();
        assert!(
            TuneExample::new(&plain, &over_distractor, false)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn zero_fine_tuning_steps_leave_the_offline_model_and_some_steps_lower_the_loss() {
        let device = crate::device::cpu_device();
        let ad = device.clone().autodiff();
        let offline = tiny_model(&ad);
        let reference = offline.valid();
        let groups = vec![group()];
        let input = groups[0].input(&groups[0].squares[0].mask).unwrap();
        let fill = |m: &Harmonizer| {
            crate::host::to_host(m.forward_geometry(&input, &device).unwrap(), "fill").unwrap()
        };
        let settings = |steps| TuneSettings {
            steps,
            lr: 1e-3,
            masked_weight: 1.0,
            seed: 0,
            withhold_render: true,
        };
        let (same, report) = tune(offline.clone(), &ad, &groups, &settings(0)).unwrap();
        assert_eq!(report.steps, 0);
        assert_eq!(
            fill(&same),
            fill(&reference),
            "zero steps: the offline model"
        );
        let (tuned, report) = tune(offline, &ad, &groups, &settings(40)).unwrap();
        eprintln!("{report:?}");
        assert_eq!(report.steps, 40);
        assert!(
            report.last_loss < report.first_loss,
            "fine-tuning on one scene lowers its loss: {report:?}"
        );
        assert_ne!(fill(&tuned), fill(&reference));
    }
}
