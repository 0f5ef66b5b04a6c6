//! Learning curves in the style of the paper's Fig. 3: eval success vs env steps, per group the
//! median over seeds with its interquartile band (or the other [`Band`]s), written as a PNG
//! (plotters' bitmap backend into memory, encoded by `png`) and a CSV of the aggregated curves.
//!
//! The figure: a title naming the task, the groups and the seeds; the data area with labelled
//! axes ("env steps", "eval success rate (N deterministic episodes)"); the legend in its own
//! column right of the data area, so it never covers a curve. When every group's median reaches
//! [`CUT_LEVEL`] and stays there, the x axis ends at [`CUT_FACTOR`] × the latest env step from
//! which a median stays there (never before any group's third evaluation), and the legend says
//! so; otherwise it shows every evaluation. The CSV always holds the whole curves.
//!
//! Text is rendered with `ab_glyph` from a TTF on the system: `$ERHER_FONT` if set, else
//! Debian's DejaVu Sans (`fonts-dejavu-core`, installed by `deploy/setup.sh`).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

use crate::run::curve::{Band, CurvePoint, aggregate_curve};
use crate::tools::runs::{self, Group, ToolError, csv_field};

/// Environment variable naming the TTF font to render text with.
pub(crate) const FONT_ENV: &str = "ERHER_FONT";
/// The default font (Debian `fonts-dejavu-core`).
pub(crate) const DEFAULT_FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
/// Size of the PNG in pixels.
pub(crate) const SIZE: (u32, u32) = (1200, 640);
/// Width of the legend column right of the data area.
const LEGEND_WIDTH: u32 = 290;
/// The x axis is cut when every group's median stays at or above this level...
pub(crate) const CUT_LEVEL: f64 = 0.95;
/// ... at this many times the latest env step from which a median does.
pub(crate) const CUT_FACTOR: f64 = 1.5;
/// The cut never hides any group's first this many evaluations.
pub(crate) const CUT_MIN_POINTS: usize = 3;

/// The band `plot` draws without `--band`.
pub(crate) const PLOT_DEFAULT_BAND: Band = Band::MinMax;

/// `erher-learner plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// The PNG to write; the aggregated curve goes next to it as FILE.csv.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// What the title starts with, before the groups (default: the task's gym id).
    #[arg(long)]
    pub(crate) title: Option<String>,
    #[command(flatten)]
    pub(crate) runs: runs::RunSelection,
}

/// Runs `plot`.
pub fn run(args: &PlotArgs) -> Result<(), ToolError> {
    let groups = runs::collect_groups(&args.runs.labels, &args.runs.dirs)?;
    let title = args.title.clone().or_else(|| runs::task_title(&groups));
    plot_groups(&groups, &args.out, args.runs.band.unwrap_or(PLOT_DEFAULT_BAND), title.as_deref())?;
    let runs: usize = groups.iter().map(|g| g.runs.len()).sum();
    println!(
        "wrote {} and {} ({} groups, {runs} runs)",
        args.out.display(),
        args.out.with_extension("csv").display(),
        groups.len()
    );
    Ok(())
}

/// The aggregated curves as CSV: `group,env_steps,mean,std,min,max,n_runs,median,q1,q3`.
pub(crate) fn curves_csv(curves: &[(String, Vec<CurvePoint>)]) -> String {
    let mut s = String::from("group,env_steps,mean,std,min,max,n_runs,median,q1,q3\n");
    for (label, c) in curves {
        let l = csv_field(label);
        for p in c {
            s.push_str(&format!(
                "{l},{},{},{},{},{},{},{},{},{}\n",
                p.env_steps, p.mean, p.std, p.min, p.max, p.n_runs, p.median, p.q1, p.q3
            ));
        }
    }
    s
}

