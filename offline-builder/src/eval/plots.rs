//! The report's figures, drawn with plotters into an RGB buffer and written as PNG with the
//! workspace's `image` (plotters' own encoder would pull a second `image` version). Text uses
//! DejaVu Sans, embedded (the `dejavu` crate), so a machine without fonts draws the same.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::Context;
use nalgebra::{Point3, Vector3};
use plotters::coord::Shift;
use plotters::prelude::*;
use plumb_bundle::{Bundle, view_kind};
use plumb_dataset::Dataset;
use plumb_report::{FrameReport, Method, ReplayReport};

use super::markdown::row_label;
use super::{Evidence, Variant};

const SIZE: (u32, u32) = (1000, 700);
const MAP_SIZE: (u32, u32) = (1000, 900);

/// The site from above: reference views and the query run's ground truth, in a plane
/// orthogonal to the estimated up direction.
pub struct Site {
    pub keyframes: Vec<(f64, f64)>,
    pub renders: Vec<(f64, f64)>,
    /// Query frame name and position, in the dataset's order.
    pub queries: Vec<(String, (f64, f64))>,
}

impl Site {
    /// Views from the bundle with renders, queries from the query run's pose files.
    pub fn of(bundle: &Path, query: &Dataset) -> anyhow::Result<Self> {
        let bundle = Bundle::open(bundle)?;
        let views = bundle.views()?;
        let poses: Vec<_> = views.iter().map(|v| (v.kind, v.pose())).collect();
        // Cameras are held roughly upright: up is against the mean of their y (down) axes.
        let down: Vector3<f64> = poses.iter().filter(|(k, _)| *k == view_kind::KEYFRAME).map(|(_, p)| p.rotation * Vector3::y()).sum();
        let up = if down.norm() > 1e-9 { -down.normalize() } else { Vector3::z() };
        let least_aligned =
            [Vector3::x(), Vector3::y(), Vector3::z()].into_iter().min_by(|a, b| a.dot(&up).abs().total_cmp(&b.dot(&up).abs())).expect("three axes");
        let e1 = (least_aligned - up * least_aligned.dot(&up)).normalize();
        let e2 = up.cross(&e1);
        let flat = |p: &Point3<f64>| (p.coords.dot(&e1), p.coords.dot(&e2));
        let of_kind = |kind: u32| poses.iter().filter(|(k, _)| *k == kind).map(|(_, p)| flat(&Point3::from(p.translation.vector))).collect();
        let mut queries = Vec::new();
        for f in query.frames() {
            if let Ok(Some(p)) = query.load_pose(f) {
                queries.push((f.name.clone(), flat(&Point3::from(p.translation.vector))));
            }
        }
        Ok(Site { keyframes: of_kind(view_kind::KEYFRAME), renders: of_kind(view_kind::RENDER), queries })
    }
}

/// Draws every figure into `dir`; returns their file names.
pub fn draw_all(evidence: &Evidence, dir: &Path) -> anyhow::Result<Vec<String>> {
    font()?;
    let mut files = Vec::new();
    let mut save = |name: String, size: (u32, u32), draw: &dyn Fn(&DrawingArea<BitMapBackend, Shift>) -> anyhow::Result<()>| -> anyhow::Result<()> {
        png(&dir.join(&name), size, draw)?;
        files.push(name);
        Ok(())
    };
    save("cumulative-rotation.png".into(), SIZE, &|area| cumulative(area, evidence, Axis::Rotation))?;
    save("cumulative-translation.png".into(), SIZE, &|area| cumulative(area, evidence, Axis::Translation))?;
    for &method in &methods(evidence) {
        if let Some((_, _, replay)) = evidence.replays.iter().find(|(m, v, _)| *m == method && *v == Variant::B) {
            let title = format!("{} with renders (b): query run by error ({} frames replayed)", method.label(), replay.queries);
            save(format!("map-{}.png", method.key()), MAP_SIZE, &|area| map(area, &evidence.site, replay, &title))?;
        }
        save(format!("latency-{}.png", method.key()), SIZE, &|area| latency(area, evidence, method))?;
    }
    Ok(files)
}

