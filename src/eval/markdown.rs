//! `flowshadow eval --markdown FILE`: the report's figures as Markdown
//! tables, written into the generated sections of a document (as
//! docs/evaluation.md holds them). A section is the lines between
//!
//! ```text
//! <!-- eval:begin NAME -->
//! <!-- eval:end -->
//! ```
//!
//! each marker on a line of its own; everything outside the sections is
//! the author's and kept as it is. Each section starts with the command that
//! prints its figures. The `timing` section is wall-clock time, the one
//! part that differs from run to run.

use super::blind::{self, AFTER_S, LEG_S, TOLD_S};
use super::geometry::RESOLVED_DEG;
use super::occlusion::PAPER_SLOPE;
use super::{EvalReport, GeometryCell, Table1Row, SAMPLES};

/// The line that opens a section: this, the section's name, then ` -->`.
pub const BEGIN: &str = "<!-- eval:begin ";
/// The line that closes a section.
pub const END: &str = "<!-- eval:end -->";

/// The sections `fill` writes, and what each needs of the run.
const SECTIONS: [(&str, Needs); 13] = [
    ("experiments", Needs::Nothing),
    ("table1", Needs::Nothing),
    ("fits", Needs::Fits),
    ("speeds", Needs::Fits),
    ("as-blown", Needs::Fits),
    ("told", Needs::Fits),
    ("coverage", Needs::Fits),
    ("cells", Needs::Fits),
    ("fit2-average", Needs::Fit2Average),
    ("blind-table1", Needs::Fits),
    ("blind-flight", Needs::Fits),
    ("geometry", Needs::Geometry),
    ("timing", Needs::Nothing),
];

/// What a section needs of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Needs {
    Nothing,
    Fits,
    Fit2Average,
    Geometry,
}

impl Needs {
    fn option(self) -> &'static str {
        match self {
            Needs::Nothing => "",
            Needs::Fits => "the fits (not --paper-only)",
            Needs::Fit2Average => "--fit2-average N",
            Needs::Geometry => "--geometry",
        }
    }
}

/// What a run measures beyond the paper's experiments, to check a
/// document's sections against before it runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Has {
    /// The fits ran (not `--paper-only`).
    pub fits: bool,
    /// The opt-in temporal fit2 ran (`--fit2-average N`).
    pub fit2_average: bool,
    /// The geometry comparison ran (`--geometry`).
    pub geometry: bool,
}

impl Has {
    /// What `r` holds.
    pub fn of(r: &EvalReport) -> Self {
        Self {
            fits: r.fits,
            fit2_average: r.fit2_average.is_some(),
            geometry: !r.geometry.is_empty(),
        }
    }

    fn meets(self, n: Needs) -> bool {
        match n {
            Needs::Nothing => true,
            Needs::Fits => self.fits,
            Needs::Fit2Average => self.fit2_average,
            Needs::Geometry => self.geometry,
        }
    }
}

/// The commands that print each section's figures, named in its first line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Commands {
    /// The run's `flowshadow eval` with the options every figure depends
    /// on (seed, trials, config), e.g. `flowshadow eval`.
    pub eval: String,
    /// The same with `--geometry` (and its trials).
    pub geometry: String,
    /// The same with `--fit2-average N`.
    pub fit2_average: String,
    /// The whole run, as timed.
    pub run: String,
}

/// Why a document's sections cannot be written. Lines count from 1.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MarkdownError {
    /// A section name `fill` does not write.
    #[error("line {line}: no section `{name}` (known: {known})")]
    Unknown {
        /// The begin marker's line.
        line: usize,
        /// Its name.
        name: String,
        /// The names there are.
        known: String,
    },
    /// A begin marker with no end before the next begin or the file's end.
    #[error("line {line}: section `{name}` has no `{END}`")]
    Unclosed {
        /// The begin marker's line.
        line: usize,
        /// Its name.
        name: String,
    },
    /// An end marker outside any section.
    #[error("line {line}: `{END}` outside a section")]
    Stray {
        /// Its line.
        line: usize,
    },
    /// A section whose figures the run does not measure.
    #[error("line {line}: section `{name}` needs {option}")]
    Needs {
        /// The begin marker's line.
        line: usize,
        /// Its name.
        name: String,
        /// The option it needs.
        option: &'static str,
    },
    /// A document with no sections at all.
    #[error("no `{BEGIN}NAME -->` sections")]
    Empty,
}

