//! PNG plots of the trade, per map: error against time per sample, against memory and against
//! build (training) time, on log-log axes, with the Pareto front (no other method is better on
//! both axes) joined and marked.
//!
//! The error is the render relMSE at equal spp when a scene was rendered, KL(F||I) otherwise;
//! time per sample is the render's wall time per camera sample, or one sampler call per sample
//! without a scene.

use crate::error::{EvalError, Result};
use crate::pictures;
use crate::report::Report;
use crate::row::Row;
use plotters::prelude::*;
use std::sync::Once;

const SIZE: (u32, u32) = (760, 480);

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// One axis pair of a plot.
struct Axes {
    file: &'static str,
    title: &'static str,
    x_label: &'static str,
    x: fn(&Row, bool) -> Option<f64>,
}

fn error_of(r: &Row, scene: bool) -> Option<f64> {
    if scene {
        r.render_relmse_equal_spp
    } else {
        r.kl
    }
}

const AXES: [Axes; 3] = [
    Axes {
        file: "time",
        title: "error against time per sample",
        x_label: "time per sample (us)",
        x: |r, scene| {
            if scene {
                r.render_us_per_sample
            } else {
                r.sample_mps.map(|m| 1.0 / m)
            }
        },
    },
    Axes {
        file: "memory",
        title: "error against memory",
        x_label: "memory (bytes)",
        x: |r, _| r.memory_bytes.map(|b| b as f64),
    },
    Axes {
        file: "build",
        title: "error against build / training time",
        x_label: "build or training time (s)",
        x: |r, _| r.build_s,
    },
];

/// Indices of the points on the Pareto front (lower is better on both axes), sorted by x.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..points.len()).collect();
    idx.sort_by(|&a, &b| {
        points[a]
            .0
            .partial_cmp(&points[b].0)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(
                points[a]
                    .1
                    .partial_cmp(&points[b].1)
                    .unwrap_or(std::cmp::Ordering::Equal),
            )
    });
    let mut front = Vec::new();
    let mut best = f64::INFINITY;
    for i in idx {
        if points[i].1 < best {
            best = points[i].1;
            front.push(i);
        }
    }
    front
}

/// A tick label: plain decimals from 0.01 to 10^5, powers of ten outside.
fn tick(v: &f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if (0.01..1e5).contains(&a) {
        let s = format!("{v:.2}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.0e}")
    }
}

fn plot_one(map: &str, rows: &[&Row], axes: &Axes, scene: bool) -> Result<Option<Vec<u8>>> {
    let mut pts: Vec<(String, f64, f64)> = rows
        .iter()
        .filter_map(|r| {
            let x = (axes.x)(r, scene)?;
            let y = error_of(r, scene)?;
            (x.is_finite() && y.is_finite() && x > 0.0 && y >= 0.0)
                .then(|| (r.method.clone(), x, y))
        })
        .collect();
    if pts.is_empty() {
        return Ok(None);
    }
    // An error of exactly 0 (an exact sampler's KL) sits at the bottom of the log axis, marked.
    let min_pos = pts
        .iter()
        .map(|p| p.2)
        .filter(|&y| y > 0.0)
        .fold(f64::INFINITY, f64::min);
    let floor = if min_pos.is_finite() {
        min_pos / 10.0
    } else {
        1e-6
    };
    for p in &mut pts {
        if p.2 <= 0.0 {
            p.2 = floor;
            p.0.push_str(" (0)");
        }
    }
    register_font();
    let (w, h) = SIZE;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let err = |e: &dyn std::fmt::Display| EvalError::Other(format!("plot {map}: {e}"));
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let range = |v: &mut dyn Iterator<Item = f64>| {
            let v: Vec<f64> = v.collect();
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(0.0, f64::max);
            let (lo, hi) = if hi / lo < 10.0 {
                let mid = (hi * lo).sqrt();
                (mid / 4.0, mid * 4.0)
            } else {
                (lo / 2.0, hi * 2.0)
            };
            lo..hi
        };
        let xr = range(&mut pts.iter().map(|p| p.1));
        let yr = range(&mut pts.iter().map(|p| p.2));
        let y_label = if scene {
            "render relMSE (equal spp)"
        } else {
            "KL(F||I)"
        };
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("{map}: {}", axes.title), ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(xr.log_scale(), yr.log_scale())
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(axes.x_label)
            .y_desc(y_label)
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| err(&e))?;
        let xy: Vec<(f64, f64)> = pts.iter().map(|p| (p.1, p.2)).collect();
        let front = pareto_front(&xy);
        chart
            .draw_series(LineSeries::new(
                front.iter().map(|&i| xy[i]),
                ShapeStyle::from(&RGBColor(220, 90, 40)).stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label("Pareto front")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], RGBColor(220, 90, 40)));
        for (i, (name, x, y)) in pts.iter().enumerate() {
            let on_front = front.contains(&i);
            let color = if on_front {
                RGBColor(220, 90, 40)
            } else {
                RGBColor(40, 90, 180)
            };
            chart
                .draw_series(std::iter::once(Circle::new(
                    (*x, *y),
                    if on_front { 6 } else { 4 },
                    color.filled(),
                )))
                .map_err(|e| err(&e))?;
            chart
                .draw_series(std::iter::once(Text::new(
                    name.clone(),
                    (*x, *y),
                    ("sans-serif", 12).into_font().color(&BLACK),
                )))
                .map_err(|e| err(&e))?;
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    Ok(Some(pictures::rgb8_png(&buf, w as usize, h as usize)?))
}

