//! `swarmcore` subcommands of this module (argument structs and entry points).

/// Arguments of `swarmcore report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {}

/// Entry point of `swarmcore report`.
pub fn report(args: ReportArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore report` is not implemented yet")
}