/// A section of a document: its name, and the (0-based) lines of its
/// begin and end markers.
struct Span {
    name: String,
    begin: usize,
    end: usize,
}

/// The sections of `doc`, checked against what the run measures.
fn spans(doc: &str, has: Has) -> Result<Vec<Span>, MarkdownError> {
    let mut out = vec![];
    let mut open: Option<(usize, String)> = None;
    for (i, line) in doc.lines().enumerate() {
        let l = line.trim();
        if let Some(name) = l.strip_prefix(BEGIN).and_then(|r| r.strip_suffix("-->")) {
            if let Some((line, name)) = open.take() {
                return Err(MarkdownError::Unclosed { line: line + 1, name });
            }
            let name = name.trim().to_string();
            let Some(&(_, needs)) = SECTIONS.iter().find(|s| s.0 == name) else {
                let known: Vec<&str> = SECTIONS.iter().map(|s| s.0).collect();
                return Err(MarkdownError::Unknown {
                    line: i + 1,
                    name,
                    known: known.join(", "),
                });
            };
            if !has.meets(needs) {
                return Err(MarkdownError::Needs {
                    line: i + 1,
                    name,
                    option: needs.option(),
                });
            }
            open = Some((i, name));
        } else if l == END {
            let Some((begin, name)) = open.take() else {
                return Err(MarkdownError::Stray { line: i + 1 });
            };
            out.push(Span { name, begin, end: i });
        }
    }
    if let Some((line, name)) = open {
        return Err(MarkdownError::Unclosed { line: line + 1, name });
    }
    if out.is_empty() {
        return Err(MarkdownError::Empty);
    }
    Ok(out)
}

/// Check `doc`'s sections before a run that measures `has`.
pub fn check(doc: &str, has: Has) -> Result<(), MarkdownError> {
    spans(doc, has).map(|_| ())
}

/// `doc` with every section's lines replaced by the figures of `r`.
pub fn fill(doc: &str, r: &EvalReport, cmds: &Commands) -> Result<String, MarkdownError> {
    let spans = spans(doc, Has::of(r))?;
    let lines: Vec<&str> = doc.lines().collect();
    let mut out = String::with_capacity(doc.len());
    let mut next = 0;
    for s in &spans {
        for l in &lines[next..=s.begin] {
            out += l;
            out.push('\n');
        }
        out += &section(&s.name, r, cmds);
        next = s.end;
    }
    for l in &lines[next..] {
        out += l;
        out.push('\n');
    }
    Ok(out)
}

/// One section's Markdown, ending in a newline.
fn section(name: &str, r: &EvalReport, c: &Commands) -> String {
    match name {
        "experiments" => experiments(r, c),
        "table1" => table1(r, c),
        "fits" => fits(r, c),
        "speeds" => speeds(r, c),
        "as-blown" => as_blown(r, c),
        "told" => told(r, c),
        "coverage" => coverage(r, c),
        "cells" => cells(r, c),
        "fit2-average" => fit2_average(r, c),
        "blind-table1" => blind_table1(r, c),
        "blind-flight" => blind_flight(r, c),
        "geometry" => geometry(r, c),
        "timing" => timing(r, c),
        _ => unreachable!("spans() knows only SECTIONS"),
    }
}

/// A figure to `p` decimals, `-` where there is none.
fn f(v: f64, p: usize) -> String {
    if v.is_finite() {
        format!("{v:.p$}")
    } else {
        "-".into()
    }
}