/// Every plot of the report: `(file name, PNG bytes)`.
pub fn plots(report: &Report) -> Result<Vec<(String, Vec<u8>)>> {
    let scene = report.settings.scene.is_some();
    let mut out = Vec::new();
    for map in report.maps() {
        let rows: Vec<&Row> = report
            .rows
            .iter()
            .filter(|r| r.map == map && r.error.is_none())
            .collect();
        let stem = file_stem(&map);
        for axes in &AXES {
            if let Some(png) = plot_one(&map, &rows, axes, scene)? {
                out.push((format!("{stem}_{}.png", axes.file), png));
            }
        }
    }
    Ok(out)
}

/// The prefix of a map's plot files: its name with every character other than ASCII letters,
/// digits, `_` and `-` replaced by `_` (the page finds a map's plots by it).
pub fn file_stem(map: &str) -> String {
    map.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(&0.5), "0.5");
        assert_eq!(tick(&3000.0), "3000");
        assert_eq!(tick(&1e7), "1e7");
        assert_eq!(tick(&0.0001), "1e-4");
    }

    #[test]
    fn pareto_front_keeps_the_undominated_points() {
        let pts = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (4.0, 1.0), (0.5, 9.0)];
        assert_eq!(pareto_front(&pts), vec![4, 0, 1, 3]);
        assert!(pareto_front(&[]).is_empty());
    }

    #[test]
    fn a_plot_renders_with_text() {
        let rows = [
            Row {
                method: "pc".into(),
                kl: Some(1e-6),
                sample_mps: Some(5.0),
                memory_bytes: Some(6 << 20),
                build_s: Some(0.01),
                ..Row::default()
            },
            Row {
                method: "neural".into(),
                kl: Some(0.05),
                sample_mps: Some(0.2),
                memory_bytes: Some(150_000),
                build_s: Some(300.0),
                ..Row::default()
            },
        ];
        let refs: Vec<&Row> = rows.iter().collect();
        let png = plot_one("m", &refs, &AXES[1], false).unwrap().unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), SIZE);
        // Something besides the white background was drawn.
        let dark = img
            .pixels()
            .filter(|p| p[0] < 100 && p[1] < 100 && p[2] < 100)
            .count();
        assert!(dark > 500, "{dark}");
        // No finite point, no plot.
        let empty = [Row::default()];
        let e: Vec<&Row> = empty.iter().collect();
        assert!(plot_one("m", &e, &AXES[0], false).unwrap().is_none());
    }
}