/// "5 seeds each" when the groups agree, else "3–5 seeds per cell (see legend)".
fn seeds_phrase(sizes: &[usize]) -> String {
    let plural = |n: usize| if n == 1 { "1 seed".to_string() } else { format!("{n} seeds") };
    match sizes {
        [] => "no runs".to_string(),
        [n] => plural(*n),
        [n, rest @ ..] if rest.iter().all(|m| m == n) => format!("{} each", plural(*n)),
        _ => {
            let (lo, hi) = (sizes.iter().min().unwrap_or(&0), sizes.iter().max().unwrap_or(&0));
            format!("{lo}–{hi} seeds per cell (see legend)")
        }
    }
}

/// The figure title: `TASK: A vs B vs C — 5 seeds each, median and IQR over seeds`.
pub(crate) fn figure_title(prefix: Option<&str>, labels: &[&str], sizes: &[usize], band: Band) -> String {
    let cells = labels.join(" vs ");
    let head = match prefix {
        Some(p) if !cells.is_empty() => format!("{p}: {cells}"),
        Some(p) => p.to_string(),
        None => cells,
    };
    match sizes {
        // A single run (a launch's curve.png): no statistic over seeds to name.
        [1] => format!("{head} — one run"),
        [1, rest @ ..] if rest.iter().all(|&n| n == 1) => format!("{head} — one run each"),
        _ => format!("{head} — {}, {} and {} over seeds", seeds_phrase(sizes), band.line(), band.legend()),
    }
}

/// The y axis label: the evaluation's episode count when every run agrees on one.
pub(crate) fn y_label(groups: &[Group]) -> String {
    let mut counts = groups.iter().flat_map(|g| g.runs.iter().map(|r| r.eval_episodes));
    match counts.next().flatten() {
        Some(n) if counts.all(|c| c == Some(n)) => format!("eval success rate ({n} deterministic episodes)"),
        _ => "eval success rate (deterministic episodes)".to_string(),
    }
}

/// The x axis of a figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct XExtent {
    /// The largest env step shown.
    pub(crate) max: f64,
    /// Whether that is before the last evaluation (see the module header).
    pub(crate) cut: bool,
}

/// Where the x axis ends (see the module header): [`CUT_FACTOR`] × the latest env step from
/// which a group's median stays ≥ [`CUT_LEVEL`] to the end of its curve, if every group has one,
/// but at least every group's [`CUT_MIN_POINTS`]-th evaluation; else the last evaluation.
pub(crate) fn x_extent(curves: &[Vec<CurvePoint>]) -> XExtent {
    let last = curves.iter().filter_map(|c| c.last()).map(|p| p.env_steps).max().unwrap_or(0).max(1) as f64;
    let full = XExtent { max: last, cut: false };
    let held = |c: &Vec<CurvePoint>| -> Option<f64> {
        let from = c.iter().rposition(|p| p.median.is_nan() || p.median < CUT_LEVEL).map_or(0, |i| i + 1);
        c.get(from).map(|p| p.env_steps as f64)
    };
    let Some(latest) =
        curves.iter().map(held).collect::<Option<Vec<f64>>>().and_then(|v| v.into_iter().reduce(f64::max))
    else {
        return full;
    };
    let floor = curves
        .iter()
        .filter_map(|c| c.get(CUT_MIN_POINTS - 1).or(c.last()))
        .map(|p| p.env_steps as f64)
        .fold(0.0, f64::max);
    let max = (CUT_FACTOR * latest).max(floor);
    if max >= last { full } else { XExtent { max, cut: true } }
}

/// `(x, y)` of a curve up to `x_max`, ending with the linearly interpolated point at `x_max` when
/// the curve goes on past it (the lines are drawn straight between evaluations).
fn clip(points: &[(f64, f64)], x_max: f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = points.iter().copied().take_while(|p| p.0 <= x_max).collect();
    if let (Some(&a), Some(&b)) = (out.last(), points.get(out.len()))
        && a.0 < x_max
        && b.0 > a.0
    {
        out.push((x_max, a.1 + (b.1 - a.1) * (x_max - a.0) / (b.0 - a.0)));
    }
    out
}

