//! `lps data-bank`: the imagined states of a bundle's training data, stored in the bundle so
//! answers carry each plan's similarity to the data (`lps::train::bank`).

use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct DataBankArgs {
    /// The bundle (the bank is written into it as `data_bank.safetensors`).
    #[arg(long)]
    pub model: PathBuf,
    /// The data it was trained on (robomimic .hdf5 with actions; repeat for several).
    #[arg(long, required = true)]
    pub data: Vec<lps::data::source::SourceSpec>,
    /// Entries: windows of the data, each imagined from its first frame.
    #[arg(long, default_value_t = 1024)]
    pub entries: usize,
    /// Steps imagined from each window's first frame under the recorded actions (the served
    /// plans' horizon).
    #[arg(long, default_value_t = 16)]
    pub horizon: usize,
    /// Seed of the window draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Record the action prior's weight in the bundle's config.json (`action_prior_weight`):
    /// `lps serve` then subtracts `W * action distance` from every plan's score unless told
    /// otherwise. 0 records it off.
    #[arg(long)]
    pub action_prior_weight: Option<f32>,
    /// libtorch threads.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    pub threads: i32,
}

pub fn data_bank(args: DataBankArgs) -> Result<()> {
    tch::set_num_threads(args.threads.max(1));
    let entries = lps::train::bank::build(&lps::train::bank::BankOptions {
        model: args.model.clone(),
        data: args.data,
        entries: args.entries,
        horizon: args.horizon,
        seed: args.seed,
    })?;
    println!(
        "wrote {entries} imagined states and their action chunks ({} steps each) to {}",
        args.horizon,
        args.model.join(lps::bundle::DATA_BANK_FILE).display()
    );
    if let Some(weight) = args.action_prior_weight {
        let mut config = lps::bundle::read_config(&args.model)?;
        config.action_prior_weight = (weight != 0.0).then_some(weight);
        lps::bundle::write_config(&args.model, &config)?;
        println!(
            "recorded action_prior_weight {weight} in {}",
            args.model.join(lps::bundle::CONFIG_FILE).display()
        );
    }
    Ok(())
}