fn methods(evidence: &Evidence) -> Vec<Method> {
    let mut m: Vec<Method> = evidence.replays.iter().map(|(m, _, _)| *m).collect();
    m.dedup();
    m
}

/// DejaVu Sans as plotters' "sans-serif", registered once per process.
fn font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular()).is_ok());
    anyhow::ensure!(ok, "the embedded DejaVu Sans font did not load");
    Ok(())
}

fn png(path: &Path, (w, h): (u32, u32), draw: &dyn Fn(&DrawingArea<BitMapBackend, Shift>) -> anyhow::Result<()>) -> anyhow::Result<()> {
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let area = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        area.fill(&WHITE).map_err(plot_error)?;
        draw(&area).with_context(|| format!("drawing {}", path.display()))?;
        area.present().map_err(plot_error)?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).expect("the buffer is w x h x 3");
    img.save(path).with_context(|| format!("{}", path.display()))
}

/// The series labels in a framed, slightly transparent box.
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    font_size: u32,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(("sans-serif", font_size))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(plot_error)
}

fn plot_error<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plotting: {e}")
}

/// The colour of a configuration: blues for HGVL, oranges for SCR, darker with renders.
fn colour(method: Method, variant: Variant) -> RGBColor {
    match (method, variant) {
        (Method::Hgvl, Variant::A) => RGBColor(110, 160, 230),
        (Method::Hgvl, Variant::B) => RGBColor(20, 60, 160),
        (Method::Scr, Variant::A) => RGBColor(245, 170, 80),
        (Method::Scr, Variant::B) => RGBColor(190, 70, 10),
    }
}

#[derive(Clone, Copy)]
enum Axis {
    Rotation,
    Translation,
}

impl Axis {
    fn error(self, f: &FrameReport) -> Option<f64> {
        match self {
            Axis::Rotation => f.rot_err_deg,
            Axis::Translation => f.trans_err_m.map(|m| m * 100.0),
        }
    }
    fn range(self) -> (f64, f64) {
        match self {
            Axis::Rotation => (0.01, 30.0),
            Axis::Translation => (0.1, 1000.0),
        }
    }
    /// Ress et al.'s thresholds on this axis.
    fn thresholds(self) -> &'static [f64] {
        match self {
            Axis::Rotation => &[0.5, 1.5, 3.0, 5.0, 10.0],
            Axis::Translation => &[2.0, 5.0, 10.0, 50.0, 100.0],
        }
    }
    fn name(self) -> &'static str {
        match self {
            Axis::Rotation => "rotation error (degrees, log scale)",
            Axis::Translation => "translation error (cm, log scale)",
        }
    }
}

/// Share of the scored queries (failures never count) within each error, one curve per
/// configuration.
fn cumulative(area: &DrawingArea<BitMapBackend, Shift>, evidence: &Evidence, axis: Axis) -> anyhow::Result<()> {
    let (lo, hi) = axis.range();
    let title = match axis {
        Axis::Rotation => "Cumulative rotation error",
        Axis::Translation => "Cumulative translation error",
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 26))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(60)
        .build_cartesian_2d((lo..hi).log_scale(), 0f64..100.0)
        .map_err(plot_error)?;
    chart.configure_mesh().x_desc(axis.name()).y_desc("% of queries within").label_style(("sans-serif", 16)).draw().map_err(plot_error)?;
    for &t in axis.thresholds() {
        chart.draw_series(LineSeries::new([(t, 0.0), (t, 100.0)], RGBColor(200, 200, 200))).map_err(plot_error)?;
    }
    for (method, variant, replay) in &evidence.replays {
        let scored: Vec<&FrameReport> = replay.frames.iter().filter(|f| f.unscored.is_none()).collect();
        let mut errors: Vec<f64> = scored.iter().filter_map(|f| axis.error(f)).collect();
        errors.sort_by(f64::total_cmp);
        let n = scored.len().max(1) as f64;
        let mut points = vec![(lo, 0.0)];
        for (i, e) in errors.iter().enumerate() {
            let x = e.clamp(lo, hi);
            points.push((x, 100.0 * i as f64 / n));
            points.push((x, 100.0 * (i + 1) as f64 / n));
        }
        points.push((hi, 100.0 * errors.len() as f64 / n));
        let c = colour(*method, *variant);
        chart
            .draw_series(LineSeries::new(points, c.stroke_width(3)))
            .map_err(plot_error)?
            .label(format!("{} ({} queries)", row_label(*method, *variant), scored.len()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)));
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft, 18)
}

