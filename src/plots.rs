//! PNG plots like the paper's Fig. 7: image tracking error, shape-flow prediction error,
//! bending and torsion energy over time, with and without planning, one panel row per task.
//!
//! Drawn with `plotters`' bitmap backend; text uses the DejaVu Sans Mono font committed in
//! `assets/fonts/` (Bitstream Vera licence beside it) through plotters' `ab_glyph` feature, so
//! no system font library is needed.

use std::path::Path;
use std::sync::Once;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use crate::series::Series;

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSansMono.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The font is compiled in; failing to parse it is a build defect, reported on first use.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One task's row: the trial plotted for each method.
#[derive(Debug, Clone)]
pub struct Fig7Row {
    /// Task number.
    pub task: u32,
    /// The planning trial's series.
    pub planning: Option<Series>,
    /// The no-planning trial's series.
    pub no_planning: Option<Series>,
}

/// Colour of the planning curves (blue).
pub const PLANNING: RGBColor = RGBColor(31, 90, 200);
/// Colour of the no-planning curves (red).
pub const NO_PLANNING: RGBColor = RGBColor(215, 50, 40);

type Pick = fn(&Series) -> &Vec<f64>;

/// One plotted series: legend label, colour, (t, value) points.
type Line<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

const PANELS: [(&str, &str, Pick); 4] = [
    ("image tracking error ||e||", "mm", |s| &s.e_mm),
    ("shape-flow prediction error", "1/(m s)", |s| {
        &s.shape_flow_error
    }),
    ("bending energy E_b", "mJ", |s| &s.bending_j),
    ("torsion energy E_t", "mJ", |s| &s.torsion_j),
];

fn points(s: &Series, pick: Pick, scale: f64) -> Vec<(f64, f64)> {
    s.t_s
        .iter()
        .zip(pick(s))
        .filter(|(t, v)| t.is_finite() && v.is_finite())
        .map(|(t, v)| (*t, v * scale))
        .collect()
}

/// The 99.5th percentile of the values (robust upper axis bound against single spikes).
fn upper(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 1.0;
    }
    v.sort_by(f64::total_cmp);
    let hi = v[((v.len() - 1) as f64 * 0.995).round() as usize];
    if hi > 0.0 {
        hi * 1.08
    } else {
        1.0
    }
}

/// Writes the Fig. 7 grid to `path` (PNG): one row per task, four panels per row.
pub fn fig7(path: &Path, rows: &[Fig7Row]) -> Result<()> {
    register_font();
    let (pw, ph) = (460u32, 300u32);
    let title_h = 50u32;
    let h = title_h + ph * rows.len().max(1) as u32;
    let root = BitMapBackend::new(path, (pw * 4, h)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("plotting {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (top, body) = root.split_vertically(title_h);
    top.draw(&Text::new(
        "Fig. 7 in the twin: with planning (blue) and without (red), first trial of each task",
        (12, 14),
        ("sans-serif", 22).into_font(),
    ))
    .map_err(|e| err(&e))?;
    let areas = body.split_evenly((rows.len().max(1), 4));
    for (r, row) in rows.iter().enumerate() {
        for (c, (name, unit, pick)) in PANELS.iter().enumerate() {
            let area = &areas[r * 4 + c];
            let scale = if *unit == "mJ" { 1e3 } else { 1.0 };
            let lines: Vec<Line> = [
                ("with planning", PLANNING, &row.planning),
                ("without planning", NO_PLANNING, &row.no_planning),
            ]
            .into_iter()
            .filter_map(|(label, col, s)| s.as_ref().map(|s| (label, col, points(s, *pick, scale))))
            .collect();
            let t_max = lines
                .iter()
                .flat_map(|(_, _, p)| p.iter().map(|q| q.0))
                .fold(1.0, f64::max);
            let all: Vec<f64> = lines
                .iter()
                .flat_map(|(_, _, p)| p.iter().map(|q| q.1))
                .collect();
            let y_max = upper(&all);
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("Task {}: {name}", row.task),
                    ("sans-serif", 15).into_font(),
                )
                .margin(8)
                .x_label_area_size(34)
                .y_label_area_size(58)
                .build_cartesian_2d(0.0..t_max, 0.0..y_max)
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc("t (s)")
                .y_desc(*unit)
                .label_style(("sans-serif", 12).into_font())
                .axis_desc_style(("sans-serif", 13).into_font())
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(|e| err(&e))?;
            if lines.is_empty() {
                area.draw(&Text::new(
                    "no data",
                    (pw as i32 / 2 - 30, ph as i32 / 2),
                    ("sans-serif", 14).into_font(),
                ))
                .map_err(|e| err(&e))?;
                continue;
            }
            for (label, col, pts) in lines {
                let clipped: Vec<(f64, f64)> =
                    pts.into_iter().map(|(t, v)| (t, v.min(y_max))).collect();
                chart
                    .draw_series(LineSeries::new(clipped, col.stroke_width(1)))
                    .map_err(|e| err(&e))?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2))
                    });
            }
            if c == 0 {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 12).into_font())
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()
                    .map_err(|e| err(&e))?;
            }
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// One panel of [`boxplots`]: a metric's values per controller.
#[derive(Debug, Clone)]
pub struct BoxPanel {
    /// Metric name.
    pub title: String,
    /// Unit (may be empty).
    pub unit: String,
    /// (controller, values); non-finite values are left out.
    pub groups: Vec<(String, Vec<f64>)>,
}

