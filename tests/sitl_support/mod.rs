//! Support for the closed-loop SITL tests (`tests/sitl.rs`): finding the
//! autopilot binaries, free instances, processes stopped by their own ids,
//! the ground-station client, the flights and the scoring.

#![allow(dead_code)]

pub mod ardupilot;
pub mod gcs;
pub mod px4;
pub mod score;

use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// Where the SITL binaries are, or why they are not there.
pub struct SitlDir {
    /// ArduCopter binary.
    pub arducopter: Option<PathBuf>,
    /// ArduPlane binary.
    pub arduplane: Option<PathBuf>,
    /// copter defaults.
    pub copter_parm: Option<PathBuf>,
    /// plane defaults.
    pub plane_parm: Option<PathBuf>,
    /// PX4's `bin/px4`.
    pub px4: Option<PathBuf>,
    /// PX4's ROMFS `etc/`.
    pub px4_etc: Option<PathBuf>,
}

fn existing(p: PathBuf) -> Option<PathBuf> {
    p.is_file().then_some(p)
}

fn existing_dir(p: PathBuf) -> Option<PathBuf> {
    p.is_dir().then_some(p)
}

/// How to point the tests at a build.
pub const HOW: &str = "SITL tests skipped: no autopilot binaries. Point them at a build:\n  \
FLOWSHADOW_SITL_DIR=DIR (arducopter, arduplane, copter.parm, plane.parm, px4/bin/px4, px4/etc), or\n  \
ARDUPILOT_DIR=~/ardupilot (build/sitl/bin/arducopter after ./waf copter; Tools/autotest/...parm) and\n  \
PX4_DIR=~/PX4-Autopilot (build/px4_sitl_default/bin/px4 after make px4_sitl_default)\n\
then: cargo test --release --test sitl -- --nocapture";

impl SitlDir {
    /// From `FLOWSHADOW_SITL_DIR`, else `ARDUPILOT_DIR` / `PX4_DIR`.
    pub fn from_env() -> SitlDir {
        if let Some(dir) = std::env::var_os("FLOWSHADOW_SITL_DIR") {
            let d = PathBuf::from(dir);
            return SitlDir {
                arducopter: existing(d.join("arducopter")),
                arduplane: existing(d.join("arduplane")),
                copter_parm: existing(d.join("copter.parm")),
                plane_parm: existing(d.join("plane.parm")),
                px4: existing(d.join("px4/bin/px4")),
                px4_etc: existing_dir(d.join("px4/etc")),
            };
        }
        let ap = std::env::var_os("ARDUPILOT_DIR").map(PathBuf::from);
        let px = std::env::var_os("PX4_DIR").map(PathBuf::from);
        let ap_file = |rel: &str| ap.as_ref().and_then(|d| existing(d.join(rel)));
        SitlDir {
            arducopter: ap_file("build/sitl/bin/arducopter"),
            arduplane: ap_file("build/sitl/bin/arduplane"),
            copter_parm: ap_file("Tools/autotest/default_params/copter.parm"),
            plane_parm: ap_file("Tools/autotest/models/plane.parm"),
            px4: px
                .as_ref()
                .and_then(|d| existing(d.join("build/px4_sitl_default/bin/px4"))),
            px4_etc: px
                .as_ref()
                .and_then(|d| existing_dir(d.join("build/px4_sitl_default/etc"))),
        }
    }

    /// `Some(paths)` when all are there; `None` (after saying how to point
    /// the test at a build) when they are not, unless
    /// `FLOWSHADOW_SITL_REQUIRED=1`, which makes that a failure (CI).
    pub fn need(&self, what: &str, paths: &[&Option<PathBuf>]) -> Option<Vec<PathBuf>> {
        if paths.iter().all(|p| p.is_some()) {
            return Some(paths.iter().map(|p| (*p).clone().unwrap()).collect());
        }
        if std::env::var("FLOWSHADOW_SITL_REQUIRED").as_deref() == Ok("1") {
            panic!("FLOWSHADOW_SITL_REQUIRED=1 but the {what} SITL is missing.\n{HOW}");
        }
        eprintln!("{what}: {HOW}");
        None
    }
}

/// A process the test started, stopped by its own id (its process group)
/// when dropped, including on a panic.
pub struct Proc {
    /// What it is, for messages.
    pub name: String,
    child: Child,
    /// Its combined output.
    pub log: PathBuf,
}

impl Proc {
    /// Start `cmd` in its own process group, output to `log`.
    pub fn spawn(name: &str, mut cmd: Command, log: &Path) -> std::io::Result<Proc> {
        use std::os::unix::process::CommandExt;
        let out = std::fs::File::create(log)?;
        let err = out.try_clone()?;
        cmd.stdin(Stdio::null()).stdout(out).stderr(err).process_group(0);
        let child = cmd.spawn()?;
        Ok(Proc {
            name: name.to_string(),
            child,
            log: log.to_path_buf(),
        })
    }

    /// Still running?
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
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

/// A scratch folder under `target/sitl-tests/`, kept when the test fails.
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