/// `a / b` to 2 decimals, `-` where there is none.
fn ratio(a: f64, b: f64) -> String {
    if b > 0.0 && a.is_finite() {
        format!("{:.2}", a / b)
    } else {
        "-".into()
    }
}

/// A Markdown table: its header as it reads (`a | b | c`), then rows.
fn table(head: &str, rows: impl IntoIterator<Item = Vec<String>>) -> String {
    let n = head.split(" | ").count();
    let mut s = format!("| {head} |\n|{}\n", " --- |".repeat(n));
    for r in rows {
        s += &format!("| {} |\n", r.join(" | "));
    }
    s
}

/// The caption: which command prints the figures (and in which of its
/// sections), the run's seed and trials, and what the table holds.
fn caption(cmd: &str, section: &str, what: &str, r: &EvalReport) -> String {
    format!(
        "`{cmd}`, {section} (seed {}, {} trials of {SAMPLES} samples per cell): {what}.\n\n",
        r.seed, r.trials
    )
}

/// A table of Table I's groups: alpha, v1/v2, then `head`'s columns, each
/// row's from `cells`.
fn groups(r: &EvalReport, head: &str, cells: impl Fn(&Table1Row) -> Vec<String>) -> String {
    let rows = r.table1.iter().map(|row| {
        let mut v = vec![format!("{:.0}", row.alpha_deg), format!("{:.1}", row.ratio)];
        v.extend(cells(row));
        v
    });
    table(&format!("alpha | v1/v2 | {head}"), rows)
}

/// A share as a percentage.
fn pc(share: f64) -> String {
    format!("{:.1} %", 100.0 * share)
}

fn experiments(r: &EvalReport, c: &Commands) -> String {
    let paper = format!("1 - {PAPER_SLOPE:.1} occ");
    let sensor = format!(
        "{:.2} deg (per filtered sample; {:.2} of trial means)",
        r.sensor.rmse_deg, r.sensor.trial_mean_rmse_deg
    );
    let mut rows = vec![vec![
        "single-sensor heading RMSE, 6.5 m/s".into(),
        sensor,
        format!("{:.2} deg", r.sensor.paper_deg),
    ]];
    for o in &r.occlusion {
        rows.push(vec![
            format!("occlusion, s = {:.0} mm", o.spacing_mm),
            format!("ratio = {:.2} - {:.2} occ", o.intercept, o.slope),
            paper.clone(),
        ]);
    }
    let spacings: Vec<String> = r.spacing.iter().map(|p| format!("{:.0}", p.spacing_mm)).collect();
    let ratios: Vec<String> = r.spacing.iter().map(|p| format!("{:.2}", p.ratio)).collect();
    rows.push(vec![
        format!("full-occlusion ratio, s = {} mm", spacings.join("/")),
        ratios.join(" / "),
        "rises with s".into(),
    ]);
    caption(&c.eval, "sections 1-3", "the paper's bench experiments", r)
        + &table("experiment | simulator | paper", rows)
}

fn table1(r: &EvalReport, c: &Commands) -> String {
    let head = "Method 1 phi2 | Method 2 phi1 | Method 2 phi2";
    caption(&c.eval, "section 4", "heading RMSE in degrees, ours | paper", r)
        + &groups(r, head, |row| {
            let ours = [row.m1_phi2, row.m2_phi1, row.m2_phi2];
            let paper = |k: usize| row.paper.map_or("-".into(), |p| format!("{:.1}", p[k]));
            (0..3)
                .map(|k| format!("{} \\| {}", f(ours[k], 1), paper(k)))
                .collect()
        })
}

