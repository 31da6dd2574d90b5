//! The hardware commands: `flowshadow probe`, `record` and `calibrate`.

use super::{create, load_config, runtime, signals, CalibrateArgs, CliError, ProbeArgs, RecordArgs};
use crate::core::calibration::Calibration;
use crate::io::offline::OfflineError;

/// `flowshadow probe`.
pub fn probe(a: ProbeArgs) -> Result<(), CliError> {
    let config = load_config(a.config.as_deref())?;
    let i2c = &config.file.sensor.i2c;
    #[cfg(target_os = "linux")]
    {
        let pc = crate::sensor::probe::ProbeConfig {
            mux_address: i2c.mux_address,
            sensor: i2c.reader_config().sensor,
            ..Default::default()
        };
        let report = crate::sensor::probe::probe_linux(&i2c.bus, Some(&config.geometry), &pc)
            .map_err(|e| CliError::Usage(format!("{}: {e}", i2c.bus)))?;
        print!("{report}");
        if !report.ok() {
            return Err(CliError::Usage("probe found problems (see above)".into()));
        }
        Ok(())
    }
    #[cfg(not(target_os = "linux"))]
    Err(CliError::Usage(format!("probe needs Linux I2C ({})", i2c.bus)))
}

/// `flowshadow record`.
pub fn record(a: RecordArgs) -> Result<(), CliError> {
    let config = load_config(Some(&a.config))?;
    if let Some(s) = a.seconds {
        if !(s.is_finite() && s > 0.0) {
            return Err(CliError::Usage("--seconds must be positive".into()));
        }
    }
    let mut w = crate::io::recording::ArrayWriter::new(create(&a.out)?, &config.geometry)
        .map_err(OfflineError::Write)?;
    w.comment(&format!(
        "flowshadow record, source {:?}",
        config.file.source.kind
    ))
    .map_err(OfflineError::Write)?;
    runtime()?.block_on(async {
        let shutdown = signals();
        let clock = crate::service::Clock::start();
        let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
        let (ev_tx, mut ev_rx) = tokio::sync::mpsc::channel::<String>(64);
        let (_state_tx, state_rx) = tokio::sync::watch::channel(None);
        let mut tasks = vec![];
        crate::service::spawn_source(&config, clock, tx, ev_tx, state_rx, &shutdown, &mut tasks)?;
        let deadline = a
            .seconds
            .map(|s| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(s));
        let sleep = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::pin!(sleep);
        // Flushed and synced every 0.5 s: a crash or power cut loses less than 1 s.
        let mut flush = tokio::time::interval(std::time::Duration::from_millis(500));
        let mut n = 0u64;
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = &mut sleep => break,
                _ = flush.tick() => {
                    // Flushed and synced: on disk, not only in the page cache.
                    w.flush().map_err(OfflineError::Write)?;
                    w.inner_mut().get_ref().sync_data().map_err(OfflineError::Write)?;
                }
                Some(e) = ev_rx.recv() => eprintln!("flowshadow: {e}"),
                f = rx.recv() => match f {
                    Some(f) => { w.write(&f).map_err(OfflineError::Write)?; n += 1; }
                    None => break,
                },
            }
        }
        shutdown.cancel();
        w.flush().map_err(OfflineError::Write)?;
        eprintln!("flowshadow: recorded {n} frames to {}", a.out.display());
        Ok(())
    })
}

/// Hardware (or replay) steps: the user sets the flow and presses Enter.
struct PromptSteps {
    rt: tokio::runtime::Runtime,
    rx: tokio::sync::mpsc::Receiver<crate::core::pipeline::Frame>,
    _shutdown: crate::service::CancellationToken,
}

impl crate::sensor::calibrate::StepSource for PromptSteps {
    fn prepare(&mut self, step: crate::sensor::calibrate::Step, speed: f64) -> Result<(), String> {
        eprintln!(
            "\nNext: {}. Press Enter when it is steady.",
            step.instruction(speed)
        );
        let mut line = String::new();
        match std::io::stdin().read_line(&mut line) {
            Ok(0) => Err("calibrate needs an interactive terminal (standard input closed)".into()),
            Ok(_) => {
                // Drop what came while waiting.
                while self.rx.try_recv().is_ok() {}
                Ok(())
            }
            Err(e) => Err(format!("reading standard input: {e}")),
        }
    }

