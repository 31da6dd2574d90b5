//! `flowshadow replay`: the service against a recorded flight (.tlog).

use super::{create, load_config, open, runtime, signals, CliError, ReplayArgs};
use crate::service::core::InUse;
use std::io::Write;

fn fmt_score(name: &str, s: &crate::replay::Score) -> String {
    let conv = s
        .converge_s
        .map(|c| format!("{c:.1} s"))
        .unwrap_or_else(|| "never".into());
    format!(
        "  {name:<18} {:>5}  {:>8.1} {:>6.1}   {:>8.2} {:>6.2}   {conv:>9}",
        s.n, s.dir_median, s.dir_p90, s.speed_median, s.speed_p90
    )
}

/// `flowshadow replay`.
pub fn replay(a: ReplayArgs) -> Result<(), CliError> {
    let config = load_config(a.config.as_deref())?;
    if let Some(connect) = &a.serve {
        if !(a.rate.is_finite() && a.rate > 0.0) {
            return Err(CliError::Usage("--rate must be positive".into()));
        }
        let flight = crate::replay::load(&a.tlog)?;
        return runtime()?.block_on(async {
            let shutdown = signals();
            let (log_s, n) = (
                flight
                    .span()
                    .map(|s| s.1.saturating_sub(s.0) as f64 / 1e6)
                    .unwrap_or(0.0),
                flight.records.len(),
            );
            let received = match connect.strip_prefix("udpin:") {
                Some(addr) => {
                    let t = crate::replay::UdpServe::bind(addr)
                        .await
                        .map_err(|source| CliError::Io {
                            path: addr.into(),
                            source,
                        })?;
                    let at = t.local_addr().map_err(|source| CliError::Io {
                        path: addr.into(),
                        source,
                    })?;
                    println!(
                        "serving {} ({n} records, {log_s:.1} s) on udp {at}",
                        a.tlog.display()
                    );
                    use std::io::Write as _;
                    let _ = std::io::stdout().flush();
                    crate::replay::serve(&t, &flight, a.rate, shutdown).await
                }
                None => {
                    let t = crate::link::MavlinkTransport::connect(connect).await?;
                    println!(
                        "serving {} ({n} records, {log_s:.1} s) on {connect}",
                        a.tlog.display()
                    );
                    crate::replay::serve(&t, &flight, a.rate, shutdown).await
                }
            };
            println!("served; received {received} frames");
            Ok(())
        });
    }
    let report = crate::replay::run(crate::replay::ReplayOptions {
        tlog: a.tlog.clone(),
        array: a.array.clone(),
        array_offset_s: a.array_offset,
        record_array: a.record_array.clone(),
        wind_ned: a.wind_ned,
        config,
    })?;
    let st = &report.flight.stats;
    println!(
        "flowshadow replay: {}: {:.1} s of log, {} records (vehicle system {})",
        a.tlog.display(),
        report.log_s,
        st.records,
        report.flight.system
    );
    for p in st.problems() {
        println!("  skipped: {p}");
    }
    match report.truth {
        Some((w, src)) => println!(
            "truth: {:.2} m/s from {:.1} deg ({src}); the array {}",
            w.norm(),
            crate::core::frames::from_deg(&w),
            if a.array.is_some() {
                "from the recording"
            } else {
                "simulated in that wind"
            }
        ),
        None => println!("truth: none in the log (give --wind-ned); the array simulated in calm air"),
    }
    if let Some(al) = &report.alignment {
        println!(
            "array recording {}: its first frame {:.3} s into the log{}",
            a.array
                .as_deref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            al.start_s,
            if al.by_stamps {
                " (by its stamps; frames before the log dropped)"
            } else {
                " (--array-offset)"
            }
        );
    }
    println!("{} WIND_COV from flowshadow", report.ours.len());
    if let Some((ours, theirs)) = &report.scores {
        let window = report
            .flight
            .armed()
            .map(|(a, b)| format!("the armed part, {:.1} s", b.saturating_sub(a) as f64 / 1e6))
            .unwrap_or_else(|| "the whole log".into());
        println!("scored over {window}:");
        println!(
            "  {:<18} {:>5}  {:>8} {:>6}   {:>8} {:>6}   {:>9}",
            "", "n", "dir med", "p90", "spd med", "p90", "converged"
        );
        println!("{}", fmt_score("flowshadow", ours));
        match theirs {
            Some(t) => println!("{}", fmt_score(report.theirs.1, t)),
            None if !report.theirs.0.is_empty() => println!(
                "  {} ({} messages) not scored: the log holds no truth for the autopilot's own wind",
                report.theirs.1,
                report.theirs.0.len()
            ),
            None => {}
        }
        println!("  (direction error in deg, speed error in m/s; converged = 5 s rolling median errors within 10 deg and 1 m/s from then on)");
    }
    println!(
        "replayed {:.1} s of log in {:.2} s: {:.0}x real time",
        report.log_s,
        report.wall_s,
        report.log_s / report.wall_s.max(1e-9)
    );
    if let Some(p) = &a.estimates {
        let mut w = create(p)?;
        let io = |source| CliError::Io {
            path: p.display().to_string(),
            source,
        };
        writeln!(
            w,
            "time_us,method,wind_n_mps,wind_e_mps,speed_mps,from_deg,accuracy_mps"
        )
        .map_err(io)?;
        for e in &report.ours {
            let m = InUse::from_code(e.method).map_or("", |m| m.name());
            writeln!(
                w,
                "{},{m},{:.3},{:.3},{:.3},{:.1},{:.3}",
                e.time_us,
                e.wind_ne.x,
                e.wind_ne.y,
                e.wind_ne.norm(),
                crate::core::frames::from_deg(&e.wind_ne),
                e.accuracy
            )
            .map_err(io)?;
        }
        w.flush().map_err(io)?;
        println!("wrote {}", p.display());
    }
    if let Some(p) = &a.out {
        let log = open(&a.tlog)?;
        let frames = report.ours.iter().map(|e| (e.time_us, e.frame.clone()));
        let m = crate::io::tlog::insert_frames(log, frames, create(p)?)
            .map_err(crate::replay::ReplayError::from)?;
        println!(
            "wrote {}: {} records copied, {} WIND_COV inserted",
            p.display(),
            m.copied,
            m.inserted
        );
    }
    if let Some(dir) = &a.plot {
        let t0 = report.flight.span().map(|s| s.0).unwrap_or(0);
        let rel = |t: u64| t.saturating_sub(t0) as f64 / 1e6;
        let ours: Vec<_> = report.ours.iter().map(|e| (rel(e.time_us), e.wind_ne)).collect();
        let theirs: Vec<_> = report.theirs.0.iter().map(|(t, w)| (rel(*t), *w)).collect();
        for f in
            crate::io::plot::replay_figures(dir, report.truth.map(|t| t.0), &ours, &theirs, report.theirs.1)?
        {
            println!("wrote {}", f.display());
        }
    }
    Ok(())
}
