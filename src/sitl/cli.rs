//! `swarmcore` subcommands of this module (argument structs and entry points).

/// Arguments of `swarmcore sitl`.
#[derive(Debug, clap::Args)]
pub struct SitlArgs {}

/// Entry point of `swarmcore sitl`.
pub fn sitl(args: SitlArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore sitl` is not implemented yet")
}
