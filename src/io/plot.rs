//! SVG figures of `eval`, drawn with plotters.
//!
//! - `headings.svg`: estimated against true headings (Table I and the
//!   single sensor);
//! - `array_vectors.svg`: each whisker's mean calibrated vector under one
//!   and two flows, like the paper's Fig. singleFlow;
//! - `occlusion.svg`: the response ratio against %occ, with `1 - 0.8*occ`;
//! - `spacing.svg`: the ratio at full occlusion against spacing.

use crate::eval::EvalReport;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct PlotError {
    /// The figure.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

type Res = Result<(), Box<dyn std::error::Error>>;
type Figure = fn(&EvalReport, &Path) -> Res;
type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A captioned chart with labelled axes.
fn chart<'a, 'b>(
    root: &'a DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
    caption: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    x_desc: &str,
    y_desc: &str,
) -> Result<Chart<'a, 'b>, Box<dyn std::error::Error>> {
    let mut c = ChartBuilder::on(root)
        .caption(caption, (FONT, 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(x, y)?;
    c.configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FONT, 15))
        .draw()?;
    Ok(c)
}

/// The legend box.
fn legend<'a, 'b: 'a>(c: &mut Chart<'a, 'b>, position: SeriesLabelPosition) -> Res {
    c.configure_series_labels()
        .position(position)
        .label_font((FONT, 15))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

const FONT: &str = "sans-serif";

fn headings(r: &EvalReport, path: &Path) -> Res {
    let root = SVGBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = chart(
        &root,
        "Estimated against true heading (deg)",
        -180f64..180f64,
        -180f64..180f64,
        "true heading (deg)",
        "estimated heading (deg)",
    )?;
    chart.draw_series(LineSeries::new(
        vec![(-180.0, -180.0), (180.0, 180.0)],
        BLACK.stroke_width(1),
    ))?;
    let series: [(&str, RGBColor); 3] = [
        ("method1 phi2", BLUE),
        ("method2 phi1", RED),
        ("method2 phi2", GREEN),
    ];
    for (name, color) in series {
        // Every 20th sample keeps the file small and the cloud readable.
        let pts: Vec<(f64, f64)> = r
            .table1_points
            .iter()
            .filter(|p| p.0 == name)
            .step_by(20)
            .map(|p| (p.1, p.2))
            .collect();
        chart
            .draw_series(
                pts.iter()
                    .map(|&(x, y)| Circle::new((x, y), 2, color.mix(0.5).filled())),
            )?
            .label(format!("Table I, {name}"))
            .legend(move |(x, y)| Circle::new((x, y), 4, color.filled()));
    }
    chart
        .draw_series(
            r.sensor
                .points
                .iter()
                .map(|&(x, y)| Cross::new((x, y), 4, BLACK.stroke_width(2))),
        )?
        .label("single sensor, trial means")
        .legend(|(x, y)| Cross::new((x, y), 4, BLACK.stroke_width(2)));
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present()?;
    Ok(())
}

fn arrow(x0: f64, y0: f64, dx: f64, dy: f64) -> Vec<Vec<(f64, f64)>> {
    let (x1, y1) = (x0 + dx, y0 + dy);
    let len = dx.hypot(dy);
    if len < 1e-9 {
        return vec![];
    }
    let (ux, uy) = (dx / len, dy / len);
    let h = (len * 0.25).min(5.0);
    let back = |s: f64| (x1 - h * ux + s * h * 0.5 * -uy, y1 - h * uy + s * h * 0.5 * ux);
    vec![vec![(x0, y0), (x1, y1)], vec![back(1.0), (x1, y1), back(-1.0)]]
}

fn array_vectors(r: &EvalReport, path: &Path) -> Res {
    let root = SVGBackend::new(path, (1100, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    let titles = ["one flow: 0 deg, 6.5 m/s", "two flows: + 90 deg, 8.3 m/s"];
    for ((panel, vecs), title) in panels.iter().zip(&r.vectors).zip(titles) {
        // Plot y (right) horizontally and x (forward) up, as seen from above.
        let mut chart = ChartBuilder::on(panel)
            .caption(title, (FONT, 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-50f64..50f64, -50f64..50f64)?;
        chart
            .configure_mesh()
            .x_desc("y, right (mm)")
            .y_desc("x, forward (mm)")
            .label_style((FONT, 14))
            .draw()?;
        let scale = 12.0; // mm per calibrated unit
        for (k, &((px, py), (bx, by))) in vecs.iter().enumerate() {
            chart.draw_series(std::iter::once(Circle::new(
                (py, px),
                12,
                BLACK.mix(0.4).stroke_width(1),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{}", k + 1),
                (py - 4.0, px - 4.0),
                (FONT, 14),
            )))?;
            for seg in arrow(py, px, by * scale, bx * scale) {
                chart.draw_series(LineSeries::new(seg, BLUE.stroke_width(3)))?;
            }
        }
    }
    root.present()?;
    Ok(())
}

fn occlusion(r: &EvalReport, path: &Path) -> Res {
    let root = SVGBackend::new(path, (900, 650)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = chart(
        &root,
        "Response ratio |B_down| / |B_up| against occlusion",
        0f64..1f64,
        0f64..1.2f64,
        "occlusion (paper's Eqn., fraction)",
        "response ratio",
    )?;
    chart
        .draw_series(LineSeries::new(
            vec![(0.0, 1.0), (1.0, 0.2)],
            BLACK.stroke_width(2),
        ))?
        .label("paper: 1 - 0.8*occ")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    let colors = [BLUE, RED];
    for (o, color) in r.occlusion.iter().zip(colors) {
        chart
            .draw_series(
                o.points
                    .iter()
                    .map(|&(x, y)| Circle::new((x, y), 4, color.filled())),
            )?
            .label(format!(
                "sim, s = {:.0} mm: {:.2} - {:.2}*occ",
                o.spacing_mm, o.intercept, o.slope
            ))
            .legend(move |(x, y)| Circle::new((x, y), 4, color.filled()));
        chart.draw_series(LineSeries::new(
            vec![(0.0, o.intercept), (1.0, o.intercept - o.slope)],
            color.stroke_width(1),
        ))?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()?;
    Ok(())
}

fn spacing(r: &EvalReport, path: &Path) -> Res {
    let root = SVGBackend::new(path, (800, 550)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = chart(
        &root,
        "Response ratio at 100 % occlusion against spacing",
        28f64..52f64,
        0f64..0.8f64,
        "spacing s (mm)",
        "response ratio",
    )?;
    let pts: Vec<(f64, f64)> = r.spacing.iter().map(|p| (p.spacing_mm, p.ratio)).collect();
    chart.draw_series(LineSeries::new(pts.clone(), BLUE.stroke_width(2)))?;
    chart.draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 5, BLUE.filled())))?;
    root.present()?;
    Ok(())
}

/// Write the eval figures into `dir`; returns the files written.
pub fn eval_figures(r: &EvalReport, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(dir).map_err(|e| PlotError {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    let figures: [(&str, Figure); 4] = [
        ("headings.svg", headings),
        ("array_vectors.svg", array_vectors),
        ("occlusion.svg", occlusion),
        ("spacing.svg", spacing),
    ];
    let mut out = vec![];
    for (name, draw) in figures {
        let path = dir.join(name);
        draw(r, &path).map_err(|e| PlotError {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        out.push(path);
    }
    Ok(out)
}

/// Replay figures: wind direction (from) and speed over time, truth, ours
/// and the autopilot's. Returns the files written.
pub fn replay_figures(
    dir: &Path,
    truth: Option<nalgebra::Vector2<f64>>,
    ours: &[(f64, nalgebra::Vector2<f64>)],
    theirs: &[(f64, nalgebra::Vector2<f64>)],
    theirs_name: &str,
) -> Result<Vec<PathBuf>, PlotError> {
    let err = |path: &Path, e: &dyn std::fmt::Display| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| err(dir, &e))?;
    let t_max = ours.iter().chain(theirs).map(|p| p.0).fold(1.0, f64::max);
    let mut out = vec![];
    type Get = fn(&nalgebra::Vector2<f64>) -> f64;
    let panels: [(&str, &str, Get, (f64, f64)); 2] = [
        (
            "wind_direction.svg",
            "wind direction, from (deg)",
            |w| crate::core::frames::from_deg(w),
            (0.0, 360.0),
        ),
        ("wind_speed.svg", "wind speed (m/s)", |w| w.norm(), (0.0, 15.0)),
    ];
    for (name, label, get, range) in panels {
        let path = dir.join(name);
        let draw = || -> Res {
            let root = SVGBackend::new(&path, (1000, 500)).into_drawing_area();
            root.fill(&WHITE)?;
            let mut chart = chart(
                &root,
                label,
                0f64..t_max,
                range.0..range.1,
                "time since the log's first record (s)",
                label,
            )?;
            if let Some(t) = truth {
                let v = get(&t);
                chart
                    .draw_series(LineSeries::new(vec![(0.0, v), (t_max, v)], BLACK.stroke_width(2)))?
                    .label("truth")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
            }
            chart
                .draw_series(
                    theirs
                        .iter()
                        .map(|(t, w)| Circle::new((*t, get(w)), 2, RED.mix(0.6).filled())),
                )?
                .label(theirs_name.to_string())
                .legend(|(x, y)| Circle::new((x, y), 4, RED.filled()));
            chart
                .draw_series(
                    ours.iter()
                        .map(|(t, w)| Circle::new((*t, get(w)), 2, BLUE.mix(0.6).filled())),
                )?
                .label("flowshadow WIND_COV")
                .legend(|(x, y)| Circle::new((x, y), 4, BLUE.filled()));
            legend(&mut chart, SeriesLabelPosition::UpperRight)?;
            root.present()?;
            Ok(())
        };
        draw().map_err(|e| err(&path, &e))?;
        out.push(path);
    }
    Ok(out)
}

/// `blind --plot`: track2's accuracy against the time since the loss of
/// flow 1 (the seeded flight): the wind vector's RMS error and the 1 sigma
/// it reported, m/s, and the share of estimates with flow 1 more than 10
/// deg off.
pub fn blind_figure(r: &crate::eval::blind::BlindReport, dir: &Path) -> Result<PathBuf, PlotError> {
    let path = dir.join("blind_since_loss.svg");
    let err = |e: &dyn std::fmt::Display| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| err(&e))?;
    let mid = |b: &crate::eval::blind::SinceLoss| 0.5 * (b.from_s + b.to_s);
    let t_max = r.since_loss.last().map_or(1.0, |b| b.to_s);
    let y_max = r
        .since_loss
        .iter()
        .flat_map(|b| {
            [
                b.rms_wind_error_mps,
                b.reported_sigma_mps.min(5.0),
                1.0 - b.phi1_within_10,
            ]
        })
        .filter(|v| v.is_finite())
        .fold(0.5, f64::max)
        * 1.1;
    let draw = || -> Res {
        let root = SVGBackend::new(&path, (1000, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = chart(
            &root,
            &format!(
                "track2 after the loss of flow 1 (physics {}, seed {})",
                r.physics.name(),
                r.seed
            ),
            0f64..t_max,
            0f64..y_max,
            "time since the loss (s)",
            "m/s, or share",
        )?;
        type Get = fn(&crate::eval::blind::SinceLoss) -> f64;
        let series: [(&str, RGBColor, Get); 3] = [
            ("wind vector RMS error (m/s)", BLUE, |b| b.rms_wind_error_mps),
            ("reported 1 sigma (m/s)", GREEN, |b| b.reported_sigma_mps),
            ("flow 1 more than 10 deg off (share)", RED, |b| {
                1.0 - b.phi1_within_10
            }),
        ];
        for (name, color, get) in series {
            let pts: Vec<(f64, f64)> = r.since_loss.iter().map(|b| (mid(b), get(b).min(y_max))).collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            chart.draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 3, color.filled())))?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| err(&e))?;
    Ok(path)
}