/// Colours of the controllers in the benchmark plots, in controller order.
pub const CONTROLLER_COLOURS: [RGBColor; 5] = [
    PLANNING,
    NO_PLANNING,
    RGBColor(40, 150, 60),
    RGBColor(140, 80, 170),
    RGBColor(120, 120, 120),
];

/// Quartiles (NumPy's linear interpolation) of sorted values.
fn quartiles(v: &[f64]) -> (f64, f64, f64) {
    let q = |p: f64| crate::stats::quantile_sorted(v, p);
    (q(0.25), q(0.5), q(0.75))
}

/// Writes box plots (median, quartiles, whiskers to the furthest point within 1.5 IQR, the
/// points beyond drawn singly) of each panel's metric per controller, four panels a row.
pub fn boxplots(path: &Path, panels: &[BoxPanel]) -> Result<()> {
    register_font();
    let cols = 4usize;
    let rows = panels.len().div_ceil(cols).max(1);
    let (pw, ph) = (360u32, 280u32);
    let title_h = 44u32;
    let root = BitMapBackend::new(path, (pw * cols as u32, title_h + ph * rows as u32))
        .into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("plotting {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (top, body) = root.split_vertically(title_h);
    top.draw(&Text::new(
        "Benchmark metrics per controller (box: quartiles and median; whiskers: 1.5 IQR)",
        (12, 12),
        ("sans-serif", 20).into_font(),
    ))
    .map_err(|e| err(&e))?;
    let areas = body.split_evenly((rows, cols));
    for (k, panel) in panels.iter().enumerate() {
        let area = &areas[k];
        let groups: Vec<(String, Vec<f64>)> = panel
            .groups
            .iter()
            .map(|(n, v)| {
                let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
                v.sort_by(f64::total_cmp);
                (n.clone(), v)
            })
            .collect();
        let all: Vec<f64> = groups.iter().flat_map(|g| g.1.iter().copied()).collect();
        let caption = if panel.unit.is_empty() {
            panel.title.clone()
        } else {
            format!("{} ({})", panel.title, panel.unit)
        };
        if all.is_empty() {
            area.draw(&Text::new(
                format!("{caption}: no data"),
                (20, ph as i32 / 2),
                ("sans-serif", 14).into_font(),
            ))
            .map_err(|e| err(&e))?;
            continue;
        }
        let (mut lo, mut hi) = (
            all.iter().copied().fold(f64::INFINITY, f64::min),
            all.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
        if hi - lo < 1e-12 {
            lo -= 0.5 * lo.abs().max(1.0);
            hi += 0.5 * hi.abs().max(1.0);
        }
        let pad = 0.06 * (hi - lo);
        let n = groups.len();
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 15).into_font())
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(58)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), (lo - pad)..(hi + pad))
            .map_err(|e| err(&e))?;
        let names: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
        chart
            .configure_mesh()
            .x_labels(n)
            .x_label_formatter(&|x: &f64| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
                    names[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .label_style(("sans-serif", 11).into_font())
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(&e))?;
        for (i, (_, v)) in groups.iter().enumerate() {
            if v.is_empty() {
                continue;
            }
            let col = CONTROLLER_COLOURS[i % CONTROLLER_COLOURS.len()];
            let x = i as f64;
            let (q1, med, q3) = quartiles(v);
            let iqr = q3 - q1;
            let wlo = v
                .iter()
                .copied()
                .find(|&y| y >= q1 - 1.5 * iqr)
                .unwrap_or(q1);
            let whi = v
                .iter()
                .rev()
                .copied()
                .find(|&y| y <= q3 + 1.5 * iqr)
                .unwrap_or(q3);
            let w = 0.3;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - w, q1), (x + w, q3)],
                    col.mix(0.25).filled(),
                )))
                .map_err(|e| err(&e))?;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - w, q1), (x + w, q3)],
                    col.stroke_width(2),
                )))
                .map_err(|e| err(&e))?;
            for seg in [
                vec![(x - w, med), (x + w, med)],
                vec![(x, q3), (x, whi)],
                vec![(x, q1), (x, wlo)],
                vec![(x - 0.5 * w, whi), (x + 0.5 * w, whi)],
                vec![(x - 0.5 * w, wlo), (x + 0.5 * w, wlo)],
            ] {
                chart
                    .draw_series(std::iter::once(PathElement::new(seg, col.stroke_width(2))))
                    .map_err(|e| err(&e))?;
            }
            let out: Vec<(f64, f64)> = v
                .iter()
                .copied()
                .filter(|&y| y < wlo || y > whi)
                .map(|y| (x, y))
                .collect();
            chart
                .draw_series(out.into_iter().map(|p| Circle::new(p, 3, col.filled())))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Writes the success-vs-anatomy-difficulty plot: each trial a point at its anatomy's
