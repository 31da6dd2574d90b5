//! The Arduino sketch (`firmware/arduino_whisker_array`) against the Rust
//! side of its line protocol (`src/sensor/serial.rs`).
//!
//! The sketch is compiled for the host with g++ and a small shim of the
//! Arduino core (`firmware/host/`), as arduino-mk compiles it: `-x c++
//! -include Arduino.h`, the sketch unchanged. Serial writes to stdout; every
//! Wire transaction is a line on stderr that this test answers from the
//! crate's simulated bus ([`FakeBus`]: TLE493D-W2B6 sensors behind a
//! TCA9548A, with faults to inject), so the sketch's register sequence meets
//! the model the Rust driver is tested against. Its stdout then goes through
//! [`serial::parse_line`] and a [`SerialReader`]: every line must parse with
//! its checksum, be byte for byte what the Rust encoder writes, and carry the
//! values the bus served. Built with AddressSanitizer and UBSan where the
//! compiler has them.
//!
//! Without g++ the tests say so and pass as skipped, unless
//! `FLOWSHADOW_FIRMWARE_REQUIRED=1` (CI). The AVR build is `make -C
//! firmware` (see firmware/README.md).

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use embedded_hal::i2c::{ErrorKind, I2c, NoAcknowledgeSource};
use flowshadow::core::geometry::Geometry;
use flowshadow::sensor::fake::{FakeBus, Fault};
use flowshadow::sensor::serial::{self, DeviceFrame, Hello, Line, SerialReader, Status};
use flowshadow::sensor::tle493d::{self, reg};
use flowshadow::sensor::{at_full_scale, SteppingClock};

const REQUIRED: &str = "FLOWSHADOW_FIRMWARE_REQUIRED";

fn required() -> bool {
    std::env::var(REQUIRED).as_deref() == Ok("1")
}

/// The host build of the sketch, built once per test binary; `None` (and a
/// note) when there is no g++.
fn host_build() -> Option<&'static Path> {
    static BUILD: OnceLock<Option<PathBuf>> = OnceLock::new();
    let exe = BUILD.get_or_init(build).as_deref();
    if exe.is_none() {
        let why = "no working g++ on PATH to build the sketch for the host";
        if required() {
            panic!("{REQUIRED}=1 but there is {why}");
        }
        eprintln!("firmware host tests skipped: {why} (set {REQUIRED}=1 to fail instead)");
    }
    exe
}