    fn collect(
        &mut self,
        n: usize,
        progress: &mut dyn FnMut(usize),
    ) -> Result<Vec<crate::core::pipeline::Frame>, String> {
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            match self.rt.block_on(self.rx.recv()) {
                Some(f) => {
                    out.push(f);
                    progress(out.len());
                }
                None => return Err("the source stopped".into()),
            }
        }
        Ok(out)
    }
}

/// The configured source as calibration steps, and its frame rate: the
/// simulated array (`note` says what it does) or the hardware, where the
/// user sets each step and presses Enter.
fn step_source(
    config: &crate::io::config::Config,
    note: &str,
) -> Result<(Box<dyn crate::sensor::calibrate::StepSource>, f64), CliError> {
    use crate::io::config::SourceKind;
    Ok(match config.file.source.kind {
        SourceKind::Sim => {
            let s = &config.file.sim;
            eprintln!("flowshadow calibrate: simulated array (seed {}): {note}", s.seed);
            let sim = crate::sim::ArraySim::new(config.geometry.clone(), s.params, s.seed);
            (
                Box::new(crate::sensor::calibrate::SimSteps::new(sim)),
                s.params.rate_hz,
            )
        }
        kind => {
            let rt = runtime()?;
            let shutdown = crate::service::CancellationToken::new();
            let (tx, rx) = tokio::sync::mpsc::channel(4096);
            let (ev_tx, _ev_rx) = tokio::sync::mpsc::channel::<String>(64);
            let (_state_tx, state_rx) = tokio::sync::watch::channel(None);
            let mut tasks = vec![];
            let _guard = rt.enter();
            crate::service::spawn_source(
                config,
                crate::service::Clock::start(),
                tx,
                ev_tx,
                state_rx,
                &shutdown,
                &mut tasks,
            )?;
            let rate = match kind {
                SourceKind::I2c => config.file.sensor.i2c.rate_hz,
                _ => config.file.source.rate_hz,
            };
            drop(_guard);
            (
                Box::new(PromptSteps {
                    rt,
                    rx,
                    _shutdown: shutdown,
                }),
                rate,
            )
        }
    })
}

/// `flowshadow calibrate --zero`: the ground start (`crate::sensor::zero`).
fn calibrate_zero(a: &CalibrateArgs, config: &crate::io::config::Config) -> Result<(), CliError> {
    use crate::core::calibration::CalibrationFile;
    use crate::sensor::zero;
    let out = a.out.display().to_string();
    // The existing file first: one that does not parse is refused before
    // anything is measured.
    let old = match std::fs::read_to_string(&a.out) {
        Ok(text) => Some(text),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(source) => return Err(CliError::Io { path: out, source }),
    };
    let existing = old
        .as_deref()
        .map(|t| CalibrationFile::parse(t, &out))
        .transpose()?;
    let derived = existing
        .as_ref()
        .is_some_and(|f| Calibration::from_file(f, &config.geometry).is_ok());
    let report = |l: &str| eprintln!("flowshadow calibrate --zero: {l}");
    report(&match &existing {
        Some(_) => format!("re-zeroing {out}: its offsets move, its other readings along with them"),
        None => format!(
            "{out} does not exist: writing a zero-only file (speed {} m/s)",
            a.speed
        ),
    });
    let (mut source, rate) = step_source(config, "no airflow")?;
    eprintln!("flowshadow calibrate --zero: motors off, the array covered, no draught");
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("    zero [{bar:40}] {pos}/{len}")
            .expect("template")
            .progress_chars("=> "),
    );
    let z = zero::measure(
        source.as_mut(),
        &config.geometry,
        a.seconds,
        rate,
        report,
        &mut |k, n| {
            bar.set_length(n as u64);
            bar.set_position(k as u64);
        },
    );
    bar.finish_and_clear();
    let z = z.map_err(|e| CliError::Usage(format!("calibrate --zero: {e}")))?;
    let file = match existing {
        Some(mut file) => {
            let moved = zero::rezero(&mut file, &z)
                .map_err(|e| CliError::Usage(format!("calibrate --zero: {out}: {e}")))?;
            for m in moved {
                let [dx, dy, dz] = m.delta_mt;
                let z = if m.z_kept {
                    "bz kept (not finite)".to_string()
                } else {
                    format!("bz {dz:+.3}")
                };
                report(&format!(
                    "whisker {}: offset moved {:.3} mT (bx {dx:+.3}, by {dy:+.3}, {z})",
                    m.id,
                    m.xy_mt()
                ));
            }
            file
        }
        None => {
            for w in &z.whiskers {
                report(&format!(
                    "whisker {}: zero ({:.3}, {:.3}, {:.3}) mT",
                    w.id, w.mean[0], w.mean[1], w.mean[2]
                ));
            }
            zero::zero_only(&z, a.speed)
        }
    };
    let text = zero::render(&file, &zero::header(&z), old.as_deref());
    // What is written must read back as it was meant (compared as TOML: a
    // Bz of `nan` is not equal to itself), and a calibration that derived
    // before still derive.
    if CalibrationFile::parse(&text, &out)?.to_toml() != file.to_toml() {
        return Err(CliError::Usage(format!(
            "calibrate --zero: {out} would not read back"
        )));
    }
    if derived {
        Calibration::from_file(&file, &config.geometry)?;
    }
    crate::io::calibration_file::write_atomic(&a.out, &text).map_err(|source| CliError::Io {
        path: out.clone(),
        source,
    })?;
    report(&format!("wrote {out} ({} frames over {} s)", z.frames, a.seconds));
    Ok(())
}

