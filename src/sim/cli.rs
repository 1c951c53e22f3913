//! `swarmcore` subcommands of this module (argument structs and entry points).

/// Arguments of `swarmcore sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {}

/// Entry point of `swarmcore sim`.
pub fn sim(args: SimArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore sim` is not implemented yet")
}

/// Arguments of `swarmcore experiments`.
#[derive(Debug, clap::Args)]
pub struct ExperimentsArgs {}

/// Entry point of `swarmcore experiments`.
pub fn experiments(args: ExperimentsArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore experiments` is not implemented yet")
}

/// Arguments of `swarmcore check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {}

/// Entry point of `swarmcore check`.
pub fn check(args: CheckArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore check` is not implemented yet")
}
