//! Learning curves in the style of the paper's Fig. 3: eval success vs env steps, one mean line
//! and a band over seeds per group, written as a PNG (plotters, bitmap backend) and a CSV.
//!
//! Text is rendered with `ab_glyph` from a TTF on the system: `$ERHER_FONT` if set, else
//! Debian's DejaVu Sans (`fonts-dejavu-core`, installed by `deploy/setup.sh`).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::curve::{Band, CurvePoint, aggregate_curve};
use crate::runs::{self, Group, ToolError, csv_field};

/// Environment variable naming the TTF font to render text with.
pub const FONT_ENV: &str = "ERHER_FONT";
/// The default font (Debian `fonts-dejavu-core`).
pub const DEFAULT_FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
/// Size of the PNG in pixels.
pub const SIZE: (u32, u32) = (900, 600);

/// `erher-learner plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// The PNG to write; the aggregated curve goes next to it as FILE.csv.
    #[arg(long)]
    pub out: PathBuf,
    /// Figure title (default: the task's gym id).
    #[arg(long)]
    pub title: Option<String>,
    #[command(flatten)]
    pub runs: runs::RunSelection,
}

/// Runs `plot`.
pub fn run(args: &PlotArgs) -> Result<(), ToolError> {
    let groups = runs::collect_groups(&args.runs.labels, &args.runs.dirs)?;
    let title = args.title.clone().or_else(|| runs::task_title(&groups));
    plot_groups(&groups, &args.out, args.runs.band, title.as_deref())?;
    let runs: usize = groups.iter().map(|g| g.runs.len()).sum();
    println!(
        "wrote {} and {} ({} groups, {runs} runs)",
        args.out.display(),
        args.out.with_extension("csv").display(),
        groups.len()
    );
    Ok(())
}

/// The aggregated curves as CSV: `group,env_steps,mean,std,min,max,n_runs`.
pub fn curves_csv(curves: &[(String, Vec<CurvePoint>)]) -> String {
    let mut s = String::from("group,env_steps,mean,std,min,max,n_runs\n");
    for (label, c) in curves {
        let l = csv_field(label);
        for p in c {
            s.push_str(&format!("{l},{},{},{},{},{},{}\n", p.env_steps, p.mean, p.std, p.min, p.max, p.n_runs));
        }
    }
    s
}

/// Aggregates `groups` and writes `png` and the CSV next to it.
pub fn plot_groups(groups: &[Group], png: &Path, band: Band, title: Option<&str>) -> Result<(), ToolError> {
    if png.extension().is_none_or(|e| !e.eq_ignore_ascii_case("png")) {
        return Err(ToolError::Usage(format!("--out {}: the plot file must end in .png", png.display())));
    }
    let curves: Vec<(String, Vec<CurvePoint>)> =
        groups.iter().map(|g| (g.label.clone(), aggregate_curve(&g.curves()))).collect();
    if let Some(dir) = png.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| ToolError::Output { path: dir.to_path_buf(), msg: format!("cannot create folder: {e}") })?;
    }
    runs::write_file(&png.with_extension("csv"), curves_csv(&curves).as_bytes())?;
    let sizes: Vec<usize> = groups.iter().map(|g| g.runs.len()).collect();
    let title = match title {
        Some(t) => format!("{t}: eval success vs env steps"),
        None => "eval success vs env steps".to_string(),
    };
    // Draw into a temp file in the same folder, then publish it: no half-written PNG on failure.
    // (plotters picks the image format from the extension: keep `.png` last.)
    let tmp = erher_common::atomic::temp_path(png).with_extension("tmp.png");
    let drawn = draw(&curves, &sizes, band, &title, &tmp);
    if drawn.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    drawn?;
    erher_common::atomic::publish(&tmp, png)
        .map_err(|e| ToolError::Output { path: png.to_path_buf(), msg: e.to_string() })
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
pub fn format_steps(v: f64) -> String {
    let trim = |s: String| if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s };
    if v.abs() >= 1e6 {
        format!("{}M", trim(format!("{:.2}", v / 1e6)))
    } else if v.abs() >= 1e3 {
        format!("{}k", trim(format!("{:.1}", v / 1e3)))
    } else {
        format!("{v:.0}")
    }
}

fn draw(
    curves: &[(String, Vec<CurvePoint>)],
    sizes: &[usize],
    band: Band,
    title: &str,
    path: &Path,
) -> Result<(), ToolError> {
    ensure_font()?;
    let perr = |e: String| ToolError::Output { path: path.to_path_buf(), msg: format!("drawing failed: {e}") };
    let x_max = curves.iter().flat_map(|c| c.1.iter().map(|p| p.env_steps)).max().unwrap_or(0).max(1) as f64;
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| perr(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(18)
        .x_label_area_size(50)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..x_max * 1.02, 0f64..1.02)
        .map_err(|e| perr(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .y_desc("success rate")
        .x_labels(8)
        .y_labels(6)
        .x_label_formatter(&|v| format_steps(*v))
        .y_label_formatter(&|v| format!("{v:.1}"))
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(|e| perr(e.to_string()))?;
    for (i, ((label, c), n)) in curves.iter().zip(sizes).enumerate() {
        let color = COLORS[i % COLORS.len()];
        let upper = c.iter().map(|p| (p.env_steps as f64, band.bounds(p).1));
        let lower: Vec<(f64, f64)> = c.iter().map(|p| (p.env_steps as f64, band.bounds(p).0)).collect();
        let poly: Vec<(f64, f64)> = upper.chain(lower.into_iter().rev()).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(poly, color.mix(0.18).filled())))
            .map_err(|e| perr(e.to_string()))?;
        let runs = if *n == 1 { "1 run".to_string() } else { format!("{n} runs") };
        chart
            .draw_series(LineSeries::new(c.iter().map(|p| (p.env_steps as f64, p.mean)), color.stroke_width(2)))
            .map_err(|e| perr(e.to_string()))?
            .label(format!("{label}: mean of {runs}, {}", band.legend()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .margin(12)
        .draw()
        .map_err(|e| perr(e.to_string()))?;
    root.present().map_err(|e| perr(e.to_string()))?;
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
}
