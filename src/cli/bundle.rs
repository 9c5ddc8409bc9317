//! `lps init` and `lps inspect`: write an untrained bundle, describe one.

use anyhow::Context;
use anyhow::Result;
use lps::bundle::Bundle;
use lps::config::BundleConfig;
use lps::config::Preset;
use lps::model::MODULES;
use lps::model::parameter_counts;
use std::path::PathBuf;
use tch::Device;

#[derive(Debug, clap::Args)]
pub struct InitArgs {
    /// Model sizes.
    #[arg(long, value_enum, default_value = "small")]
    pub preset: Preset,
    /// Dimensions of one action of the target robot (robosuite OSC_POSE + gripper: 7).
    #[arg(long)]
    pub action_dim: usize,
    /// Camera names, in the order the encoder sees them (repeat the flag for several).
    #[arg(long = "camera", required = true)]
    pub cameras: Vec<String>,
    /// Resize every camera to this square size instead of the preset's.
    #[arg(long)]
    pub image_size: Option<i64>,
    /// Plan horizon the bundle is meant for.
    #[arg(long, default_value_t = 16)]
    pub horizon: usize,
    /// Discount applied backwards over a plan's state values (1 = plain mean).
    #[arg(long, default_value_t = 0.9)]
    pub plan_discount: f64,
    /// Seed of the random weights.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Proprioception the model reads, `KEY:DIM` (repeat in order); untrained, so its
    /// normalization is the identity.
    #[arg(long = "proprio")]
    pub proprio: Vec<super::train::ProprioKey>,
    /// Output directory (created; existing bundle files are replaced).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn init(args: InitArgs) -> Result<()> {
    let mut sizes = args.preset.config();
    if let Some(size) = args.image_size {
        sizes.image_size = size;
    }
    let mut config =
        BundleConfig::untrained(args.preset, sizes, args.cameras, args.action_dim, args.seed);
    config.horizon = args.horizon;
    config.max_horizon = config.max_horizon.max(args.horizon);
    config.plan_discount = args.plan_discount;
    config.proprio = super::train::proprio_of(&args.proprio);
    let bundle = Bundle::untrained(config, args.seed, Device::Cpu)?;
    bundle
        .save(&args.out)
        .with_context(|| format!("writing the bundle to {}", args.out.display()))?;
    let (_, total) = parameter_counts(&bundle.vs);
    println!(
        "wrote an UNTRAINED {} bundle ({:.2}M parameters) to {}",
        args.preset.name(),
        total as f64 / 1e6,
        args.out.display()
    );
    Ok(())
}

pub fn inspect(dir: PathBuf) -> Result<()> {
    let bundle = Bundle::load(&dir, Device::Cpu)?;
    let c = &bundle.config;
    println!("bundle          {}", dir.display());
    println!("format version  {}", c.format_version);
    println!("preset          {}", c.preset.name());
    match &c.training {
        lps::config::Training::Untrained { seed } => println!(
            "training        UNTRAINED (random weights, seed {seed}): scores are meaningless"
        ),
        lps::config::Training::Trained { phases } => println!(
            "training        trained: {}",
            serde_json::to_string(phases)?
        ),
    }
    println!("cameras         {}", c.cameras.join(", "));
    println!("image size      {0}x{0}", c.model.image_size);
    println!("action dim      {}", c.action_dim);
    println!("horizon         {} (max {})", c.horizon, c.max_horizon);
    println!("plan discount   {}", c.plan_discount);
    println!("context         {} frame(s)", c.context);
    if let Some(proprio) = &c.proprio {
        println!("proprio         {}", proprio.layout());
    }
    if let Some(targets) = &c.targets {
        println!("targets         {} (training only)", targets.layout());
    }
    println!(
        "imagination     {}",
        c.imagination.map_or("mode (unrecorded)", |i| i.name())
    );
    println!(
        "data bank       {}",
        if dir.join(lps::bundle::DATA_BANK_FILE).is_file() {
            lps::bundle::DATA_BANK_FILE
        } else {
            "none"
        }
    );
    println!(
        "action prior    {}",
        c.action_prior_weight.map_or("off".to_string(), |w| format!(
            "weight {w} (served unless --action-prior-weight says otherwise)"
        ))
    );
    println!(
        "consensus prior {}",
        c.consensus_weight.map_or("off".to_string(), |w| format!(
            "weight {w} (served unless --consensus-weight says otherwise)"
        ))
    );
    println!(
        "elite pick      {}",
        c.elite
            .map_or("off (the best-scoring plan)".to_string(), |k| format!(
                "the most typical of the {k} best (served unless --elite says otherwise)"
            ))
    );
    println!("sizes           {}", serde_json::to_string(&c.model)?);
    println!(
        "normalization   {} (normalized = (raw - shift) / scale)",
        c.normalization.method
    );
    println!("  shift         {:?}", c.normalization.shift);
    println!("  scale         {:?}", c.normalization.scale);
    let (counts, total) = parameter_counts(&bundle.vs);
    println!("parameters");
    for module in MODULES {
        println!(
            "  {module:<14}{:>12}",
            counts.get(module).copied().unwrap_or(0)
        );
    }
    println!("  {:<14}{total:>12}  ({:.2}M)", "total", total as f64 / 1e6);
    Ok(())
}
