//! PNG figures of the study: share of missions finished against time, one mission's path
//! over its prior (as the paper's Naive-algorithm figure), the W/M sweep, the fleet's time to
//! find against its size, and the detector's operating curve.

use mission::grid::{CellId, Grid};
use plotters::prelude::*;
use std::path::Path;
use study::sim::MissionOutcome;
use thiserror::Error;

/// A figure could not be drawn or written.
#[derive(Debug, Error)]
#[error("cannot draw {path}: {reason}")]
pub struct PlotError {
    /// The file being written.
    pub path: String,
    /// What went wrong.
    pub reason: String,
}

fn plot_err<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

/// Line colours per series, distinguishable in print.
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Share of missions finished (target found) against mission time, one line per planner.
pub fn finished_vs_time(
    path: &Path,
    title: &str,
    series: &[(String, Vec<MissionOutcome>)],
) -> Result<(), PlotError> {
    let err = plot_err(path);
    let t_max = series
        .iter()
        .flat_map(|(_, o)| o.iter().filter(|o| o.found()).map(|o| o.time_s))
        .fold(1.0_f64, f64::max);
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max / 3600.0, 0.0..1.0)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc("mission time (h)")
        .y_desc("share of missions finished")
        .draw()
        .map_err(&err)?;
    for (k, (name, outcomes)) in series.iter().enumerate() {
        let n = outcomes.len().max(1) as f64;
        let mut times: Vec<f64> = outcomes
            .iter()
            .filter(|o| o.found())
            .map(|o| o.time_s / 3600.0)
            .collect();
        times.sort_by(f64::total_cmp);
        let mut points = vec![(0.0, 0.0)];
        for (i, t) in times.iter().enumerate() {
            points.push((*t, i as f64 / n));
            points.push((*t, (i + 1) as f64 / n));
        }
        points.push((t_max / 3600.0, times.len() as f64 / n));
        let colour = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(2)))
            .map_err(&err)?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}

/// One mission's path (the first `max_looks` photos) over its prior map, with the target.
pub fn path_over_prior(
    path: &Path,
    title: &str,
    grid: &Grid,
    prior: &[f64],
    cells: &[CellId],
    target: CellId,
    max_looks: usize,
) -> Result<(), PlotError> {
    let err = plot_err(path);
    let (w, h) = (
        grid.cols as f64 * grid.cell_w,
        grid.rows as f64 * grid.cell_h,
    );
    let root = BitMapBackend::new(path, (760, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..w, 0.0..h)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()
        .map_err(&err)?;
    let p_max = prior.iter().cloned().fold(f64::MIN_POSITIVE, f64::max);
    chart
        .draw_series((0..grid.len()).map(|cell| {
            let (c, r) = grid.col_row(cell);
            let v = (prior[cell] / p_max).sqrt();
            let shade = (255.0 * (1.0 - v)) as u8;
            let x0 = c as f64 * grid.cell_w;
            let y0 = r as f64 * grid.cell_h;
            Rectangle::new(
                [(x0, y0), (x0 + grid.cell_w, y0 + grid.cell_h)],
                RGBColor(255, shade, shade).filled(),
            )
        }))
        .map_err(&err)?;
    let shown = &cells[..cells.len().min(max_looks)];
    chart
        .draw_series(LineSeries::new(
            std::iter::once(grid.centre(0)).chain(shown.iter().map(|&c| grid.centre(c))),
            RGBColor(20, 60, 160).stroke_width(2),
        ))
        .map_err(&err)?;
    let (tx, ty) = grid.centre(target);
    chart
        .draw_series(std::iter::once(Cross::new(
            (tx, ty),
            8,
            BLACK.stroke_width(3),
        )))
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}

/// Ratio of windowing to Zigzag mean time against W, one line per cell count M.
pub fn sweep(path: &Path, lines: &[(usize, Vec<(usize, f64)>)]) -> Result<(), PlotError> {
    let series: Vec<(String, Vec<(f64, f64)>)> = lines
        .iter()
        .map(|(m, points)| {
            let pts = points.iter().map(|&(w, r)| (w as f64, r)).collect();
            (format!("M = {m}"), pts)
        })
        .collect();
    line_chart(
        path,
        "windowing / zigzag mean time to find",
        ("window W (cells)", "time ratio"),
        &series,
    )
}

/// A fleet's time to find over one vehicle's against the number of vehicles, one line per
/// mode (and the fleet floor, and the ideal 1/N).
pub fn fleet(
    path: &Path,
    title: &str,
    lines: &[(String, Vec<(usize, f64)>)],
) -> Result<(), PlotError> {
    let series: Vec<(String, Vec<(f64, f64)>)> = lines
        .iter()
        .map(|(name, points)| {
            let pts = points.iter().map(|&(n, r)| (n as f64, r)).collect();
            (name.clone(), pts)
        })
        .collect();
    line_chart(
        path,
        title,
        ("vehicles N", "mean time to find / one vehicle's (paired)"),
        &series,
    )
}

/// Lines with their points marked, from x = 0.5 below the first point, y from 0.
fn line_chart(
    path: &Path,
    title: &str,
    (x_desc, y_desc): (&str, &str),
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<(), PlotError> {
    let err = plot_err(path);
    let points = || series.iter().flat_map(|(_, p)| p.iter().copied());
    let x_max = points().map(|(x, _)| x).fold(1.0_f64, f64::max);
    let y_max = points().map(|(_, y)| y).fold(0.1_f64, f64::max);
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.5..x_max + 0.5, 0.0..y_max * 1.1)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .draw()
        .map_err(&err)?;
    for (k, (name, pts)) in series.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
            .map_err(&err)?
            .label(name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
            .map_err(&err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}

/// Mean time to find against the detector's threshold (`planner operating-point`), the chosen
/// threshold marked.
pub fn operating_curve(
    path: &Path,
    title: &str,
    points: &[(f64, f64)],
    chosen: f64,
) -> Result<(), PlotError> {
    let err = plot_err(path);
    let t_max = points.iter().map(|&(_, t)| t).fold(1.0_f64, f64::max);
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(&err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, 0.0..t_max * 1.1)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc("threshold on the calibrated target probability")
        .y_desc("mean time to find (s, censored)")
        .draw()
        .map_err(&err)?;
    let colour = PALETTE[0];
    chart
        .draw_series(LineSeries::new(points.to_vec(), colour.stroke_width(2)))
        .map_err(&err)?;
    chart
        .draw_series(points.iter().map(|&p| Circle::new(p, 4, colour.filled())))
        .map_err(&err)?;
    let marker = PALETTE[3];
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(chosen, 0.0), (chosen, t_max * 1.1)],
            marker.stroke_width(2),
        )))
        .map_err(&err)?
        .label(format!("chosen: {chosen}"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], marker.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}
