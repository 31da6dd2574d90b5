//! Writes the sample recording shipped in `samples/paper-model/`:
//! `cargo run --example make_sample -- samples/paper-model [--seed S]`.
//!
//! The responses follow the paper's own model (see `flowshadow::sim::synth`), so
//! the right answers are known: `truth.csv` lists them.

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = std::path::PathBuf::from(args.first().map(String::as_str).unwrap_or("samples/paper-model"));
    let seed: u64 = match args.iter().position(|a| a == "--seed") {
        Some(i) => args
            .get(i + 1)
            .ok_or_else(|| anyhow::anyhow!("--seed needs a value"))?
            .parse()?,
        None => 1,
    };
    flowshadow::sim::synth::write_sample(&dir, seed)?;
    eprintln!("wrote {} (seed {seed})", dir.display());
    Ok(())
}
