//! Support for the closed-loop SITL tests (`tests/sitl.rs`): finding the
//! autopilot binaries, free instances, processes stopped by their own ids,
//! the ground-station client, the flights and the scoring.

pub mod ardupilot;
pub mod gcs;
pub mod px4;
pub mod score;

use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// How to point the tests at a build.
pub const HOW: &str = "SITL tests skipped: no autopilot binaries. Point them at a build:\n  \
FLOWSHADOW_SITL_DIR=DIR (arducopter, arduplane, copter.parm, plane.parm, px4/bin/px4, px4/etc), or\n  \
ARDUPILOT_DIR=~/ardupilot (build/sitl/bin/arducopter, arduplane: ./waf copter plane) and\n  \
PX4_DIR=~/PX4-Autopilot (build/px4_sitl_default: make px4_sitl_default)\n\
then: cargo test --release --test sitl -- --nocapture";

/// `bash sitl/<script> <args>`: the scripts know where each SITL is and how
/// to start it, for the tests and for the user's walkthrough alike.
pub fn script(name: &str, args: &[&str]) -> Command {
    let mut c = Command::new("bash");
    c.arg(repo(&format!("sitl/{name}"))).args(args);
    c
}

/// Whether `sitl/<script> find <args>` finds the SITL `what`. When it does
/// not, say how to point the test at a build (the test then passes as
/// skipped), unless `FLOWSHADOW_SITL_REQUIRED=1` (CI): then fail.
pub fn have(what: &str, name: &str, args: &[&str]) -> bool {
    let mut a = vec!["find"];
    a.extend_from_slice(args);
    let o = script(name, &a).output().expect("bash");
    match o.status.code() {
        Some(0) => {
            eprintln!("{what}: {}", String::from_utf8_lossy(&o.stdout).trim());
            true
        }
        Some(3) => {
            let why = String::from_utf8_lossy(&o.stderr);
            if std::env::var("FLOWSHADOW_SITL_REQUIRED").as_deref() == Ok("1") {
                panic!("FLOWSHADOW_SITL_REQUIRED=1 but the {what} SITL is missing: {why}\n{HOW}");
            }
            eprintln!("{what}: {}{HOW}", why);
            false
        }
        _ => panic!("sitl/{name} find: {o:?}"),
    }
}

/// A process the test started, stopped by its own id (its process group)
/// when dropped, including on a panic.
pub struct Proc {
    child: Child,
    /// Its combined output.
    pub log: PathBuf,
}

impl Proc {
    /// Start `cmd` in its own process group, output to `log`.
    pub fn spawn(mut cmd: Command, log: &Path) -> std::io::Result<Proc> {
        use std::os::unix::process::CommandExt;
        let out = std::fs::File::create(log)?;
        let err = out.try_clone()?;
        cmd.stdin(Stdio::null()).stdout(out).stderr(err).process_group(0);
        let child = cmd.spawn()?;
        Ok(Proc {
            child,
            log: log.to_path_buf(),
        })
    }

    /// Still running?
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The last `n` lines of its output.
    pub fn tail(&self, n: usize) -> String {
        let s = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = s.lines().collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }

    /// SIGTERM to its group, then SIGKILL after `grace`; waits for it.
    pub fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        let pgid = self.child.id() as i32;
        if self.running() {
            signal_group(pgid, "TERM");
            let end = std::time::Instant::now() + grace;
            while std::time::Instant::now() < end {
                if let Ok(Some(s)) = self.child.try_wait() {
                    signal_group(pgid, "KILL");
                    return Some(s);
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        signal_group(pgid, "KILL");
        self.child.wait().ok()
    }
}

fn signal_group(pgid: i32, sig: &str) {
    let _ = Command::new("kill")
        .args([&format!("-{sig}"), "--", &format!("-{pgid}")])
        .stderr(Stdio::null())
        .status();
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(3));
    }
}

static NEXT: AtomicU32 = AtomicU32::new(0);

/// A pseudo-random start for instance searches, distinct per process and call.
pub fn instance_seed() -> u32 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    (std::process::id().wrapping_mul(2654435761) ^ t).wrapping_add(NEXT.fetch_add(7919, Ordering::Relaxed))
}

/// TCP ports free on all interfaces?
pub fn tcp_free(ports: &[u16]) -> bool {
    let held: Vec<_> = ports.iter().map(|p| TcpListener::bind(("0.0.0.0", *p))).collect();
    held.iter().all(|h| h.is_ok())
}

/// UDP ports free on all interfaces?
pub fn udp_free(ports: &[u16]) -> bool {
    let held: Vec<_> = ports.iter().map(|p| UdpSocket::bind(("0.0.0.0", *p))).collect();
    held.iter().all(|h| h.is_ok())
}

/// A scratch folder under `target/sitl-tests/`.
pub fn scratch(name: &str) -> tempfile::TempDir {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/sitl-tests");
    std::fs::create_dir_all(&base).unwrap();
    tempfile::Builder::new()
        .prefix(&format!("{name}-"))
        .tempdir_in(base)
        .unwrap()
}

/// The flowshadow binary under test.
pub fn flowshadow() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flowshadow"))
}

/// A file in the repository.
pub fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}