fn fits(r: &EvalReport, c: &Commands) -> String {
    let what = "heading RMSE against the set points, deg; ratio = fit1 / Method 1; CRB = Cramér-Rao \
                bound; two-flow = share of fit2 estimates that chose two flows";
    let head = "M1 phi2 | fit1 phi2 | ratio | CRB | fit1/CRB | M2 phi1 | fit2 phi1 | M2 phi2 | \
                fit2 phi2 | CRB phi1, phi2 | two-flow";
    caption(&c.eval, "section 6", what, r)
        + &groups(r, head, |row| {
            let t = &row.fit;
            vec![
                f(row.m1_phi2, 1),
                f(t.fit1_phi2, 1),
                ratio(t.fit1_phi2, row.m1_phi2),
                f(t.crb1_phi2, 1),
                ratio(t.fit1_phi2, t.crb1_phi2),
                f(row.m2_phi1, 1),
                f(t.fit2_phi1, 1),
                f(row.m2_phi2, 1),
                f(t.fit2_phi2, 1),
                format!("{}, {}", f(t.crb2_phi1, 1), f(t.crb2_phi2, 1)),
                pc(t.fit2_two),
            ]
        })
}

fn speeds(r: &EvalReport, c: &Commands) -> String {
    let what = "speed RMSE against the set points, m/s (v1 5.2 or 6.5, v2 7.3 or 8.3)";
    caption(&c.eval, "section 7", what, r)
        + &groups(r, "fit1 v2 | CRB | fit2 v1 | fit2 v2", |row| {
            let t = &row.fit;
            vec![f(t.fit1_v2, 2), f(t.crb1_v2, 2), f(t.fit2_v1, 2), f(t.fit2_v2, 2)]
        })
}

fn as_blown(r: &EvalReport, c: &Commands) -> String {
    let what = "RMSE against the flows as they blew, heading deg; ratio = fit1 / Method 1";
    let head = "M1 phi2 | fit1 phi2 | ratio | M2 phi1 | M2 phi2 | fit1 v2 (m/s)";
    caption(&c.eval, "section 7a", what, r)
        + &groups(r, head, |row| {
            let b = &row.as_blown;
            vec![
                f(b.m1_phi2, 1),
                f(b.fit1_phi2, 1),
                ratio(b.fit1_phi2, b.m1_phi2),
                f(b.m2_phi1, 1),
                f(b.m2_phi2, 1),
                f(b.fit1_v2, 2),
            ]
        })
}

fn told(r: &EvalReport, c: &Commands) -> String {
    let what = "RMSE against the set points, heading deg, speed m/s; Method 1 and fit1 told flow 1 \
                as it blew; ratio = fit1 / Method 1";
    let head = "floor phi2 | floor v2 | M1 phi2 | fit1 phi2 | ratio | fit1 v2";
    caption(&c.eval, "section 7b", what, r)
        + &groups(r, head, |row| {
            let t = &row.told;
            vec![
                f(t.floor_phi2, 1),
                f(t.floor_v2, 2),
                f(t.m1_phi2, 1),
                f(t.fit1_phi2, 1),
                ratio(t.fit1_phi2, t.m1_phi2),
                f(t.fit1_v2, 2),
            ]
        })
}

fn coverage(r: &EvalReport, c: &Commands) -> String {
    let k = &r.coverage;
    let what = "share of estimates inside their 95 % interval (|error| < 1.96 sigma); fit2's where \
                it chose two flows";
    let shares = [
        k.fit1_phi2,
        k.fit1_v2,
        k.fit2_phi1,
        k.fit2_phi2,
        k.fit2_v1,
        k.fit2_v2,
    ];
    let mut row = vec![k.samples.to_string()];
    row.extend(shares.iter().map(|&v| f(v, 3)));
    let head = "Table I estimates | fit1 phi2 | fit1 v2 | fit2 phi1 | fit2 phi2 | fit2 v1 | fit2 v2";
    caption(&c.eval, "section 8", what, r) + &table(head, [row])
}

