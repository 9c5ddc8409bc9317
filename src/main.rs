//! The `lps` binary: everything lives in `cli`, one file per command group.

mod cli;

fn main() -> anyhow::Result<()> {
    cli::run()
}
