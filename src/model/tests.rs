//! Shape tests of every forward path, on the `tiny` preset with two cameras.

use super::*;
use crate::config::{BundleConfig, Preset};
use tch::{Device, Kind, Tensor};

fn tiny(image_size: i64) -> (nn::VarStore, WorldModel, BundleConfig) {
    tch::manual_seed(0);
    let mut cfg = Preset::Tiny.config();
    cfg.image_size = image_size;
    let config = BundleConfig::untrained(
        Preset::Tiny,
        cfg,
        vec!["agentview".into(), "wrist".into()],
        7,
        0,
    );
    let vs = nn::VarStore::new(Device::Cpu);
    let model = WorldModel::new(&vs.root(), &config, Init::Random);
    (vs, model, config)
}

fn images(n: i64, size: i64) -> Vec<Tensor> {
    (0..2)
        .map(|_| Tensor::rand([n, 3, size, size], (Kind::Float, Device::Cpu)) - 0.5)
        .collect()
}

#[test]
fn encoder_posterior_prior_and_heads_have_the_documented_shapes() {
    for size in [16, 21, 32] {
        let (_vs, model, config) = tiny(size);
        let cfg = config.model;
        let n = 3;
        let embed = model.encoder.forward(&images(n, size), None);
        assert_eq!(embed.size(), vec![n, model.encoder.embed_size]);
        let start = model.rssm.initial(n);
        assert_eq!(start.deter.size(), vec![n, cfg.deter]);
        assert_eq!(start.stoch.size(), vec![n, cfg.stoch_flat()]);
        let action = Tensor::zeros([n, 7], (Kind::Float, Device::Cpu));
        let (post, prior) = model.rssm.obs_step(&start, &action, &embed, Draw::Sample);
        assert_eq!(
            model.rssm.probs(&post).size(),
            vec![n, cfg.stoch_groups, cfg.stoch_classes]
        );
        assert_eq!(prior.stoch.size(), post.stoch.size());
        // One-hot per group: each group's entries sum to 1.
        let per_group = post
            .stoch
            .reshape([n, cfg.stoch_groups, cfg.stoch_classes])
            .sum_dim_intlist(-1, false, Kind::Float);
        assert!((per_group - 1.0).abs().max().double_value(&[]) < 1e-6);
        let feat = post.feat();
        assert_eq!(feat.size(), vec![n, cfg.feat_size()]);
        let recon = model.decoder.forward(&feat);
        assert_eq!(recon.len(), 2);
        for image in &recon {
            assert_eq!(
                image.size(),
                vec![n, 3, size, size],
                "decoder must mirror the encoder at {size}"
            );
        }
        assert_eq!(model.reward.logits(&feat).size(), vec![n, cfg.twohot_bins]);
        assert_eq!(model.value.mean(&feat).size(), vec![n]);
        assert_eq!(model.cont.logits(&feat).size(), vec![n]);
        let flow = Tensor::randn([n, 4, size, size], (Kind::Float, Device::Cpu));
        let pseudo = model.flow_encoder.forward(&flow);
        assert_eq!(pseudo.size(), vec![n, 7]);
        assert!(pseudo.abs().max().double_value(&[]) < 1.0);
    }
}

#[test]
fn the_initial_state_is_the_same_for_every_row_and_mode_draws_are_deterministic() {
    let (_vs, model, _) = tiny(16);
    let start = model.rssm.initial(4);
    let first = start.deter.get(0);
    assert!((start.deter.get(3) - first).abs().max().double_value(&[]) == 0.0);
    let action = Tensor::rand([4, 7], (Kind::Float, Device::Cpu));
    let a = model.rssm.img_step(&start, &action, Draw::Mode);
    let b = model.rssm.img_step(&start, &action, Draw::Mode);
    assert!((a.feat() - b.feat()).abs().max().double_value(&[]) == 0.0);
}

#[test]
fn dreamer_init_zeroes_reward_and_value_outputs_and_the_target_copy_matches() {
    tch::manual_seed(3);
    let config = BundleConfig::untrained(
        Preset::Tiny,
        Preset::Tiny.config(),
        vec!["cam".into()],
        2,
        0,
    );
    let vs = nn::VarStore::new(Device::Cpu);
    let model = WorldModel::new(&vs.root(), &config, Init::Dreamer);
    let feat = Tensor::randn([5, config.model.feat_size()], (Kind::Float, Device::Cpu));
    // Zero logits give uniform bins, symmetric around 0: the mean is 0 up to rounding.
    assert!(model.value.mean(&feat).abs().max().double_value(&[]) < 1e-5);
    assert!(model.reward.mean(&feat).abs().max().double_value(&[]) < 1e-5);
    let feat_target = model.value_target.mean(&feat);
    assert!(
        feat_target.abs().max().double_value(&[]) > 1e-3,
        "the target starts random until synced"
    );
    sync_value_target(&vs);
    assert!(model.value_target.mean(&feat).abs().max().double_value(&[]) < 1e-5);
}

#[test]
fn parameter_counts_cover_every_module() {
    let (vs, _model, _) = tiny(16);
    let (counts, total) = parameter_counts(&vs);
    for module in MODULES {
        assert!(
            counts.get(module).copied().unwrap_or(0) > 0,
            "{module} has no parameters"
        );
    }
    assert_eq!(counts.len(), MODULES.len());
    assert_eq!(
        total,
        vs.variables()
            .values()
            .map(|t| t.numel() as i64)
            .sum::<i64>()
    );
}

/// Channels-last weights (the serving encoder on a CPU) give the same embedding as the
/// default layout, in f32 and bf16, for a batch of one and of three; the layout really changes.
#[test]
fn the_channels_last_encoder_gives_the_same_embedding() {
    for kind in [Kind::Float, Kind::BFloat16] {
        for n in [1, 3] {
            let (mut vs, mut model, _) = tiny(32);
            vs.set_kind(kind);
            let input: Vec<Tensor> = images(n, 32).iter().map(|t| t.to_kind(kind)).collect();
            let default = tch::no_grad(|| model.encoder.forward(&input, None)).to_kind(Kind::Float);
            model.encoder.use_channels_last();
            let conv = vs
                .variables()
                .into_iter()
                .find(|(name, t)| name.starts_with("encoder") && t.dim() == 4)
                .map(|(_, t)| t)
                .expect("a conv weight");
            assert_eq!(
                conv.stride()[1],
                1,
                "{kind:?}: the weights are channels-last"
            );
            let channels_last =
                tch::no_grad(|| model.encoder.forward(&input, None)).to_kind(Kind::Float);
            let scale = default.abs().max().double_value(&[]);
            let gap = (&default - &channels_last).abs().max().double_value(&[]);
            // bf16: a different summation order moves a value by a few of its 8-bit roundings.
            let bound = if kind == Kind::Float { 1e-5 } else { 5e-2 };
            assert!(
                gap <= bound * scale.max(1.0),
                "{kind:?}, n = {n}: max gap {gap} (largest value {scale})"
            );
        }
    }
}
