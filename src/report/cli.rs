//! `swarmcore report DIR`: re-render a run folder's summary and plots.

use std::path::PathBuf;

/// Arguments of `swarmcore report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run folder (holding meta.json, state.jsonl, events.jsonl).
    pub dir: PathBuf,
}

/// Entry point of `swarmcore report`: rewrites summary.json and the SVG
/// plots from the folder's jsonl files and prints the summary.
pub fn report(args: ReportArgs) -> anyhow::Result<()> {
    let summary = super::render(&args.dir)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    eprintln!("wrote {}/summary.json and plots", args.dir.display());
    Ok(())
}