fn build() -> Option<PathBuf> {
    if !Command::new("g++")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
    {
        return None;
    }
    let fw = Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware");
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("firmware-host");
    std::fs::create_dir_all(&out).unwrap();
    let exe = out.join("arduino_whisker_array");
    let compile = |sanitizers: bool| {
        let mut c = Command::new("g++");
        c.args(["-std=gnu++11", "-O1", "-g", "-Wall", "-Wextra"]);
        if sanitizers {
            c.args(["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]);
        }
        c.arg("-I")
            .arg(fw.join("host"))
            .args(["-include", "Arduino.h", "-x", "c++"])
            .arg(fw.join("arduino_whisker_array/arduino_whisker_array.ino"))
            .arg(fw.join("host/host.cpp"))
            .arg("-o")
            .arg(&exe);
        c.output().expect("g++ runs")
    };
    let mut o = compile(true);
    if !o.status.success() {
        let first = String::from_utf8_lossy(&o.stderr).into_owned();
        o = compile(false);
        assert!(
            o.status.success(),
            "the sketch does not build for the host:\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(!required(), "{REQUIRED}=1: the sanitizer build failed:\n{first}");
        eprintln!("note: the host build is without sanitizers, which failed to build:\n{first}");
    }
    if !o.stderr.is_empty() {
        eprintln!("g++ said:\n{}", String::from_utf8_lossy(&o.stderr));
    }
    Some(exe)
}

/// One 7-byte sample read (registers 0x00..=0x06) the bus answered.
struct Served {
    now_us: u64,
    channel: u8,
    bytes: [u8; reg::SAMPLE_LEN],
}

/// What a run of the host build gave.
struct Run {
    /// Its Serial output, as written.
    serial: Vec<u8>,
    /// The rate of `Serial.begin`.
    baud: Option<u32>,
    samples: Vec<Served>,
}

fn wire_status(r: Result<(), ErrorKind>) -> u8 {
    match r {
        Ok(()) => 0,
        Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address)) => 2,
        Err(ErrorKind::NoAcknowledge(_)) => 3,
        Err(_) => 4,
    }
}

/// Run the host build: setup() at `start_us`, then `loops` calls of loop()
/// `step_us` apart, its bus `bus`. `script` sees the virtual time and the
/// bus before each transaction (to change fields and faults).
fn run(
    exe: &Path,
    bus: &mut FakeBus,
    (start_us, step_us, loops): (u64, u64, u64),
    mut script: impl FnMut(u64, &mut FakeBus),
) -> Run {
    let mut child = Command::new(exe)
        .args([start_us, step_us, loops].map(|v| v.to_string()))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the host build starts");
    let mut stdout = child.stdout.take().unwrap();
    let serial = std::thread::spawn(move || {
        let mut v = Vec::new();
        stdout.read_to_end(&mut v).unwrap();
        v
    });
    let mut answers = child.stdin.take().unwrap();
    let requests = BufReader::new(child.stderr.take().unwrap());
    let hex = |s: &str| u8::from_str_radix(s, 16).unwrap();
    let (mut baud, mut samples, mut other) = (None, Vec::new(), String::new());
    for line in requests.lines() {
        let line = line.unwrap();
        let f: Vec<&str> = line.split(' ').collect();
        let answer = match f.as_slice() {
            ["serial", b] => {
                baud = Some(b.parse().unwrap());
                continue;
            }
            ["i2c", now, "w", addr, bytes @ ..] => {
                script(now.parse().unwrap(), bus);
                let bytes: Vec<u8> = bytes.iter().map(|b| hex(b)).collect();
                wire_status(bus.write(hex(addr), &bytes)).to_string()
            }
            ["i2c", now, "r", addr, n] => {
                let now = now.parse().unwrap();
                script(now, bus);
                let (addr, mut buf) = (hex(addr), vec![0u8; n.parse().unwrap()]);
                match bus.read(addr, &mut buf) {
                    Ok(()) => {
                        if addr == tle493d::ADDRESS && buf.len() == reg::SAMPLE_LEN {
                            samples.push(Served {
                                now_us: now,
                                channel: bus.control().trailing_zeros() as u8,
                                bytes: buf.clone().try_into().unwrap(),
                            });
                        }
                        buf.iter()
                            .map(|b| format!("{b:02x}"))
                            .collect::<Vec<_>>()
                            .join(" ")
                    }
                    Err(_) => String::new(),
                }
            }
            _ => {
                other.push_str(&line);
                other.push('\n');
                continue;
            }
        };
        // A host build that died is reported below, with what it said.
        let _ = writeln!(answers, "{answer}");
    }
    let status = child.wait().unwrap();
    let serial = serial.join().unwrap();
    assert!(
        status.success() && other.is_empty(),
        "the host build ended with {status}; its stderr besides the bus:\n{other}"
    );
    Run {
        serial,
        baud,
        samples,
    }
}

/// The lines of the Serial output, each checked: ASCII, ended by `\r\n`, at
/// most [`serial::MAX_LINE`] bytes, parsed by [`serial::parse_line`] (so
/// its checksum verified) and exactly what [`serial::sentence`] makes of
/// its body (upper-case checksum, nothing around it).
fn lines(out: &[u8]) -> Vec<(String, Line)> {
    let text = std::str::from_utf8(out).expect("ASCII output");
    assert!(text.is_ascii() && text.ends_with("\r\n"), "{text:?}");
    text.split_terminator("\r\n")
        .map(|l| {
            assert!(!l.contains(['\r', '\n']), "a line not ended by \\r\\n: {l:?}");
            assert!(l.len() <= serial::MAX_LINE, "{l:?}");
            let parsed = serial::parse_line(l).unwrap_or_else(|e| panic!("{l:?}: {e}"));
            let body = &l[1..l.rfind('*').unwrap()];
            assert_eq!(l, serial::sentence(body), "not as the protocol writes it");
            (l.to_string(), parsed)
        })
        .collect()
}

/// The frames, each with its index in `lines`.
fn frames(lines: &[(String, Line)]) -> Vec<(usize, &DeviceFrame)> {
    lines
        .iter()
        .enumerate()
        .filter_map(|(i, (_, l))| match l {
            Line::Frame(f) => Some((i, f)),
            _ => None,
        })
        .collect()
}

/// The stream through the service's reader (its line framing, frame
/// counter and the default array's ids): the counters it ends with.
fn read_through(out: &[u8], frames: &[(usize, &DeviceFrame)]) -> serial::SerialStats {
    let rt = tokio::runtime::Builder::new_current_thread().build().unwrap();
    let geometry = Geometry::default_2x2();
    let reader = SerialReader::new(geometry.clone(), SteppingClock::new(0, 1));
    let counters = reader.counters();
    let (tx, mut rx) = tokio::sync::mpsc::channel(64);
    let got = rt.block_on(async {
        let collect = async {
            let mut v = Vec::new();
            while let Some(f) = rx.recv().await {
                v.push(f);
            }
            v
        };
        let (end, got) = tokio::join!(reader.run(out, tx), collect);
        assert!(matches!(end, serial::SerialEnd::Eof), "{end:?}");
        got
    });
    assert_eq!(got.len(), frames.len());
    let bits = |s: &Vec<Option<[f64; 3]>>| -> Vec<Option<[u64; 3]>> {
        s.iter().map(|b| b.map(|b| b.map(f64::to_bits))).collect()
    };
    for (f, (_, df)) in got.iter().zip(frames) {
        assert_eq!(
            bits(&f.samples),
            bits(&df.to_frame(&geometry, 0).unwrap().samples)
        );
    }
    counters.snapshot()
}

/// Whisker `id` sits on mux channel `id - 1` (the sketch's WHISKER_ID[] and
/// CHANNEL[], as in config/default.toml).
fn channel(id: u32) -> u8 {
    (id - 1) as u8
}

const PERIOD_US: u64 = 5_000; // the sketch's 200 frames/s

/// The sketch's STATUS_REPEAT_MS, in frames: a status about one whisker (or
/// the device) comes again, with the same text, no sooner than this.
const REPEAT_FRAMES: usize = 200;

/// A start at which millis() and micros() both wrap 4 s in (1000 * 2^32 us
/// is a whole number of micros() wraps).
const WRAPS_4S_IN: u64 = 1000 * (1 << 32) - 4_000_000;

/// The status lines about whisker `id` (`None`: the device), each with the
/// frame it was said in: the frame whose line follows it (setup()'s: 0).
fn said(lines: &[(String, Line)], id: Option<u32>) -> Vec<(usize, &str)> {
    let mut frame = 0;
    let mut v = Vec::new();
    for (_, l) in lines {
        match l {
            Line::Frame(_) => frame += 1,
            Line::Status(s) if s.id == id => v.push((frame, s.text.as_str())),
            _ => {}
        }
    }
    v
}

/// `said` (of [`said`]) for a message: its first few and how many.
fn brief(said: &[(usize, &str)]) -> String {
    let head = &said[..said.len().min(6)];
    format!("{} status lines, first {head:?}", said.len())
}

/// `said` (of [`said`]) repeats each text once a second: the same text
/// again [`REPEAT_FRAMES`] frames on at the soonest, and at the latest
/// `slack` frames after that (the sketch's next try).
fn once_a_second(said: &[(usize, &str)], slack: usize, what: &str) {
    for w in said.windows(2) {
        let ((a, text), (b, next)) = (w[0], w[1]);
        if text == next {
            assert!(
                (REPEAT_FRAMES..=REPEAT_FRAMES + slack).contains(&(b - a)),
                "{what}: {text:?} in frames {a} and {b}; {}",
                brief(said)
            );
        }
    }
}

/// The bytes a second `r` wrote in `frames` frames.
fn bytes_per_s(r: &Run, frames: u64) -> f64 {
    r.serial.len() as f64 / (frames * PERIOD_US) as f64 * 1e6
}

/// What 8N1 at the protocol's baud carries: ten bits a byte.
const LINE_BYTES_PER_S: f64 = serial::DEFAULT_BAUD as f64 / 10.0;

/// The raw field a sensor converts after its read in frame `k`: first
/// values worth printing (zero, both signs, each digit count, both ends of
/// the 12-bit range), then spread over the range.
fn field(k: u64, ch: u8) -> [i16; 3] {
    const NOTABLE: [i16; 11] = [0, 1, -1, 9, -10, 99, -100, 1000, -1000, 2047, -2048];
    std::array::from_fn(|axis| {
        if k < NOTABLE.len() as u64 {
            // Offsets 0, 3, 6: never -2048 on all three (the sensor's
            // "unconverted" pattern).
            NOTABLE[(k as usize + 3 * axis + usize::from(ch)) % NOTABLE.len()]
        } else {
            let h = ((k * 3 + axis as u64) * 8 + u64::from(ch)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            (h >> 52) as i16 - 2048
        }
    })
}

/// 10.5 s of frames with micros() wrapping 4 s in: whisker 2 missing,
/// whisker 3 ignoring its first configuration (the power-up quirk) and its
/// ADC hanging at 3 s, whisker 1's reads corrupted (bus parity) for 20 ms.
#[test]
fn the_sketch_streams_what_the_bus_served() {
    let Some(exe) = host_build() else { return };
    const T0: u64 = (1 << 32) - 4_000_000;
    const FRAMES: u64 = 2_100;
    const PARITY: std::ops::Range<u64> = T0 + 1_000_000..T0 + 1_020_000; // frames 200..=203
    const HANG_AT: u64 = T0 + 3_000_000; // frame 600
    let mut bus = FakeBus::with_sensors(&[0, 2, 3]);
    bus.sensor_mut(2).unwrap().ignore_writes = 2;
    let mut hung = false;
    let r = run(exe, &mut bus, (T0, 1_000, FRAMES * 5), |now, bus| {
        let k = (now - T0) / PERIOD_US;
        for ch in [0, 2, 3] {
            bus.sensor_mut(ch).unwrap().field_raw = field(k, ch);
        }
        let fault = if PARITY.contains(&now) {
            Fault::BusParity
        } else {
            Fault::None
        };
        bus.sensor_mut(0).unwrap().fault = fault;
        if !hung && now >= HANG_AT {
            bus.sensor_mut(2).unwrap().fault = Fault::Hang;
            hung = true;
        }
    });
    assert_eq!(r.baud, Some(serial::DEFAULT_BAUD));
    let lines = lines(&r.serial);
    // The module docs' example hello, to the byte.
    assert_eq!(lines[0].0, "$FSH,1,arduino_whisker_array 0.1.0,4*0F");
    let frames = frames(&lines);
    assert_eq!(frames.len() as u64, FRAMES);

    let mut printed = std::collections::BTreeSet::new();
    let mut saturated = 0;
    for (k, &(line, f)) in frames.iter().enumerate() {
        let now = T0 + PERIOD_US * k as u64;
        assert_eq!(f.seq as usize, k);
        assert_eq!(
            f.device_time_us,
            now % (1 << 32),
            "frame {k}: micros() at its start"
        );
        let ids: Vec<u32> = f.whiskers.iter().map(|w| w.0).collect();
        assert_eq!(ids, [1, 2, 3, 4], "frame {k}");
        for &(id, b) in &f.whiskers {
            let dashed = match id {
                1 => (200..=203).contains(&k),
                2 => true,
                3 => (601..=602).contains(&k), // STUCK_LIMIT 2, then configured again
                _ => false,
            };
            let Some(b) = b else {
                assert!(
                    dashed,
                    "frame {k}: whisker {id} has no sample: {:?}",
                    lines[line].0
                );
                continue;
            };
            assert!(!dashed, "frame {k}: whisker {id} has a sample, {b:?}");
            let served: Vec<&Served> = r
                .samples
                .iter()
                .filter(|s| s.now_us == now && s.channel == channel(id))
                .collect();
            assert_eq!(served.len(), 1, "frame {k}, whisker {id}: sample reads");
            let s = tle493d::decode_sample::<()>(&served[0].bytes, tle493d::Range::Full)
                .unwrap_or_else(|e| panic!("frame {k}: whisker {id} sent a bad sample: {e}"));
            let ut = b.map(|v| (v * 1000.0).round() as i64);
            assert_eq!(ut, s.raw.map(|r| i64::from(r) * 130), "frame {k}, whisker {id}");
            printed.extend(ut);
            saturated += usize::from(s.raw.into_iter().any(at_full_scale));
        }
    }
    for v in [0, 130, -130, 266_110, -266_240] {
        assert!(printed.contains(&v), "no {v} uT among the values sent");
    }
    assert!(r.samples.iter().all(|s| s.channel != channel(2)));

    // A hello at start-up and 10 s later, after that frame.
    let hellos: Vec<usize> = (0..lines.len())
        .filter(|&i| matches!(lines[i].1, Line::Hello(_)))
        .collect();
    assert_eq!(hellos, [0, frames[2_000].0 + 1]);
    assert_eq!(lines[0].1, lines[hellos[1]].1);

    // Status: why whisker 2 has no sample, at start-up and then once a
    // second, and whisker 3's hang-up, once, in the frame that gave up on it.
    let status: Vec<(usize, &Status)> = (0..lines.len())
        .filter_map(|i| match &lines[i].1 {
            Line::Status(s) => Some((i, s)),
            _ => None,
        })
        .collect();
    let about = |id: u32| status.iter().filter(move |(_, s)| s.id == Some(id));
    assert!(about(2).all(|(_, s)| s.text == "no ACK at 0x35"));
    assert!(about(2).next().is_some_and(|&(i, _)| i < frames[0].0));
    let hang: Vec<usize> = about(3).map(|&(i, _)| i).collect();
    assert_eq!(hang.len(), 1);
    assert_eq!(about(3).next().unwrap().1.text, "ADC hang-up: configuring again");
    assert!(frames[601].0 < hang[0] && hang[0] < frames[602].0);
    assert_eq!(about(1).count() + about(4).count(), 0);
    assert!(status.iter().all(|(_, s)| s.id.is_some()));
    once_a_second(&said(&lines, Some(2)), 0, "whisker 2");
    assert_eq!(about(2).count(), 1 + FRAMES as usize / REPEAT_FRAMES);
    eprintln!(
        "{} lines ({} status), {} bytes in {:.1} s: {:.0} bytes/s at {} baud",
        lines.len(),
        status.len(),
        r.serial.len(),
        (FRAMES * PERIOD_US) as f64 / 1e6,
        bytes_per_s(&r, FRAMES),
        serial::DEFAULT_BAUD
    );

    let stats = read_through(&r.serial, &frames);
    assert_eq!(
        (stats.lines, stats.frames, stats.hellos, stats.status_lines),
        (lines.len() as u64, FRAMES, 2, status.len() as u64)
    );
    assert_eq!((stats.bad_lines, stats.missed_frames), (0, 0));
    assert_eq!(stats.saturated, saturated as u64);
    assert!(saturated > 0);
}

/// No mux on the bus: the device says so at start-up (status about the
/// device, `-`), once, and again once a second (2.5 s here), and every
/// whisker is `<id>:-`.
#[test]
fn without_the_mux_every_whisker_is_dashed() {
    let Some(exe) = host_build() else { return };
    const FRAMES: usize = 500;
    let mut bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
    bus.mux_nack = true;
    let r = run(exe, &mut bus, (0, PERIOD_US, FRAMES as u64), |_, _| {});
    let lines = lines(&r.serial);
    assert_eq!(lines.len(), 1 + 3 + FRAMES);
    assert_eq!(
        lines[0].1,
        Line::Hello(Hello {
            protocol: serial::PROTOCOL_VERSION,
            firmware: "arduino_whisker_array 0.1.0".into(),
            whiskers: 4
        })
    );
    assert_eq!(lines[1].0, "$FSS,-,no ACK from the mux at 0x70*76");
    assert_eq!(
        lines[1].1,
        Line::Status(Status {
            id: None,
            text: "no ACK from the mux at 0x70".into()
        })
    );
    let device = said(&lines, None);
    assert_eq!(
        device.iter().map(|d| d.0).collect::<Vec<_>>(),
        [0, REPEAT_FRAMES, 2 * REPEAT_FRAMES]
    );
    assert!(device.iter().all(|&(_, t)| t == "no ACK from the mux at 0x70"));
    let frames = frames(&lines);
    assert_eq!(frames.len(), FRAMES);
    for (k, (_, f)) in frames.iter().enumerate() {
        assert_eq!((f.seq as usize, f.device_time_us), (k, PERIOD_US * k as u64));
        assert_eq!(f.whiskers, [(1, None), (2, None), (3, None), (4, None)]);
    }
    assert!(r.samples.is_empty());
    let stats = read_through(&r.serial, &frames);
    assert_eq!(
        (stats.frames, stats.bad_lines, stats.status_lines),
        (FRAMES as u64, 0, 3)
    );
}

/// With no whisker, one and two missing from the start (10.5 s, fields over
/// the whole range, millis() wrapping 4 s in): a missing whisker is `<id>:-`
/// in every frame, its `no ACK at 0x35` said at start-up and then once a
/// second, not every frame; so whiskers missing make the stream no bigger,
/// and it fits 250000 baud.
#[test]
fn a_missing_whisker_is_said_once_a_second() {
    let Some(exe) = host_build() else { return };
    const FRAMES: u64 = 2_100;
    // The channels without a sensor: whiskers 2 and 3.
    let runs: Vec<(Vec<u8>, Run)> = [vec![], vec![1], vec![1, 2]]
        .into_iter()
        .map(|missing: Vec<u8>| {
            let present: Vec<u8> = (0..4).filter(|ch| !missing.contains(ch)).collect();
            let mut bus = FakeBus::with_sensors(&present);
            let r = run(exe, &mut bus, (WRAPS_4S_IN, 1_000, FRAMES * 5), |now, bus| {
                let k = (now - WRAPS_4S_IN) / PERIOD_US;
                for &ch in &present {
                    bus.sensor_mut(ch).unwrap().field_raw = field(k, ch);
                }
            });
            (missing, r)
        })
        .collect();
    for (missing, r) in &runs {
        eprintln!(
            "{} whiskers missing: {} bytes in {:.1} s, {:.0} bytes/s ({:.0} at {} baud)",
            missing.len(),
            r.serial.len(),
            (FRAMES * PERIOD_US) as f64 / 1e6,
            bytes_per_s(r, FRAMES),
            LINE_BYTES_PER_S,
            serial::DEFAULT_BAUD
        );
    }
    for (missing, r) in &runs {
        let lines = lines(&r.serial);
        let frames = frames(&lines);
        assert_eq!(frames.len() as u64, FRAMES);
        for (k, &(_, f)) in frames.iter().enumerate() {
            assert_eq!(f.seq as usize, k);
            for &(id, b) in &f.whiskers {
                let dashed = missing.contains(&channel(id));
                assert_eq!(b.is_none(), dashed, "frame {k}, whisker {id}");
            }
        }
        for id in 1..=4 {
            let said = said(&lines, Some(id));
            if !missing.contains(&channel(id)) {
                assert_eq!(said, [], "whisker {id}");
                continue;
            }
            let what = format!("{} missing, whisker {id}", missing.len());
            assert!(said.iter().all(|&(_, t)| t == "no ACK at 0x35"), "{what}");
            // At once (setup()), then every second while it is missing.
            assert_eq!(said.first().map(|s| s.0), Some(0), "{what}");
            once_a_second(&said, 0, &what);
            assert_eq!(said.len(), 1 + FRAMES as usize / REPEAT_FRAMES, "{what}");
        }
        assert_eq!(said(&lines, None), []);
        let stats = read_through(&r.serial, &frames);
        assert_eq!(
            (stats.frames, stats.bad_lines, stats.missed_frames),
            (FRAMES, 0, 0)
        );
        assert!(
            bytes_per_s(r, FRAMES) < LINE_BYTES_PER_S,
            "{} missing: {:.0} bytes/s",
            missing.len(),
            bytes_per_s(r, FRAMES)
        );
    }
    for w in runs.windows(2) {
        assert!(
            w[1].1.serial.len() <= w[0].1.serial.len(),
            "{} bytes with {} whiskers missing, {} with {}",
            w[1].1.serial.len(),
            w[1].0.len(),
            w[0].1.serial.len(),
            w[0].0.len()
        );
    }
}

/// A failure mid-run is said at once, then once a second while its text
/// stays, and at once again when the text changes: whisker 1's ADC hangs
/// for good at 1.5 s (`ADC hang-up`, which the sketch meets every third
/// frame), its sensor is unplugged at 6 s (`no ACK at 0x35`), the mux
/// at 8 s (the device's `no ACK from the mux at 0x70`); millis() wraps at
/// 4 s. The frames carry `1:-` from the hang on, and every whisker's from
/// the mux's end.
#[test]
fn a_failure_is_said_at_once_then_once_a_second() {
    let Some(exe) = host_build() else { return };
    const FRAMES: u64 = 2_100;
    const HANG: u64 = 300;
    const UNPLUG: u64 = 1_200;
    const NO_MUX: u64 = 1_600;
    let mut bus = FakeBus::with_sensors(&[0, 1, 2, 3]);
    let r = run(exe, &mut bus, (WRAPS_4S_IN, 1_000, FRAMES * 5), |now, bus| {
        let k = (now - WRAPS_4S_IN) / PERIOD_US;
        for ch in 0..4 {
            bus.sensor_mut(ch).unwrap().field_raw = field(k, ch);
        }
        let s = bus.sensor_mut(0).unwrap();
        s.fault = match k {
            _ if k >= UNPLUG => Fault::Nack,
            _ if k >= HANG => Fault::HangForever,
            _ => Fault::None,
        };
        bus.mux_nack = k >= NO_MUX;
    });
    let lines = lines(&r.serial);
    let frames = frames(&lines);
    assert_eq!(frames.len() as u64, FRAMES);
    let dashed = |id: u32| -> Vec<usize> {
        (0..frames.len())
            .filter(|&k| frames[k].1.whiskers[id as usize - 1] == (id, None))
            .collect()
    };
    let first_dash = dashed(1)[0];
    assert!(
        (HANG as usize..HANG as usize + 2).contains(&first_dash),
        "{first_dash}"
    );
    assert_eq!(dashed(1), (first_dash..FRAMES as usize).collect::<Vec<_>>());
    for id in 2..=4 {
        assert_eq!(dashed(id), (NO_MUX as usize..FRAMES as usize).collect::<Vec<_>>());
    }

    let about_1 = said(&lines, Some(1));
    let hung = "ADC hang-up: configuring again";
    let (hang, unplugged): (Vec<_>, Vec<_>) = about_1.iter().partition(|&&(_, t)| t == hung);
    assert!(
        unplugged.iter().all(|&(_, t)| t == "no ACK at 0x35"),
        "{}",
        brief(&about_1)
    );
    // The hang-up in the frame the sketch gives up (STUCK_LIMIT 2), then
    // once a second (the sketch meets it every third frame), across the
    // millis() wrap, until the unplugging.
    assert_eq!(hang[0].0, first_dash + 1, "{}", brief(&about_1));
    once_a_second(&hang, 3, "whisker 1 hung");
    let (last_hang, u) = (hang.last().unwrap().0, unplugged[0].0);
    assert!(
        last_hang + REPEAT_FRAMES + 3 > UNPLUG as usize,
        "{}",
        brief(&about_1)
    );
    // The new text at once, under a second after the last hang-up, in the
    // frame of the unplugging or the next (a read fails first, then the
    // configuration meets no ACK); then once a second, until the mux goes:
    // with it gone nothing is said of the whiskers behind it.
    assert!(
        last_hang < u && u - last_hang < REPEAT_FRAMES,
        "{}",
        brief(&about_1)
    );
    assert!((UNPLUG..=UNPLUG + 1).contains(&(u as u64)), "{}", brief(&about_1));
    once_a_second(&unplugged, 0, "whisker 1 unplugged");
    assert!(
        unplugged.last().unwrap().0 + REPEAT_FRAMES >= NO_MUX as usize
            && unplugged.last().unwrap().0 < NO_MUX as usize,
        "{}",
        brief(&about_1)
    );
    for id in 2..=4 {
        assert_eq!(said(&lines, Some(id)), [], "whisker {id}");
    }
    let device = said(&lines, None);
    assert!(device.iter().all(|&(_, t)| t == "no ACK from the mux at 0x70"));
    let no_mux = NO_MUX as usize;
    assert_eq!(
        device.iter().map(|d| d.0).collect::<Vec<_>>(),
        [no_mux, no_mux + REPEAT_FRAMES, no_mux + 2 * REPEAT_FRAMES]
    );

    let stats = read_through(&r.serial, &frames);
    assert_eq!(
        (stats.frames, stats.bad_lines, stats.missed_frames),
        (FRAMES, 0, 0)
    );
    assert_eq!(stats.status_lines as usize, about_1.len() + device.len());
}
