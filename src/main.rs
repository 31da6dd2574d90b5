//! The `flowshadow` binary: parse the command line, run, report.

use clap::Parser;

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The message alone (no backtrace): errors here are the user's to fix.
            eprintln!("flowshadow: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let cli = flowshadow::cli::Cli::parse();
    // The demo prints its own lines: only warnings from the log by default.
    let default = match cli.command {
        flowshadow::cli::Command::Demo(_) | flowshadow::cli::Command::Bench(_) => "warn",
        _ => "info",
    };
    // Colour only on a terminal: plain text in files and journald.
    let colour = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(colour)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default)),
        )
        .init();
    flowshadow::cli::run(cli)?;
    Ok(())
}
