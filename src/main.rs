//! The `flowshadow` binary: parse the command line, run, report.

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let cli = flowshadow::cli::Cli::parse();
    flowshadow::cli::run(cli)?;
    Ok(())
}