/// `flowshadow calibrate`.
pub fn calibrate(a: CalibrateArgs) -> Result<(), CliError> {
    if a.from_flight {
        return super::flight_cal::calibrate_from_flight(a);
    }
    let Some(config_path) = a.config.as_deref() else {
        return Err(CliError::Usage(
            "calibrate needs --config (the array's source)".into(),
        ));
    };
    let config = load_config(Some(config_path))?;
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.speed.is_finite() && a.speed > 0.0) {
        return Err(CliError::Usage("--seconds and --speed must be positive".into()));
    }
    if a.zero {
        if a.turntable != 0 {
            return Err(CliError::Usage(
                "--turntable is for the bench calibration, not --zero".into(),
            ));
        }
        return calibrate_zero(&a, &config);
    }
    let min_tt = 4 * crate::core::turntable::HARMONICS;
    if a.turntable != 0 && a.turntable < min_tt {
        return Err(CliError::Usage(format!(
            "--turntable needs at least {min_tt} steps (or 0 for none), got {}",
            a.turntable
        )));
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>8} [{bar:40}] {pos}/{len}")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut on_progress = |step: crate::sensor::calibrate::Step, k: usize, n: usize| {
        bar.set_length(n as u64);
        bar.set_message(format!("{step:?}"));
        bar.set_position(k as u64);
    };
    let report = |l: &str| eprintln!("flowshadow calibrate: {l}");
    let (mut source, rate) = step_source(&config, "each step's flow is set automatically")?;
    let mut file = crate::sensor::calibrate::run(
        source.as_mut(),
        &config.geometry,
        a.speed,
        a.seconds,
        rate,
        report,
        &mut on_progress,
    )
    .map_err(|e| CliError::Usage(format!("calibrate: {e}")))?;
    if let Ok(c) = Calibration::from_file(&file, &config.geometry) {
        report(&c.z_summary());
    }
    let write = |file: &crate::core::calibration::CalibrationFile| {
        std::fs::write(&a.out, file.to_toml()).map_err(|source| CliError::Io {
            path: a.out.display().to_string(),
            source,
        })
    };
    if a.turntable > 0 {
        // The paper's calibration is kept whatever the turntable does.
        write(&file)?;
        eprintln!(
            "flowshadow calibrate: wrote the paper's calibration to {}; now the turntable",
            a.out.display()
        );
        crate::sensor::calibrate::run_turntable(
            source.as_mut(),
            &config.geometry,
            &mut file,
            a.turntable,
            a.seconds,
            rate,
            report,
            &mut on_progress,
        )
        .map_err(|e| {
            CliError::Usage(format!(
                "calibrate: turntable: {e} ({} keeps the paper's calibration)",
                a.out.display()
            ))
        })?;
    }
    bar.finish_and_clear();
    write(&file)?;
    eprintln!("flowshadow calibrate: wrote {}", a.out.display());
    Ok(())
}