/// difficulty (total turning, turns) and outcome (1 success, 0 failure; controllers offset
/// vertically), with each controller's success rate in four equal-width difficulty bins.
pub fn difficulty(path: &Path, groups: &[(String, Vec<(f64, bool)>)]) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("plotting {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let xs: Vec<f64> = groups
        .iter()
        .flat_map(|g| g.1.iter().map(|p| p.0))
        .filter(|x| x.is_finite())
        .collect();
    let (mut lo, mut hi) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        lo -= 0.5;
        hi += 0.5;
    }
    // Bins of equal count (quartiles of the difficulties), so that no rate stands on one or
    // two anatomies; the axis is padded so the extreme points are not cut by it.
    let bins = 4usize;
    let mut sorted = xs.clone();
    sorted.sort_by(f64::total_cmp);
    let edges: Vec<f64> = (0..=bins)
        .map(|b| {
            if sorted.is_empty() {
                lo + (hi - lo) * b as f64 / bins as f64
            } else {
                sorted[((sorted.len() - 1) * b) / bins]
            }
        })
        .collect();
    let pad = 0.04 * (hi - lo);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Success vs anatomy difficulty (total centreline turning)",
            ("sans-serif", 20).into_font(),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((lo - pad)..(hi + pad), -0.1f64..1.15)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("difficulty (turns of 360 degrees)")
        .y_desc("success (points) / success rate per quartile (lines)")
        .label_style(("sans-serif", 12).into_font())
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| err(&e))?;
    for (i, (name, pts)) in groups.iter().enumerate() {
        let col = CONTROLLER_COLOURS[i % CONTROLLER_COLOURS.len()];
        let off = 0.025 * i as f64;
        chart
            .draw_series(pts.iter().filter(|p| p.0.is_finite()).map(|&(x, ok)| {
                Circle::new((x, if ok { 1.0 - off } else { off }), 4, col.filled())
            }))
            .map_err(|e| err(&e))?;
        let mut line = Vec::new();
        for b in 0..bins {
            let (a, z) = (edges[b], edges[b + 1]);
            let inb: Vec<(f64, bool)> = pts
                .iter()
                .filter(|p| p.0 >= a && (p.0 < z || (b + 1 == bins && p.0 <= z)))
                .copied()
                .collect();
            if !inb.is_empty() {
                let n = inb.len() as f64;
                line.push((
                    inb.iter().map(|p| p.0).sum::<f64>() / n,
                    inb.iter().filter(|p| p.1).count() as f64 / n,
                ));
            }
        }
        chart
            .draw_series(LineSeries::new(line, col.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13).into_font())
        .position(SeriesLabelPosition::LowerLeft)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_the_requested_size() {
        let s = |k: f64| Series {
            t_s: (0..300).map(|i| i as f64 * 0.1).collect(),
            e_mm: (0..300)
                .map(|i| k * (1.0 + (i as f64 * 0.1).sin()))
                .collect(),
            shape_flow_error: (0..300)
                .map(|i| {
                    if i % 3 == 0 {
                        k / (1.0 + i as f64)
                    } else {
                        f64::NAN
                    }
                })
                .collect(),
            bending_j: (0..300).map(|i| k * 1e-3 * i as f64).collect(),
            torsion_j: (0..300).map(|i| k * 1e-4 * i as f64).collect(),
        };
        let dir = std::env::temp_dir().join(format!("endotwin-plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("fig7.png");
        let rows = vec![
            Fig7Row {
                task: 1,
                planning: Some(s(1.0)),
                no_planning: Some(s(2.0)),
            },
            Fig7Row {
                task: 3,
                planning: None,
                no_planning: Some(s(1.5)),
            },
        ];
        fig7(&p, &rows).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // IHDR: width and height, big-endian, at bytes 16..24.
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), (4 * 460, 50 + 2 * 300));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn box_and_difficulty_plots_are_written() {
        let dir =
            std::env::temp_dir().join(format!("endotwin-boxplot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let panels: Vec<BoxPanel> = (0..5)
            .map(|k| BoxPanel {
                title: format!("m{k}"),
                unit: if k == 0 { String::new() } else { "s".into() },
                groups: vec![
                    ("a".into(), (0..20).map(|i| (i * k) as f64).collect()),
                    (
                        "b".into(),
                        if k == 4 { vec![] } else { vec![1.0, 2.0, 50.0] },
                    ),
                ],
            })
            .collect();
        let p = dir.join("box.png");
        boxplots(&p, &panels).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), (4 * 360, 44 + 2 * 280));
        let q = dir.join("difficulty.png");
        difficulty(
            &q,
            &[
                ("a".into(), vec![(1.0, true), (2.0, false), (3.5, true)]),
                ("b".into(), vec![(1.0, false)]),
            ],
        )
        .unwrap();
        assert_eq!(&std::fs::read(&q).unwrap()[1..4], b"PNG");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn upper_bound_ignores_a_single_spike() {
        let mut v: Vec<f64> = (0..1000).map(|i| (i % 10) as f64).collect();
        v.push(1e6);
        assert!(upper(&v) < 10.0 * 1.1);
        assert_eq!(upper(&[]), 1.0);
    }
}
