//! `swarmcore` subcommands of this module (argument structs and entry points).

/// Arguments of `swarmcore ctl`.
#[derive(Debug, clap::Args)]
pub struct CtlArgs {}

/// Entry point of `swarmcore ctl`.
pub fn ctl(args: CtlArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore ctl` is not implemented yet")
}
