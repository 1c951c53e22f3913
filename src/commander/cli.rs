//! `swarmcore` subcommands of this module (argument structs and entry points).

/// Arguments of `swarmcore run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {}

/// Entry point of `swarmcore run`.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore run` is not implemented yet")
}

/// Arguments of `swarmcore demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {}

/// Entry point of `swarmcore demo`.
pub fn demo(args: DemoArgs) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("`swarmcore demo` is not implemented yet")
}