/// Breaks `text` into lines no wider than `max` pixels as `measure` says, at spaces (a word
/// wider than a line is broken between characters).
fn wrap(text: &str, max: u32, measure: &dyn Fn(&str) -> u32) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    let mut cur = String::new();
    for word in text.split(' ').filter(|w| !w.is_empty()) {
        let candidate = if cur.is_empty() { word.to_string() } else { format!("{cur} {word}") };
        if measure(&candidate) <= max {
            cur = candidate;
            continue;
        }
        if !cur.is_empty() {
            lines.push(std::mem::take(&mut cur));
        }
        // The word alone on a new line, broken between characters if it does not fit either.
        for ch in word.chars() {
            let next = format!("{cur}{ch}");
            if !cur.is_empty() && measure(&next) > max {
                lines.push(std::mem::replace(&mut cur, ch.to_string()));
            } else {
                cur = next;
            }
        }
    }
    if !cur.is_empty() || lines.is_empty() {
        lines.push(cur);
    }
    lines
}

/// What one figure shows, besides the curves.
struct Figure<'a> {
    title: &'a str,
    y_label: &'a str,
    band: Band,
    x: XExtent,
    /// File name of the CSV with the whole curves (named when the axis is cut).
    csv_name: String,
}

/// Aggregates `groups` and writes `png` and the CSV next to it; `prefix` starts the title (the
/// task). The line and band follow `band`.
pub(crate) fn plot_groups(groups: &[Group], png: &Path, band: Band, prefix: Option<&str>) -> Result<(), ToolError> {
    if png.extension().is_none_or(|e| !e.eq_ignore_ascii_case("png")) {
        return Err(ToolError::Usage(format!("--out {}: the plot file must end in .png", png.display())));
    }
    let curves: Vec<(String, Vec<CurvePoint>)> =
        groups.iter().map(|g| (g.label.clone(), aggregate_curve(&g.curves()))).collect();
    if let Some(dir) = png.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| ToolError::Output { path: dir.to_path_buf(), msg: format!("cannot create folder: {e}") })?;
    }
    let csv = png.with_extension("csv");
    runs::write_file(&csv, curves_csv(&curves).as_bytes())?;
    let sizes: Vec<usize> = groups.iter().map(|g| g.runs.len()).collect();
    let labels: Vec<&str> = groups.iter().map(|g| g.label.as_str()).collect();
    let title = figure_title(prefix, &labels, &sizes, band);
    let y_label = y_label(groups);
    let only: Vec<Vec<CurvePoint>> = curves.iter().map(|c| c.1.clone()).collect();
    let fig = Figure {
        title: &title,
        y_label: &y_label,
        band,
        x: x_extent(&only),
        csv_name: csv.file_name().map_or_else(|| "the CSV".to_string(), |n| n.to_string_lossy().into_owned()),
    };
    // Draw into memory, encode, then write atomically: no half-written PNG on failure.
    let pixels = draw(&curves, &sizes, &fig, png)?;
    runs::write_file(png, &encode_png(&pixels, SIZE, png)?)
}

/// Encodes an RGB8 buffer of `size` as a PNG (the `png` crate; plotters' own encoder would pull
/// in the whole `image` crate, ~30 s of the first build).
fn encode_png(rgb: &[u8], size: (u32, u32), path: &Path) -> Result<Vec<u8>, ToolError> {
    let err = |e: png::EncodingError| ToolError::Output {
        path: path.to_path_buf(),
        msg: format!("PNG encoding failed: {e}"),
    };
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, size.0, size.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(err)?;
    writer.write_image_data(rgb).map_err(err)?;
    writer.finish().map_err(err)?;
    Ok(out)
}

/// Registers the TTF font with plotters (once per process).
fn ensure_font() -> Result<(), ToolError> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path =
            std::env::var_os(FONT_ENV).filter(|v| !v.is_empty()).map_or(PathBuf::from(DEFAULT_FONT), PathBuf::from);
        let bytes = std::fs::read(&path).map_err(|e| {
            format!(
                "{}: cannot read the plot font ({e}); install Debian's fonts-dejavu-core (deploy/setup.sh does) or set \
                 {FONT_ENV} to a .ttf file",
                path.display()
            )
        })?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{}: not a usable TrueType font", path.display()))
    })
    .clone()
    .map_err(ToolError::Usage)
}