fn cells(r: &EvalReport, c: &Commands) -> String {
    let cmd = format!("{} --per-cell", c.eval);
    let what = "heading RMSE deg, v2 RMSE m/s, CRB 1 sigma";
    let head = "phi1 | alpha | v1 | v2 | M1 phi2 | fit1 phi2 | CRB | fit1 v2 | M2 phi1 | M2 phi2 | \
                fit2 phi1 | fit2 phi2 | CRB phi1, phi2 | fit2 v2";
    let rows = r.cells.iter().map(|k| {
        vec![
            format!("{:.0}", k.phi1_deg),
            format!("{:.0}", k.alpha_deg),
            format!("{:.1}", k.v1_mps),
            format!("{:.1}", k.v2_mps),
            f(k.m1_phi2, 1),
            f(k.fit1[0], 1),
            f(k.crb[0], 1),
            f(k.fit1[1], 2),
            f(k.m2[0], 1),
            f(k.m2[1], 1),
            f(k.fit2[0], 1),
            f(k.fit2[1], 1),
            format!("{}, {}", f(k.crb[1], 1), f(k.crb[2], 1)),
            f(k.fit2[2], 2),
        ]
    });
    "<details><summary>Table I cell by cell</summary>\n\n".to_string()
        + &caption(&cmd, "section 4a", what, r)
        + &table(head, rows)
        + "\n</details>\n"
}

fn fit2_average(r: &EvalReport, c: &Commands) -> String {
    let n = r.fit2_average.unwrap_or(0);
    let what =
        format!("fit2 with `[fit] average = {n}` (not comparable with Table I), heading RMSE deg, v2 m/s");
    let head = "fit2avg phi1 | fit2avg phi2 | fit2avg v2 | two-flow";
    caption(&c.fit2_average, "section 6's opt-in block", &what, r)
        + &groups(r, head, |row| {
            let t = &row.fit;
            vec![
                f(t.fit2a_phi1, 1),
                f(t.fit2a_phi2, 1),
                f(t.fit2a_v2, 2),
                pc(t.fit2a_two),
            ]
        })
}

fn blind_table1(r: &EvalReport, c: &Commands) -> String {
    let what = "Method 2 / fit2 / track2 in each cell, scored as `flowshadow blind` scores them; track2 \
                carries its state from window to window within a trial and is reset at the start of \
                each, so every trial is cold, as Method 2's and fit2's are; n = estimates scored; \
                both = share with both headings within 10 deg (one flow chosen: a miss); the heading \
                errors over the two-flow answers, deg; two-flow = share that chose two flows";
    let head = "n | both within 10 | median phi2 | RMSE phi1 | RMSE phi2 | two-flow";
    caption(&c.eval, "section 6b", what, r)
        + &groups(r, head, |row| {
            let share = |get| row.blind.joined(get, |x| format!("{:.0}", 100.0 * x)) + " %";
            let deg = |get| row.blind.joined(get, |x| f(x, 1));
            vec![
                row.blind.n(),
                share(|x| x.both_within_10),
                deg(|x| x.median_phi2_deg),
                deg(|x| x.rmse_phi1_deg),
                deg(|x| x.rmse_phi2_deg),
                share(|x| x.two_flows),
            ]
        })
}

fn blind_flight(r: &EvalReport, c: &Commands) -> String {
    let Some(fl) = &r.flight else {
        return "(not flown: `EvalOptions::flights` is 0)\n".into();
    };
    format!(
        "`{}`, section 10 (seed {}; the seeded flight of `flowshadow blind --seed {} --flights {}`: \
         {} flight(s) of {TOLD_S} s with flow 1 told, then {AFTER_S} s blind, flow 1 new every \
         {LEG_S} s; the config's wake model), scored after the loss.\n\n",
        c.eval, r.seed, r.seed, fl.flights, fl.flights
    ) + &blind::score_table(&blind::FLIGHT_ROWS, &fl.flight)
        + "\n"
        + &blind::reacquire_line(&fl.reacquire_s)
}