/// How a query frame ended, for the map's colours.
#[derive(Clone, Copy, PartialEq)]
enum Outcome {
    Fine,
    Coarse,
    Rough,
    Wrong,
    NoPose,
}

impl Outcome {
    fn of(f: &FrameReport) -> Option<Self> {
        if f.unscored.is_some() {
            return None;
        }
        let (Some(r), Some(t)) = (f.rot_err_deg, f.trans_err_m) else { return Some(Outcome::NoPose) };
        Some(if f.is_wrong() {
            Outcome::Wrong
        } else if r <= 1.5 && t <= 0.05 {
            Outcome::Fine
        } else if r <= 5.0 && t <= 0.5 {
            Outcome::Coarse
        } else {
            Outcome::Rough
        })
    }
    const ALL: [Outcome; 5] = [Outcome::Fine, Outcome::Coarse, Outcome::Rough, Outcome::Wrong, Outcome::NoPose];
    fn label(self) -> &'static str {
        match self {
            Outcome::Fine => "within 1.5 deg / 5 cm",
            Outcome::Coarse => "within 5 deg / 50 cm",
            Outcome::Rough => "within 10 deg / 1 m",
            Outcome::Wrong => "wrong: > 10 deg or > 1 m",
            Outcome::NoPose => "no pose",
        }
    }
    fn colour(self) -> RGBColor {
        match self {
            Outcome::Fine => RGBColor(30, 150, 60),
            Outcome::Coarse => RGBColor(230, 180, 0),
            Outcome::Rough => RGBColor(240, 120, 20),
            Outcome::Wrong => RGBColor(220, 0, 0),
            Outcome::NoPose => RGBColor(60, 60, 60),
        }
    }
}