/// Tableau-10, the matplotlib default cycle.
const COLORS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// `12500` → `12.5k`, `1200000` → `1.2M`.
pub(crate) fn format_steps(v: f64) -> String {
    let trim = |s: String| if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s };
    if v.abs() >= 1e6 {
        format!("{}M", trim(format!("{:.2}", v / 1e6)))
    } else if v.abs() >= 1e3 {
        format!("{}k", trim(format!("{:.1}", v / 1e3)))
    } else {
        format!("{v:.0}")
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn text_style(size: u32, color: &RGBColor) -> TextStyle<'_> {
    TextStyle::from(("sans-serif", size).into_font()).color(color)
}

/// The text's width on `area` in pixels (an estimate from the font; 0 if it cannot say).
fn width(area: &Area<'_>, text: &str, size: u32) -> u32 {
    area.estimate_text_size(text, &text_style(size, &BLACK)).map_or(0, |s| s.0)
}

const TEXT: RGBColor = RGBColor(30, 30, 30);
const NOTE: RGBColor = RGBColor(90, 90, 90);

/// Draws the figure into an RGB8 buffer of [`SIZE`] (`path` only names it in errors).
fn draw(
    curves: &[(String, Vec<CurvePoint>)],
    sizes: &[usize],
    fig: &Figure<'_>,
    path: &Path,
) -> Result<Vec<u8>, ToolError> {
    ensure_font()?;
    let perr = |e: String| ToolError::Output { path: path.to_path_buf(), msg: format!("drawing failed: {e}") };
    let mut pixels = vec![0u8; SIZE.0 as usize * SIZE.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| perr(e.to_string()))?;

        // Title: centred, wrapped to at most the figure's width.
        let title_lines = wrap(fig.title, SIZE.0 - 60, &|t: &str| width(&root, t, 21));
        let title_h = 16 + 27 * title_lines.len() as u32;
        let (top, rest) = root.split_vertically(title_h);
        for (i, line) in title_lines.iter().enumerate() {
            let style = text_style(21, &TEXT).pos(Pos::new(HPos::Center, VPos::Top));
            top.draw_text(line, &style, (SIZE.0 as i32 / 2, 12 + 27 * i as i32)).map_err(|e| perr(e.to_string()))?;
        }
        let (plot_area, legend_area) = rest.split_horizontally(SIZE.0 - LEGEND_WIDTH);

        let x_max = fig.x.max;
        let x_end = if fig.x.cut { x_max } else { x_max * 1.02 };
        let mut chart = ChartBuilder::on(&plot_area)
            .margin_left(12)
            .margin_right(14)
            .margin_top(8)
            .margin_bottom(10)
            .x_label_area_size(52)
            .y_label_area_size(72)
            .build_cartesian_2d(0f64..x_end, -0.02f64..1.02)
            .map_err(|e| perr(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("env steps")
            .y_desc(fig.y_label)
            .x_labels(8)
            .y_labels(6)
            .x_label_formatter(&|v| format_steps(*v))
            .y_label_formatter(&|v| format!("{v:.1}"))
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 18))
            .x_max_light_lines(1)
            .y_max_light_lines(1)
            .light_line_style(RGBColor(240, 240, 240))
            .bold_line_style(RGBColor(218, 218, 218))
            .draw()
            .map_err(|e| perr(e.to_string()))?;
        for (i, (_, c)) in curves.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            let at = |f: &dyn Fn(&CurvePoint) -> f64| -> Vec<(f64, f64)> {
                clip(&c.iter().map(|p| (p.env_steps as f64, f(p))).collect::<Vec<_>>(), x_max)
            };
            let upper = at(&|p: &CurvePoint| fig.band.bounds(p).1);
            let lower = at(&|p: &CurvePoint| fig.band.bounds(p).0);
            let poly: Vec<(f64, f64)> = upper.into_iter().chain(lower.into_iter().rev()).collect();
            chart
                .draw_series(std::iter::once(Polygon::new(poly, color.mix(0.16).filled())))
                .map_err(|e| perr(e.to_string()))?;
            let line = at(&|p: &CurvePoint| fig.band.center(p));
            chart.draw_series(LineSeries::new(line, color.stroke_width(2))).map_err(|e| perr(e.to_string()))?;
        }
        draw_legend(&legend_area, curves, sizes, fig).map_err(perr)?;
        root.present().map_err(|e| perr(e.to_string()))?;
    }
    Ok(pixels)
}