/// Each array's smallest |alpha| from which on `ok` holds for it and every
/// larger one: `2x2 15 deg, 3x3 none, ...`.
fn smallest(r: &EvalReport, ok: impl Fn(&GeometryCell) -> bool) -> String {
    let one = |cells: &[GeometryCell]| match cells.iter().rev().take_while(|c| ok(c)).count() {
        0 => "none".to_string(),
        n => format!("{:.0} deg", cells[cells.len() - n].alpha_deg),
    };
    let all: Vec<String> = r
        .geometry
        .iter()
        .map(|g| format!("{} {}", g.name, one(&g.cells)))
        .collect();
    all.join(", ")
}

fn geometry(r: &EvalReport, c: &Commands) -> String {
    let mut s = format!(
        "`{}`, section 9 (seed {}; the same flows on each array, each array with its own \
         turntable correction; every 5th sample scored): heading RMSE, deg.\n\n",
        c.geometry, r.seed
    );
    let alphas: Vec<String> = r.geometry[0]
        .cells
        .iter()
        .map(|c| format!("{:.0}", c.alpha_deg))
        .collect();
    let head = format!("alpha | {}", alphas.join(" | "));
    let grid = |cell: &dyn Fn(&GeometryCell) -> String| {
        let rows = r.geometry.iter().map(|g| {
            let mut v = vec![g.name.clone()];
            v.extend(g.cells.iter().map(cell));
            v
        });
        table(&head, rows)
    };
    s += "fit1 phi2:\n\n";
    s += &grid(&|c| f(c.fit1_phi2, 1));
    s += "\nfit2 phi1 / phi2, and the share of its estimates that chose two flows:\n\n";
    s += &grid(&|c| {
        format!(
            "{} / {} ({:.0} %)",
            f(c.fit2.0, 1),
            f(c.fit2.1, 1),
            100.0 * c.fit2_two
        )
    });
    let fit2 = smallest(r, |c| c.fit2.0 < RESOLVED_DEG && c.fit2.1 < RESOLVED_DEG);
    let fit1 = smallest(r, |c| c.fit1_phi2 < RESOLVED_DEG);
    s + &format!(
        "\nThe smallest alpha resolved, for it and every larger alpha: by fit2 (both headings under \
         {RESOLVED_DEG:.0} deg) {fit2}; by fit1 (phi2 under {RESOLVED_DEG:.0} deg) {fit1}.\n"
    )
}

