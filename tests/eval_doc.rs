//! docs/evaluation.md's tables are what `flowshadow eval --markdown` writes:
//! the command run into a copy of the committed file must leave it as it
//! is, but for the `timing` section (wall-clock time, different every run).
//!
//! The run is the whole of `eval --geometry --fit2-average 25`: about 44 s
//! as the debug build `cargo test` runs (36-41 s as a release build, on a
//! busy day) on the project's 2-core machine. The document's figures are the full run's,
//! so a shorter run could not check them; the debug build's figures are the
//! release build's to the digit.

use std::path::Path;
use std::process::Command;

/// The command that writes the document, without `--markdown FILE`.
const ARGS: [&str; 4] = ["eval", "--geometry", "--fit2-average", "25"];

/// The document's lines, numbered from 1, without those of its `timing`
/// section (its markers are kept).
fn without_timing(doc: &str) -> Vec<(usize, &str)> {
    let mut out = vec![];
    let mut timing = false;
    for (i, l) in doc.lines().enumerate() {
        if timing && l.trim() == "<!-- eval:end -->" {
            timing = false;
        }
        if !timing {
            out.push((i + 1, l));
        }
        if l.trim() == "<!-- eval:begin timing -->" {
            timing = true;
        }
    }
    out
}

#[test]
fn docs_evaluation_md_is_what_eval_writes() {
    let doc = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/evaluation.md");
    let committed = std::fs::read_to_string(&doc).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("evaluation.md");
    std::fs::write(&copy, &committed).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_flowshadow"))
        .args(ARGS)
        .arg("--markdown")
        .arg(&copy)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let written = std::fs::read_to_string(&copy).unwrap();
    // The sections were written (and only the timing is left out below).
    for s in ["table1", "fits", "geometry"] {
        let head = format!("<!-- eval:begin {s} -->\n`flowshadow eval");
        assert!(
            written.contains(&head),
            "no section {s} in what eval wrote:\n{written}"
        );
    }
    assert!(written.contains("<!-- eval:begin timing -->\nThe run that last wrote this file"));
    let (a, b) = (without_timing(&committed), without_timing(&written));
    if let Some((x, y)) = a.iter().zip(&b).find(|(x, y)| x.1 != y.1) {
        panic!(
            "docs/evaluation.md is not what `flowshadow {} --markdown` writes; first at its line {}:\n\
             committed: {}\n\
             written:   {}\n\
             (cargo run --release -- {} --markdown docs/evaluation.md writes it; then read the prose \
             around what changed)",
            ARGS.join(" "),
            x.0,
            x.1,
            y.1,
            ARGS.join(" ")
        );
    }
    assert_eq!(
        a.len(),
        b.len(),
        "docs/evaluation.md: as many lines as eval writes"
    );
}

/// The comparison ignores the timing section and nothing else.
#[test]
fn only_the_timing_section_is_left_out() {
    let doc = "a\n<!-- eval:begin timing -->\nwall time 1 s\n<!-- eval:end -->\n\
               <!-- eval:begin fits -->\n| 1 |\n<!-- eval:end -->\n";
    let kept: Vec<&str> = without_timing(doc).into_iter().map(|l| l.1).collect();
    assert_eq!(
        kept,
        [
            "a",
            "<!-- eval:begin timing -->",
            "<!-- eval:end -->",
            "<!-- eval:begin fits -->",
            "| 1 |",
            "<!-- eval:end -->"
        ]
    );
}