fn es<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// The legend column: what line and band are, one entry per group, and the axis cut if any.
fn draw_legend(
    area: &Area<'_>,
    curves: &[(String, Vec<CurvePoint>)],
    sizes: &[usize],
    fig: &Figure<'_>,
) -> Result<(), String> {
    let (w, h) = area.dim_in_pixel();
    let left = 8i32;
    let text_x = left + 46;
    let text_w = w.saturating_sub(text_x as u32 + 10);
    let mut y = 14i32;
    let band = match fig.band {
        Band::Iqr => "interquartile range (25–75 %)",
        Band::MinMax => "min–max over seeds",
        Band::Std => "±1 standard deviation",
    };
    let header = if sizes.iter().all(|&n| n == 1) {
        vec!["line: each run's evaluation".to_string()]
    } else {
        vec![format!("line: {} over seeds", fig.band.line()), format!("band: {band}")]
    };
    for line in header {
        area.draw_text(&line, &text_style(14, &NOTE), (left, y)).map_err(es)?;
        y += 19;
    }
    y += 12;
    // Entries: shrink the text when many groups would not fit.
    let lines_of = |size: u32| -> Vec<Vec<String>> {
        curves.iter().map(|(l, _)| wrap(l, text_w, &|t: &str| width(area, t, size))).collect()
    };
    let (mut size, mut labels) = (16u32, lines_of(16));
    let need = |size: u32, labels: &[Vec<String>]| -> i32 {
        labels.iter().map(|l| (l.len() as i32 + 1) * (size as i32 + 4) + 10).sum()
    };
    if y + need(size, &labels) > h as i32 - 90 {
        size = 12;
        labels = lines_of(12);
    }
    let line_h = size as i32 + 4;
    for (i, (lines, n)) in labels.iter().zip(sizes).enumerate() {
        let color = COLORS[i % COLORS.len()];
        let mid = y + line_h / 2;
        area.draw(&Rectangle::new([(left, mid - 8), (left + 36, mid + 8)], color.mix(0.16).filled())).map_err(es)?;
        area.draw(&PathElement::new(vec![(left, mid), (left + 36, mid)], color.stroke_width(3))).map_err(es)?;
        for line in lines {
            area.draw_text(line, &text_style(size, &TEXT), (text_x, y)).map_err(es)?;
            y += line_h;
        }
        let seeds = if *n == 1 { "1 seed".to_string() } else { format!("{n} seeds") };
        area.draw_text(&seeds, &text_style(size.saturating_sub(2).max(10), &NOTE), (text_x, y)).map_err(es)?;
        y += line_h + 10;
    }
    if fig.x.cut {
        let note = format!(
            "x axis cut at {}: {CUT_FACTOR}× the env steps from which every median stays ≥ {CUT_LEVEL}; the whole curves are in {}",
            format_steps(fig.x.max),
            fig.csv_name
        );
        y = y.max(h as i32 - 100);
        for line in wrap(&note, w.saturating_sub(left as u32 + 10), &|t: &str| width(area, t, 14)) {
            area.draw_text(&line, &text_style(14, &NOTE), (left, y)).map_err(es)?;
            y += 18;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_formatted_compactly() {
        assert_eq!(format_steps(0.0), "0");
        assert_eq!(format_steps(500.0), "500");
        assert_eq!(format_steps(12_500.0), "12.5k");
        assert_eq!(format_steps(50_000.0), "50k");
        assert_eq!(format_steps(1_250_000.0), "1.25M");
    }

    fn curve(v: &[(u64, f64)]) -> Vec<CurvePoint> {
        v.iter()
            .map(|&(env_steps, m)| CurvePoint {
                env_steps,
                mean: m,
                std: 0.0,
                min: m,
                max: m,
                n_runs: 1,
                median: m,
                q1: m,
                q3: m,
            })
            .collect()
    }

    #[test]
    fn the_x_axis_is_cut_where_every_median_has_settled_at_0_95() {
        // A holds from 2000, B from 3000: cut at 1.5 × 3000 = 4500 of 10000.
        let a = curve(&[(1000, 0.3), (2000, 0.96), (3000, 1.0), (10_000, 1.0)]);
        let b = curve(&[(1000, 0.1), (2000, 0.5), (3000, 0.95), (4000, 0.97), (10_000, 1.0)]);
        assert_eq!(x_extent(&[a.clone(), b.clone()]), XExtent { max: 4500.0, cut: true });
        // A dip below 0.95 later: B only holds from 10000, 1.5× is past the end: full range.
        let dip = curve(&[(1000, 0.1), (3000, 0.95), (4000, 0.9), (10_000, 1.0)]);
        assert_eq!(x_extent(&[a.clone(), dip]), XExtent { max: 10_000.0, cut: false });
        // A group that never gets there: full range.
        let never = curve(&[(1000, 0.1), (10_000, 0.9)]);
        assert_eq!(x_extent(&[a.clone(), never]), XExtent { max: 10_000.0, cut: false });
        // Solved at the first evaluation: 1.5 × 1000 would show one point; three are kept.
        let quick = curve(&[(1000, 1.0), (2000, 1.0), (3000, 1.0), (20_000, 1.0)]);
        assert_eq!(x_extent(&[quick]), XExtent { max: 3000.0, cut: true });
        assert_eq!(x_extent(&[]), XExtent { max: 1.0, cut: false });
    }

    #[test]
    fn curves_are_clipped_at_the_axis_end_with_an_interpolated_point() {
        let pts = [(1000.0, 0.2), (2000.0, 0.6), (4000.0, 1.0)];
        assert_eq!(clip(&pts, 3000.0), vec![(1000.0, 0.2), (2000.0, 0.6), (3000.0, 0.8)]);
        assert_eq!(clip(&pts, 4000.0), pts.to_vec());
        assert_eq!(clip(&pts, 2000.0), vec![(1000.0, 0.2), (2000.0, 0.6)]);
    }

    #[test]
    fn titles_name_the_task_the_cells_and_the_seeds() {
        let t = figure_title(Some("FetchPush-v4"), &["HER", "ER_paper_0.2"], &[5, 5], Band::Iqr);
        assert_eq!(t, "FetchPush-v4: HER vs ER_paper_0.2 — 5 seeds each, median and IQR over seeds");
        let t = figure_title(None, &["HER", "ER_paper_0.2"], &[5, 3], Band::Std);
        assert_eq!(t, "HER vs ER_paper_0.2 — 3–5 seeds per cell (see legend), mean and ±1 std over seeds");
        assert_eq!((seeds_phrase(&[1]), seeds_phrase(&[])), ("1 seed".to_string(), "no runs".to_string()));
        // One run (a launch's curve.png) is not a median over seeds.
        assert_eq!(figure_title(Some("FetchReach-v4"), &["HER"], &[1], Band::MinMax), "FetchReach-v4: HER — one run");
        let t = figure_title(None, &["HER", "ER_paper_0.2"], &[1, 1], Band::Iqr);
        assert_eq!(t, "HER vs ER_paper_0.2 — one run each");
    }

    #[test]
    fn text_wraps_at_spaces_and_breaks_long_words() {
        // One pixel per character.
        let m = |t: &str| t.chars().count() as u32;
        assert_eq!(wrap("HER vs ER_paper_0.2 vs ER_code_0.2", 20, &m), ["HER vs ER_paper_0.2", "vs ER_code_0.2"]);
        assert_eq!(wrap("abcdefgh", 3, &m), ["abc", "def", "gh"]);
        assert_eq!(wrap("", 3, &m), [""]);
    }
}