fn timing(r: &EvalReport, c: &Commands) -> String {
    let build = if cfg!(debug_assertions) {
        "a debug build"
    } else {
        "a release build"
    };
    let k = &r.cost;
    let mut s = format!(
        "The run that last wrote this file, `{}` as {build}: wall time {:.1} s.\n",
        c.run, r.wall_s
    );
    if r.fits {
        s += &format!(
            "Per estimate inside it (Table I): Method 1 {:.2} us, Method 2 {:.2} us, fit1 {:.1} us, \
             fit2 {:.1} us, track2 {:.1} us.\n",
            k.method1_us, k.method2_us, k.fit1_us, k.fit2_us, k.track2_us
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{run, EvalOptions};

    fn cmds() -> Commands {
        Commands {
            eval: "flowshadow eval".into(),
            geometry: "flowshadow eval --geometry".into(),
            fit2_average: "flowshadow eval --fit2-average 5".into(),
            run: "flowshadow eval".into(),
        }
    }

    const ALL: Has = Has {
        fits: true,
        fit2_average: true,
        geometry: true,
    };

    #[test]
    fn markers_are_checked() {
        let doc = |s: &str| format!("# t\n{s}\nafter\n");
        assert_eq!(check(&doc("no sections"), ALL), Err(MarkdownError::Empty));
        assert!(matches!(
            check(&doc("<!-- eval:begin nope -->\n<!-- eval:end -->"), ALL),
            Err(MarkdownError::Unknown { line: 2, .. })
        ));
        assert!(matches!(
            check(&doc("<!-- eval:begin table1 -->\nx"), ALL),
            Err(MarkdownError::Unclosed { line: 2, .. })
        ));
        assert!(matches!(
            check(
                &doc("<!-- eval:begin table1 -->\n<!-- eval:begin fits -->\n<!-- eval:end -->"),
                ALL
            ),
            Err(MarkdownError::Unclosed { line: 2, .. })
        ));
        assert_eq!(
            check(&doc("<!-- eval:end -->"), ALL),
            Err(MarkdownError::Stray { line: 2 })
        );
        let geo = doc("<!-- eval:begin geometry -->\n<!-- eval:end -->");
        assert_eq!(
            check(
                &geo,
                Has {
                    geometry: false,
                    ..ALL
                }
            )
            .unwrap_err()
            .to_string(),
            "line 2: section `geometry` needs --geometry"
        );
        assert_eq!(check(&geo, ALL), Ok(()));
    }

    /// The sections' lines are replaced by the report's figures, the rest
    /// kept to the byte; filling again changes nothing, and a changed
    /// section is written back.
    #[test]
    fn fill_replaces_only_the_sections() {
        let r = run(&EvalOptions {
            trials: 1,
            seed: 3,
            fit2_average: Some(5),
            ..Default::default()
        });
        let doc = "# Title\n\nprose 1.0\n<!-- eval:begin table1 -->\nthe old line\n<!-- eval:end -->\n\
                   between\n  <!-- eval:begin coverage -->\n<!-- eval:end -->\n\
                   <!-- eval:begin fit2-average -->\n<!-- eval:end -->\n\
                   <!-- eval:begin blind-table1 -->\n<!-- eval:end -->\n\
                   <!-- eval:begin blind-flight -->\n<!-- eval:end -->\nend\n";
        let out = fill(doc, &r, &cmds()).unwrap();
        let head = "# Title\n\nprose 1.0\n<!-- eval:begin table1 -->\n\
                    `flowshadow eval`, section 4 (seed 3, 1 trials of 50 samples per cell)";
        assert!(out.starts_with(head), "{out}");
        assert!(!out.contains("the old line"));
        assert!(out.contains("\n<!-- eval:end -->\nbetween\n  <!-- eval:begin coverage -->\n"));
        assert!(out.ends_with("<!-- eval:end -->\nend\n"), "{out}");
        assert!(out.contains("| 90 | 0.6 | "), "{out}");
        assert!(out.contains("| Table I estimates | fit1 phi2 |"), "{out}");
        assert!(
            out.contains("`flowshadow eval --fit2-average 5`, section 6's opt-in block"),
            "{out}"
        );
        // Table I's blind columns, three estimators a cell, and the
        // seeded flight's table.
        let head = "| alpha | v1/v2 | n | both within 10 | median phi2 | RMSE phi1 | RMSE phi2 | two-flow |";
        assert!(out.contains(head), "{out}");
        assert!(
            out.contains("section 6b") && out.contains("Method 2 / fit2 / track2"),
            "{out}"
        );
        let row = out
            .lines()
            .find(|l| l.starts_with("| 135 | 0.6 | 200 | "))
            .unwrap();
        assert_eq!(row.matches(" / ").count(), 10, "{row}");
        assert!(
            out.contains("`flowshadow eval`, section 10 (seed 3; the seeded flight"),
            "{out}"
        );
        for name in crate::eval::blind::FLIGHT_ROWS {
            assert!(out.contains(&format!("| {name} | ")), "{out}");
        }
        assert!(out.contains("track2 finds flow 1 again after a change"), "{out}");
        assert_eq!(fill(&out, &r, &cmds()).unwrap(), out);
        let stale = out.replacen("| 90 | 0.6 | ", "| 90 | 0.6 | 1", 1);
        assert_ne!(stale, out);
        assert_eq!(fill(&stale, &r, &cmds()).unwrap(), out);
        // A report without the opt-in block cannot fill its section.
        let plain = run(&EvalOptions {
            trials: 1,
            seed: 3,
            flights: 0,
            ..Default::default()
        });
        assert!(matches!(
            fill(doc, &plain, &cmds()),
            Err(MarkdownError::Needs { line: 10, .. })
        ));
    }
}