/// Bounds of `points` grown so that a metre is as wide as it is high on a `size` canvas.
fn square_bounds(points: impl Iterator<Item = (f64, f64)>, (w, h): (u32, u32)) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in points {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return ((-1.0, 1.0), (-1.0, 1.0));
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(1.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let aspect = w as f64 / h as f64;
    let half_h = ((y1 - y0) / 2.0 + pad).max(((x1 - x0) / 2.0 + pad) / aspect);
    let half_w = half_h * aspect;
    ((cx - half_w, cx + half_w), (cy - half_h, cy + half_h))
}

fn map(area: &DrawingArea<BitMapBackend, Shift>, site: &Site, replay: &ReplayReport, title: &str) -> anyhow::Result<()> {
    let all = site.keyframes.iter().chain(&site.renders).copied().chain(site.queries.iter().map(|(_, p)| *p));
    let plot_size = (MAP_SIZE.0 - 90, MAP_SIZE.1 - 110);
    let ((x0, x1), (y0, y1)) = square_bounds(all, plot_size);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(45)
        .y_label_area_size(45)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(plot_error)?;
    chart.configure_mesh().x_desc("m").y_desc("m").label_style(("sans-serif", 14)).light_line_style(RGBColor(240, 240, 240)).draw().map_err(plot_error)?;
    let render_colour = RGBColor(170, 200, 235);
    chart
        .draw_series(site.renders.iter().map(|&p| Circle::new(p, 2, render_colour.filled())))
        .map_err(plot_error)?
        .label(format!("render ({})", site.renders.len()))
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, render_colour.filled()));
    let kf_colour = RGBColor(20, 60, 160);
    chart
        .draw_series(site.keyframes.iter().map(|&p| TriangleMarker::new(p, 4, kf_colour.filled())))
        .map_err(plot_error)?
        .label(format!("keyframe ({})", site.keyframes.len()))
        .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 4, kf_colour.filled()));
    let position = |name: &str| site.queries.iter().find(|(n, _)| n == name).map(|(_, p)| *p);
    chart.draw_series(LineSeries::new(site.queries.iter().map(|(_, p)| *p), RGBColor(190, 190, 190))).map_err(plot_error)?;
    for outcome in Outcome::ALL {
        let c = outcome.colour();
        let points: Vec<(f64, f64)> = replay.frames.iter().filter(|f| Outcome::of(f) == Some(outcome)).filter_map(|f| position(&f.name)).collect();
        let count = points.len();
        let anno = if outcome == Outcome::NoPose {
            chart.draw_series(points.into_iter().map(|p| Cross::new(p, 5, c.stroke_width(2)))).map_err(plot_error)?
        } else {
            let r = if outcome == Outcome::Wrong { 6 } else { 4 };
            chart.draw_series(points.into_iter().map(|p| Circle::new(p, r, c.filled()))).map_err(plot_error)?
        };
        anno.label(format!("query {} ({count})", outcome.label())).legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight, 15)
}

/// Histogram of per-query latency, (a) and (b) overlaid.
fn latency(area: &DrawingArea<BitMapBackend, Shift>, evidence: &Evidence, method: Method) -> anyhow::Result<()> {
    let series: Vec<(Variant, Vec<f64>)> = evidence
        .replays
        .iter()
        .filter(|(m, _, _)| *m == method)
        .map(|(_, v, r)| (*v, r.frames.iter().map(|f| f.latency_ms).filter(|l| *l > 0.0 && l.is_finite()).collect()))
        .collect();
    let max = series.iter().flat_map(|(_, l)| l.iter().copied()).fold(1.0f64, f64::max) * 1.05;
    const BINS: usize = 40;
    let width = max / BINS as f64;
    let counts: Vec<(Variant, Vec<usize>)> = series
        .iter()
        .map(|(v, l)| {
            let mut c = vec![0usize; BINS];
            for x in l {
                c[((x / width) as usize).min(BINS - 1)] += 1;
            }
            (*v, c)
        })
        .collect();
    let top = counts.iter().flat_map(|(_, c)| c.iter().copied()).max().unwrap_or(1).max(1) as f64 * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{} latency per query (this machine)", method.label()), ("sans-serif", 26))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..max, 0f64..top)
        .map_err(plot_error)?;
    chart.configure_mesh().x_desc("ms").y_desc("queries").label_style(("sans-serif", 16)).draw().map_err(plot_error)?;
    for (variant, c) in &counts {
        let colour = colour(method, *variant);
        let bars = c
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(i, n)| Rectangle::new([(i as f64 * width, 0.0), ((i + 1) as f64 * width, *n as f64)], colour.mix(0.55).filled()));
        chart
            .draw_series(bars)
            .map_err(plot_error)?
            .label(row_label(method, *variant))
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], colour.mix(0.55).filled()));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight, 18)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_bounds_keep_metres_square_and_contain_every_point() {
        let pts = [(0.0, 0.0), (10.0, 2.0)];
        let ((x0, x1), (y0, y1)) = square_bounds(pts.into_iter(), (1000, 500));
        assert!((((x1 - x0) / (y1 - y0)) - 2.0).abs() < 1e-9);
        for (x, y) in pts {
            assert!(x0 < x && x < x1 && y0 < y && y < y1);
        }
    }
}
