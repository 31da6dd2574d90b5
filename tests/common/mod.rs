//! Shared by the integration tests: a Python with pymavlink for the
//! cross-implementation checks, set up by the tests themselves.
//!
//! The system `python3` is used when it imports pymavlink. Otherwise the
//! tests make a venv under `target/test-venv` and `pip install pymavlink`
//! into it, once (later runs reuse it). `FLOWSHADOW_PYTHON` names another
//! interpreter.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn imports_pymavlink(python: &Path) -> bool {
    Command::new(python)
        .args(["-c", "import pymavlink"])
        .output()
        .is_ok_and(|o| o.status.success())
}

fn make_venv() -> Result<PathBuf, String> {
    let target = Path::new(env!("CARGO_MANIFEST_DIR")).join("target");
    let venv = target.join("test-venv");
    let python = venv.join("bin/python");
    if imports_pymavlink(&python) {
        return Ok(python);
    }
    // Built aside and renamed, so two test binaries never see half a venv.
    let tmp = target.join(format!("test-venv.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&target).map_err(|e| e.to_string())?;
    let run = |cmd: &mut Command, what: &str| -> Result<(), String> {
        let o = cmd.output().map_err(|e| format!("{what}: {e}"))?;
        if o.status.success() {
            Ok(())
        } else {
            Err(format!(
                "{what} failed:\n{}{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            ))
        }
    };
    eprintln!(
        "tests: python3 has no pymavlink; making a venv with it in {}",
        venv.display()
    );
    run(
        Command::new("python3").args(["-m", "venv"]).arg(&tmp),
        "python3 -m venv",
    )?;
    run(
        Command::new(tmp.join("bin/python")).args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "pymavlink",
        ]),
        "pip install pymavlink",
    )?;
    if std::fs::rename(&tmp, &venv).is_err() {
        // Another test binary finished first: use its venv.
        let _ = std::fs::remove_dir_all(&tmp);
    }
    if imports_pymavlink(&python) {
        Ok(python)
    } else {
        Err(format!("{} does not import pymavlink", python.display()))
    }
}

/// A Python interpreter that imports pymavlink (panics, saying why, when
/// none can be had: python3 missing, or pip unable to install).
pub fn python() -> PathBuf {
    static PY: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let r = PY.get_or_init(|| {
        if let Some(p) = std::env::var_os("FLOWSHADOW_PYTHON") {
            let p = PathBuf::from(p);
            return if imports_pymavlink(&p) {
                Ok(p)
            } else {
                Err(format!(
                    "FLOWSHADOW_PYTHON={} does not import pymavlink",
                    p.display()
                ))
            };
        }
        let system = PathBuf::from("python3");
        if imports_pymavlink(&system) {
            return Ok(system);
        }
        make_venv()
    });
    match r {
        Ok(p) => p.clone(),
        Err(e) => panic!("the pymavlink cross-checks need python3 (3.8 or newer) and pip: {e}"),
    }
}
