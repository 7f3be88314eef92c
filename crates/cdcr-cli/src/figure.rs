//! `cdcr figure`: the paper's figures for one task, comparing controllers.
//!
//! ```text
//! cdcr figure --task circle --plant ideal --out docs/figures
//! cdcr figure --task spiral --plant lab --controllers qpso-mpc,mpc --format png --out /tmp/fig
//! cdcr figure --config spiral.json --out /tmp/fig        # one configuration, each controller
//! ```
//!
//! Runs the task once per controller of `--controllers` (default `qpso-mpc,pso-mpc,mpc`, each
//! on a thread of its own; the same plant, seed, period and duration for all) and writes two
//! figures into `--out` (default `figures`), in each format of `--format` (default `svg,png`):
//!
//! - `<task>-<plant>-paths.svg|png`: the tip's path against the reference (the paper's Figs 4,
//!   5, 8, 10 and 12), seen obliquely in 3-D and from above (x–y), the axes in cm and equal
//!   in scale, so a circle looks round;
//! - `<task>-<plant>-error.svg|png`: the Euclidean tracking error, cm, against time, s, one
//!   line per controller (the paper's Figs 6, 9, 11 and 13), the legend giving each mean.
//!
//! `--task`, `--plant`, `--seed`, `--period`, `--duration` and `--warm-start` mean what they
//! mean for `cdcr run`; `--config FILE` starts from a saved configuration (as `run --config`
//! reads it) and replaces its controller by each of `--controllers`; `<plant>` in the file
//! names is the preset's name, or `custom`. It prints the paths it wrote, one a line. Bad input
//! exits with code 2 and a one-line message, like every `cdcr` command.
//!
//! Colours (Okabe–Ito, readable by colour-blind readers and in greyscale print) are fixed per
//! controller so figures of different tasks compare at a glance: `qpso-mpc` `#0072B2` blue,
//! `pso-mpc` `#E69F00` orange, `mpc` `#009E73` green, `qpso-nmpc` `#CC79A7` purple; the
//! reference is `#3C3C3C` dark grey, dashed, drawn over the tips. In the SVG every curve is one
//! `<polyline class="curve">` with `data-series="<controller>"` (or `reference`) and an `id`
//! `<view>-<series>`, the views being `oblique` and `top` (paths) and `error`: a test, or a
//! reader's script, finds each controller's curve by attribute.
//!
//! How it is drawn, and why this way: [plotters] lays the figures out and writes SVG; the PNG
//! is that same SVG rasterised by [resvg] (with tiny-skia), so the two formats cannot differ and
//! the PNG is anti-aliased. Neither needs a system library or a system font: plotters measures
//! text with `ab_glyph` and resvg shapes it, both with DejaVu Sans compiled into the binary
//! (the `dejavu` crate), so the layout plotters computes is the one resvg draws, on any
//! machine, headless. The alternatives were more fragile: plotters' default `ttf` feature
//! finds fonts through fontconfig and FreeType (system packages, and whatever fonts a machine
//! happens to have), and its bitmap backend draws lines without anti-aliasing. Only this CLI
//! depends on these crates; the core and its WebAssembly build do not.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Once};

use cdcr_core::experiment::{self, ExperimentConfig, Metrics, RunLog};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use resvg::{tiny_skia, usvg};

use crate::Failure;
use crate::run::{controller, plant, task, wall_clock};

/// Arguments of `cdcr figure`.
#[derive(Args)]
pub struct FigureArgs {
    /// Task: setpoint, circle, cardioid, polyline or spiral (default circle, or the config's).
    #[arg(long)]
    task: Option<String>,
    /// Simulated robot preset: ideal, lab or lab-ekf (default ideal, or the config's).
    #[arg(long)]
    plant: Option<String>,
    /// Seed of every random number (default 0, or the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Controllers to compare, comma-separated, each at most once.
    #[arg(long, value_delimiter = ',', default_value = "qpso-mpc,pso-mpc,mpc")]
    controllers: Vec<String>,
    /// Sampling period, s (default: the paper's for the task).
    #[arg(long, allow_negative_numbers = true)]
    period: Option<f64>,
    /// Duration, s (default: the task's natural duration).
    #[arg(long, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Start one swarm particle at the previous step's solution.
    #[arg(long)]
    warm_start: bool,
    /// Experiment configuration (JSON, as printed by `cdcr run --print-config`); its controller
    /// is replaced by each of --controllers, other flags override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Directory to write the figures into (created if missing).
    #[arg(long, value_name = "DIR", default_value = "figures")]
    out: PathBuf,
    /// Formats, comma-separated: svg, png.
    #[arg(long, value_delimiter = ',', default_value = "svg,png")]
    format: Vec<String>,
}

/// Width and height of the paths figure, px (CSS pixels, the SVG's size).
const PATHS_SIZE: (u32, u32) = (1200, 640);
/// Width and height of the error figure, px.
const ERROR_SIZE: (u32, u32) = (1000, 520);
/// plotters places everything on whole units; it draws on a canvas `UNIT` times finer than
/// the figure's size (the SVG's `viewBox`), so curves are not rounded to whole pixels.
const UNIT: u32 = 2;
/// PNG pixels per px: twice, for sharp text on high-density screens.
const PNG_SCALE: f32 = 2.0;
/// The reference: dark grey, dashed, drawn over the tips.
const REFERENCE: Series = Series {
    name: "reference",
    colour: RGBColor(0x3C, 0x3C, 0x3C),
    width: CURVE_WIDTH,
};
/// The reference's dashes and gaps, px.
const REFERENCE_DASH: (u32, u32) = (8, 5);
/// Width of every curve, px.
const CURVE_WIDTH: u32 = 2;
/// The 3-D view's yaw, rad: seen from the +x, −y side, like the paper's plots.
const YAW: f64 = 0.65;
/// The font family the SVG names; DejaVu Sans stands behind it when measuring and rasterising.
const FONT: &str = "sans-serif";

/// One output format.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Format {
    Svg,
    Png,
}

/// One curve of a figure: a controller's tip, or the reference.
#[derive(Clone, Copy)]
struct Series {
    /// The controller's name (`qpso-mpc`, …), or `reference`.
    name: &'static str,
    /// Its stroke colour, unique in the figure (the SVG is tagged by it).
    colour: RGBColor,
    /// Its stroke width, px: the controllers' decrease in drawing order, so curves that
    /// coincide (as they nearly do on the ideal robot) stay visible as nested bands.
    width: u32,
}

/// One controller's run.
struct Run {
    series: Series,
    log: RunLog,
    metrics: Metrics,
}

/// The colour of a controller (see the module docs).
fn colour_of(name: &str) -> RGBColor {
    match name {
        "qpso-mpc" => RGBColor(0x00, 0x72, 0xB2),
        "pso-mpc" => RGBColor(0xE6, 0x9F, 0x00),
        "mpc" => RGBColor(0x00, 0x9E, 0x73),
        _ => RGBColor(0xCC, 0x79, 0xA7),
    }
}

/// The name the paper prints: `QPSO-MPC`, `PSO-MPC`, `MPC`; ours in the same style.
fn display_name(name: &str) -> String {
    name.to_uppercase()
}

/// The task's name for a title.
fn task_title(task: &Task) -> &'static str {
    match task {
        Task::Setpoint => "Set-point",
        Task::Circle => "Circle",
        Task::Cardioid => "Cardioid",
        Task::Polyline => "Polyline",
        Task::Spiral => "Spiral",
        _ => "Waypoints",
    }
}

/// The paper's figures of the task: (paths, errors).
fn paper_figures(task: &Task) -> Option<(u32, u32)> {
    match task {
        Task::Setpoint => Some((4, 4)),
        Task::Circle => Some((5, 6)),
        Task::Cardioid => Some((8, 9)),
        Task::Polyline => Some((10, 11)),
        Task::Spiral => Some((12, 13)),
        _ => None,
    }
}

/// The preset `plant` is, or `custom`.
fn plant_name(plant: &PlantConfig) -> &'static str {
    PlantConfig::PRESETS
        .into_iter()
        .find(|name| PlantConfig::preset(name).as_ref() == Some(plant))
        .unwrap_or("custom")
}

fn formats(names: &[String]) -> Result<Vec<Format>, Failure> {
    let mut formats = Vec::new();
    for name in names {
        let format = match name.trim() {
            "svg" => Format::Svg,
            "png" => Format::Png,
            other => {
                return Err(Failure::input(format!(
                    "unknown format '{other}': expected svg or png"
                )));
            }
        };
        if !formats.contains(&format) {
            formats.push(format);
        }
    }
    Ok(formats)
}

/// The configuration the flags describe, before its controller is replaced, and the plant's
/// name for the file names.
fn base_config(args: &FigureArgs) -> Result<(ExperimentConfig, String), Failure> {
    let mut config = crate::run::config_file_or_default(args.config.as_deref())?;
    if let Some(name) = &args.task {
        config.task = task(name)?;
        config.period = config.task.paper_period();
        config.duration = config.task.natural_duration();
    }
    let name = match &args.plant {
        Some(name) => {
            config.plant = plant(name)?;
            name.clone()
        }
        None => plant_name(&config.plant).to_owned(),
    };
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(period) = args.period {
        config.period = period;
    }
    if let Some(duration) = args.duration {
        config.duration = duration;
    }
    Ok((config, name))
}

/// One configuration per controller of `--controllers`.
fn configs(args: &FigureArgs, base: &ExperimentConfig) -> Result<Vec<ExperimentConfig>, Failure> {
    let mut configs: Vec<ExperimentConfig> = Vec::new();
    for name in &args.controllers {
        let mut spec = controller(name.trim())?;
        if configs.iter().any(|c| c.controller.name() == spec.name()) {
            return Err(Failure::input(format!(
                "controller '{}' given twice in --controllers",
                spec.name()
            )));
        }
        if args.warm_start {
            spec.set_warm_start(true);
        }
        let config = ExperimentConfig {
            controller: spec,
            ..base.clone()
        };
        config
            .validate()
            .map_err(|e| Failure::input(e.to_string()))?;
        configs.push(config);
    }
    Ok(configs)
}

/// Runs every configuration, each on a thread of its own.
fn run_all(configs: &[ExperimentConfig]) -> Result<Vec<Run>, Failure> {
    let count = u32::try_from(configs.len()).unwrap_or(u32::MAX);
    let outcomes: Vec<Result<(RunLog, Metrics), String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = configs
            .iter()
            .map(|config| {
                scope.spawn(move || {
                    experiment::run(config, &mut wall_clock())
                        .map_err(|e| format!("{} failed: {e}", config.controller.name()))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("a run's thread panicked".to_owned()))
            })
            .collect()
    });
    configs
        .iter()
        .zip(outcomes)
        .zip(0..)
        .map(|((config, outcome), index)| {
            let (log, metrics) = outcome.map_err(Failure::runtime)?;
            let name = config.controller.name();
            Ok(Run {
                series: Series {
                    name,
                    colour: colour_of(name),
                    width: CURVE_WIDTH + 2 * count.saturating_sub(index + 1),
                },
                log,
                metrics,
            })
        })
        .collect()
}

/// Runs the controllers and writes the figures; returns the paths written, one a line.
pub fn figure(args: &FigureArgs) -> Result<String, Failure> {
    let formats = formats(&args.format)?;
    let (base, plant) = base_config(args)?;
    let configs = configs(args, &base)?;
    register_fonts()?;
    let runs = run_all(&configs)?;
    let reference: Vec<[f64; 3]> = runs
        .first()
        .map(|run| {
            run.log
                .records
                .iter()
                .map(|r| [r.reference[0], r.reference[1], r.reference[2]])
                .collect()
        })
        .unwrap_or_default();
    if reference.is_empty() {
        return Err(Failure::input(format!(
            "the run has no control step (duration {} s, period {} s)",
            base.duration, base.period
        )));
    }
    let subtitle = format!(
        "{plant} plant, seed {}, T = {} s, {} steps",
        base.seed,
        base.period,
        reference.len()
    );
    let figures = paper_figures(&base.task);
    let paths_title = match figures {
        Some((n, _)) => format!(
            "{}: tip path against the reference (cf. the paper's Fig. {n})",
            task_title(&base.task)
        ),
        None => format!("{}: tip path against the reference", task_title(&base.task)),
    };
    let error_title = match figures {
        Some((_, n)) => format!(
            "{}: tracking error (cf. the paper's Fig. {n})",
            task_title(&base.task)
        ),
        None => format!("{}: tracking error", task_title(&base.task)),
    };
    let paths = paths_svg(&format!("{paths_title} — {subtitle}"), &reference, &runs)?;
    let error = error_svg(&format!("{error_title} — {subtitle}"), &runs)?;

    std::fs::create_dir_all(&args.out)
        .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", args.out.display())))?;
    let stem = format!("{}-{plant}", base.task.name());
    let mut written = String::new();
    for (kind, svg) in [("paths", &paths), ("error", &error)] {
        for format in &formats {
            let (extension, bytes) = match format {
                Format::Svg => ("svg", svg.as_bytes().to_vec()),
                Format::Png => ("png", rasterise(svg)?),
            };
            let path = args.out.join(format!("{stem}-{kind}.{extension}"));
            write(&path, &bytes)?;
            let _ = writeln!(written, "{}", path.display());
        }
    }
    Ok(written.trim_end().to_owned())
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), Failure> {
    std::fs::write(path, bytes)
        .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", path.display())))
}

/// A drawing failure (plotters' errors carry the backend's).
fn drawing(e: impl std::fmt::Display) -> Failure {
    Failure::runtime(format!("drawing failed: {e}"))
}

/// DejaVu Sans, regular and bold.
fn fonts() -> [&'static [u8]; 2] {
    [dejavu::sans::regular(), dejavu::sans::bold()]
}

/// Gives plotters DejaVu Sans to measure text with (once per process).
fn register_fonts() -> Result<(), Failure> {
    static REGISTER: Once = Once::new();
    let mut result = Ok(());
    REGISTER.call_once(|| {
        let [regular, bold] = fonts();
        for (style, bytes) in [(FontStyle::Normal, regular), (FontStyle::Bold, bold)] {
            if plotters::style::register_font(FONT, style, bytes).is_err() {
                result = Err(Failure::runtime("the embedded font does not load"));
            }
        }
    });
    result
}

/// A range around `values` padded by `pad` of its span, and at least `min_span` wide.
fn padded(values: impl Iterator<Item = f64>, pad: f64, min_span: f64) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 0.0) };
    let span = (hi - lo).max(min_span) * (1.0 + 2.0 * pad);
    let mid = 0.5 * (lo + hi);
    (mid - 0.5 * span, mid + 0.5 * span)
}

/// Centres a range of `span` on `(lo, hi)`.
fn widened((lo, hi): (f64, f64), span: f64) -> std::ops::Range<f64> {
    let mid = 0.5 * (lo + hi);
    (mid - 0.5 * span)..(mid + 0.5 * span)
}

fn text_style(size: u32, pos: Pos) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font()).pos(pos)
}

fn curve_style(series: &Series) -> ShapeStyle {
    series.colour.stroke_width(px(series.width))
}

/// `n` px on the canvas.
const fn px(n: u32) -> u32 {
    n * UNIT
}

/// `n` px on the canvas, signed.
#[allow(clippy::cast_possible_wrap)]
const fn pxi(n: i32) -> i32 {
    n * UNIT as i32
}

/// The canvas of a figure of `size` px.
const fn canvas((width, height): (u32, u32)) -> (u32, u32) {
    (px(width), px(height))
}

/// Gives the SVG drawn on `canvas(size)` its size in px (the canvas stays its `viewBox`).
fn sized(svg: &str, size: (u32, u32)) -> Result<String, Failure> {
    let (w, h) = canvas(size);
    let drawn = format!("<svg width=\"{w}\" height=\"{h}\" ");
    if !svg.starts_with(&drawn) {
        return Err(Failure::runtime("internal: unexpected SVG header"));
    }
    Ok(svg.replacen(
        &drawn,
        &format!("<svg width=\"{}\" height=\"{}\" ", size.0, size.1),
        1,
    ))
}

/// A tick label: at most two decimals, no trailing zeros, no `-0`.
fn tick(value: &f64) -> String {
    let text = format!("{value:.2}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".to_owned()
    } else {
        text.to_owned()
    }
}

/// The tip positions of a run, `[x, y, z]` cm.
fn tips(run: &Run) -> impl Iterator<Item = [f64; 3]> + '_ {
    run.log
        .records
        .iter()
        .map(|r| [r.state[0], r.state[1], r.state[2]])
}

/// The paths figure (Figs 4, 5, 8, 10, 12): oblique 3-D view and top view, shared legend.
fn paths_svg(title: &str, reference: &[[f64; 3]], runs: &[Run]) -> Result<String, Failure> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, canvas(PATHS_SIZE)).into_drawing_area();
        root.fill(&WHITE).map_err(drawing)?;
        let root = root
            .margin(px(6), 0, 0, 0)
            .titled(title, (FONT, px(20)).into_font().style(FontStyle::Bold))
            .map_err(drawing)?;
        let (_, height) = root.dim_in_pixel();
        let (body, legend) = root.split_vertically(height.saturating_sub(px(48)));
        let (width, _) = body.dim_in_pixel();
        let (left, right) = body.split_horizontally(width / 2);

        // Every point drawn, for the ranges: one cube for the 3-D view, equal scales on top.
        let all: Vec<[f64; 3]> = reference
            .iter()
            .copied()
            .chain(runs.iter().flat_map(tips))
            .collect();
        let x = padded(all.iter().map(|p| p[0]), 0.04, 2.0);
        let y = padded(all.iter().map(|p| p[1]), 0.04, 2.0);
        let z = padded(all.iter().map(|p| p[2]), 0.04, 2.0);
        let target = degenerate(reference).then(|| reference[0]);

        oblique_view(&left, (x, y, z), reference, target, runs)?;
        top_view(&right, (x, y), reference, target, runs)?;

        let mut entries: Vec<(String, Series)> = vec![(
            if target.is_some() {
                "reference (target ×)".to_owned()
            } else {
                "reference".to_owned()
            },
            REFERENCE,
        )];
        entries.extend(runs.iter().map(|run| {
            (
                format!(
                    "{}: mean error {:.2} cm",
                    display_name(run.series.name),
                    run.metrics.mean_error_cm
                ),
                run.series,
            )
        }));
        legend_row(&legend, &entries)?;
        root.present().map_err(drawing)?;
    }
    let mut series = vec![REFERENCE];
    series.extend(runs.iter().map(|run| run.series));
    tag_curves(&sized(&svg, PATHS_SIZE)?, &series, &["oblique", "top"])
}

/// Whether the reference stays within half a centimetre (the set-point): then it is marked.
fn degenerate(reference: &[[f64; 3]]) -> bool {
    let first = reference[0];
    reference.iter().all(|p| {
        let d = [p[0] - first[0], p[1] - first[1], p[2] - first[2]];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() < 0.5
    })
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// The robot's `[x, y, z]` in plotters' 3-D coordinates, whose vertical axis is its second:
/// `(y, z, x)`, a cyclic permutation, so the view stays right-handed (not mirrored).
fn to_plotters(p: [f64; 3]) -> (f64, f64, f64) {
    (p[1], p[2], p[0])
}

/// The oblique 3-D view, the axes equal in scale.
fn oblique_view(
    area: &Area<'_>,
    (x, y, z): ((f64, f64), (f64, f64), (f64, f64)),
    reference: &[[f64; 3]],
    target: Option<[f64; 3]>,
    runs: &[Run],
) -> Result<(), Failure> {
    let span = (x.1 - x.0).max(y.1 - y.0).max(z.1 - z.0);
    let (xr, yr, zr) = (widened(x, span), widened(y, span), widened(z, span));
    let mut chart = ChartBuilder::on(area)
        .caption("Oblique view", (FONT, px(17)))
        .margin(px(8))
        .build_cartesian_3d(yr.clone(), zr.clone(), xr.clone())
        .map_err(drawing)?;
    chart.with_projection(|mut p| {
        p.yaw = YAW;
        p.pitch = 0.4;
        p.scale = 0.72;
        p.into_matrix()
    });
    // The x and y ticks meet at the front corner (x max, y max): y leaves its last one out.
    let corner = yr.end - 0.1 * span;
    let y_tick = |v: &f64| if *v > corner { String::new() } else { tick(v) };
    chart
        .configure_axes()
        .light_grid_style(BLACK.mix(0.06))
        .bold_grid_style(BLACK.mix(0.15))
        .axis_panel_style(RGBColor(0xF4, 0xF4, 0xF4).mix(0.6))
        .max_light_lines(1)
        .label_style((FONT, px(13)))
        .tick_size(px(4))
        .x_labels(5)
        .y_labels(5)
        .z_labels(5)
        .x_formatter(&y_tick)
        .y_formatter(&tick)
        .z_formatter(&tick)
        .draw()
        .map_err(drawing)?;
    // Axis names beside the middle of the edges that carry the ticks, outside the box: at
    // this yaw, y's ticks run along x = max, x's along y = max, z's up (x max, y min).
    let name = text_style(px(15), Pos::new(HPos::Center, VPos::Center)).color(&BLACK);
    let out = 0.22 * span;
    let (xm, ym, zm) = (0.5 * (xr.start + xr.end), 0.5 * (yr.start + yr.end), zr.end);
    let names = [
        ("x (cm)", [xm, yr.end + out, zr.start]),
        ("y (cm)", [xr.end + out, ym, zr.start]),
        ("z (cm)", [xr.end, yr.start, zm + 0.12 * span]),
    ];
    chart
        .draw_series(
            names
                .into_iter()
                .map(|(label, at)| Text::new(label, to_plotters(at), name.clone())),
        )
        .map_err(drawing)?;
    for run in runs {
        chart
            .draw_series(LineSeries::new(
                tips(run).map(to_plotters),
                curve_style(&run.series),
            ))
            .map_err(drawing)?;
    }
    chart
        .draw_series(LineSeries::new(
            reference.iter().copied().map(to_plotters),
            curve_style(&REFERENCE),
        ))
        .map_err(drawing)?;
    if let Some(p) = target {
        chart
            .draw_series(std::iter::once(Cross::new(
                to_plotters(p),
                pxi(7),
                REFERENCE.colour.stroke_width(px(2)),
            )))
            .map_err(drawing)?;
    }
    Ok(())
}

/// The top view (x–y), equal in scale.
fn top_view(
    area: &Area<'_>,
    (x, y): ((f64, f64), (f64, f64)),
    reference: &[[f64; 3]],
    target: Option<[f64; 3]>,
    runs: &[Run],
) -> Result<(), Failure> {
    const MARGIN: u32 = px(12);
    const X_LABELS: u32 = px(46);
    const Y_LABELS: u32 = px(58);
    let area = area
        .titled("Top view (x–y)", (FONT, px(17)))
        .map_err(drawing)?;
    let (width, height) = area.dim_in_pixel();
    let plot_w = f64::from(width.saturating_sub(2 * MARGIN + Y_LABELS).max(1));
    let plot_h = f64::from(height.saturating_sub(2 * MARGIN + X_LABELS).max(1));
    // cm per pixel, the same on both axes.
    let scale = ((x.1 - x.0) / plot_w).max((y.1 - y.0) / plot_h);
    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN)
        .x_label_area_size(X_LABELS)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(widened(x, scale * plot_w), widened(y, scale * plot_h))
        .map_err(drawing)?;
    chart
        .configure_mesh()
        .light_line_style(BLACK.mix(0.05))
        .bold_line_style(BLACK.mix(0.12))
        .x_desc("x (cm)")
        .y_desc("y (cm)")
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style((FONT, px(13)))
        .axis_desc_style((FONT, px(15)))
        .axis_style(BLACK.stroke_width(px(1)))
        .set_all_tick_mark_size(px(4))
        .draw()
        .map_err(drawing)?;
    for run in runs {
        chart
            .draw_series(LineSeries::new(
                tips(run).map(|p| (p[0], p[1])),
                curve_style(&run.series),
            ))
            .map_err(drawing)?;
    }
    chart
        .draw_series(LineSeries::new(
            reference.iter().map(|p| (p[0], p[1])),
            curve_style(&REFERENCE),
        ))
        .map_err(drawing)?;
    if let Some(p) = target {
        chart
            .draw_series(std::iter::once(Cross::new(
                (p[0], p[1]),
                pxi(7),
                REFERENCE.colour.stroke_width(px(2)),
            )))
            .map_err(drawing)?;
    }
    Ok(())
}

/// A centred row of legend entries. Swatches are filled rectangles as thick as the curves
/// (dashed for the reference), not polylines, so the only polylines in a curve's colour are
/// its curves.
fn legend_row(area: &Area<'_>, entries: &[(String, Series)]) -> Result<(), Failure> {
    const SWATCH: i32 = pxi(30);
    const GAP: i32 = pxi(8);
    const SPACING: i32 = pxi(34);
    let style = text_style(px(15), Pos::new(HPos::Left, VPos::Center)).color(&BLACK);
    let widths = entries
        .iter()
        .map(|(label, _)| {
            area.estimate_text_size(label, &style)
                .map(|(w, _)| i32::try_from(w).unwrap_or(i32::MAX / 8))
                .map_err(drawing)
        })
        .collect::<Result<Vec<i32>, Failure>>()?;
    let total: i32 = widths.iter().map(|w| SWATCH + GAP + w).sum::<i32>()
        + SPACING * (i32::try_from(entries.len()).unwrap_or(1) - 1);
    let (width, height) = area.dim_in_pixel();
    let mut x = (i32::try_from(width).unwrap_or(0) - total).max(0) / 2;
    let y = i32::try_from(height).unwrap_or(0) / 2;
    for ((label, series), w) in entries.iter().zip(widths) {
        let fill = series.colour.filled();
        let half = i32::try_from(px(series.width) / 2).unwrap_or(1).max(1);
        if series.name == REFERENCE.name {
            for dash in [0, 11, 22] {
                area.draw(&Rectangle::new(
                    [(x + pxi(dash), y - half), (x + pxi(dash + 8), y + half)],
                    fill,
                ))
                .map_err(drawing)?;
            }
        } else {
            area.draw(&Rectangle::new(
                [(x, y - half), (x + SWATCH, y + half)],
                fill,
            ))
            .map_err(drawing)?;
        }
        area.draw_text(label, &style, (x + SWATCH + GAP, y))
            .map_err(drawing)?;
        x += SWATCH + GAP + w + SPACING;
    }
    Ok(())
}

/// The error figure (Figs 6, 9, 11, 13): tracking error against time, one line per controller.
fn error_svg(title: &str, runs: &[Run]) -> Result<String, Failure> {
    let end = runs
        .iter()
        .filter_map(|run| run.log.records.last().map(|r| r.time))
        .fold(0.0, f64::max)
        .max(1e-3);
    let top = runs
        .iter()
        .map(|run| run.metrics.max_error_cm)
        .fold(0.0, f64::max)
        .max(0.1)
        * 1.08;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, canvas(ERROR_SIZE)).into_drawing_area();
        root.fill(&WHITE).map_err(drawing)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, px(19)).into_font().style(FontStyle::Bold))
            .margin(px(14))
            .x_label_area_size(px(48))
            .y_label_area_size(px(62))
            .build_cartesian_2d(0.0..end, 0.0..top)
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .light_line_style(BLACK.mix(0.05))
            .bold_line_style(BLACK.mix(0.12))
            .x_desc("time (s)")
            .y_desc("tracking error (cm)")
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .label_style((FONT, px(14)))
            .axis_desc_style((FONT, px(16)))
            .axis_style(BLACK.stroke_width(px(1)))
            .set_all_tick_mark_size(px(4))
            .draw()
            .map_err(drawing)?;
        for run in runs {
            let colour = run.series.colour;
            let half = i32::try_from(px(run.series.width) / 2).unwrap_or(1).max(1);
            chart
                .draw_series(LineSeries::new(
                    run.log.records.iter().map(|r| (r.time, r.tracking_error())),
                    curve_style(&run.series),
                ))
                .map_err(drawing)?
                .label(format!(
                    "{}: mean {:.2} cm",
                    display_name(run.series.name),
                    run.metrics.mean_error_cm
                ))
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - half), (x + pxi(26), y + half)], colour.filled())
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .margin(px(12))
            .legend_area_size(px(34))
            .label_font((FONT, px(15)))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.3))
            .draw()
            .map_err(drawing)?;
        root.present().map_err(drawing)?;
    }
    let series: Vec<Series> = runs.iter().map(|run| run.series).collect();
    tag_curves(&sized(&svg, ERROR_SIZE)?, &series, &["error"])
}

/// Marks each curve of `svg`: every polyline stroked in a series' colour gets
/// `class="curve" data-series="<name>" id="<view>-<name>"`, the `k`-th of a colour taking the
/// `k`-th of `views` (the views are drawn in that order), and the reference its dashes.
/// Checks that each series has exactly one curve per view.
fn tag_curves(svg: &str, series: &[Series], views: &[&str]) -> Result<String, Failure> {
    let mut seen = vec![0_usize; series.len()];
    let mut out = String::with_capacity(svg.len() + 128 * series.len() * views.len());
    for line in svg.split_inclusive('\n') {
        let found = line
            .trim_start()
            .strip_prefix("<polyline ")
            .and_then(|rest| {
                series.iter().position(|s| {
                    let RGBColor(r, g, b) = s.colour;
                    rest.contains(&format!("stroke=\"#{r:02X}{g:02X}{b:02X}\""))
                })
            });
        match found {
            Some(i) => {
                let view = views.get(seen[i]).copied().unwrap_or("extra");
                seen[i] += 1;
                let name = series[i].name;
                let mut attributes = format!(
                    "<polyline class=\"curve\" data-series=\"{name}\" id=\"{view}-{name}\" "
                );
                if name == "reference" {
                    let (on, off) = REFERENCE_DASH;
                    let _ = write!(attributes, "stroke-dasharray=\"{} {}\" ", px(on), px(off));
                }
                out.push_str(&line.replacen("<polyline ", &attributes, 1));
            }
            None => out.push_str(line),
        }
    }
    if let Some((s, n)) = series.iter().zip(&seen).find(|(_, n)| **n != views.len()) {
        return Err(Failure::runtime(format!(
            "internal: the figure has {n} curve(s) of {}, expected {}",
            s.name,
            views.len()
        )));
    }
    Ok(out)
}

/// The SVG as PNG, [`PNG_SCALE`] pixels per unit, on white, text in the embedded font.
fn rasterise(svg: &str) -> Result<Vec<u8>, Failure> {
    let resolver = usvg::FontdbResolver::new(|| {
        let mut db = usvg::fontdb::Database::new();
        for bytes in fonts() {
            db.load_font_source(usvg::fontdb::Source::Binary(Arc::new(bytes)));
        }
        db.set_sans_serif_family("DejaVu Sans");
        db.set_serif_family("DejaVu Sans");
        db
    });
    let resolvers = usvg::Resolvers {
        font: &resolver,
        ..usvg::Resolvers::default()
    };
    let options = usvg::Options {
        font_family: "DejaVu Sans".to_owned(),
        ..usvg::Options::default()
    };
    let tree = usvg::Tree::from_str(svg, &options, &resolvers)
        .map_err(|e| Failure::runtime(format!("cannot rasterise the figure: {e}")))?;
    let size = tree
        .size()
        .to_int_size()
        .scale_by(PNG_SCALE)
        .ok_or_else(|| Failure::runtime("the figure is too large to rasterise"))?;
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| Failure::runtime("the figure is too large to rasterise"))?;
    pixmap.fill(tiny_skia::Color::WHITE);
    resvg::render(
        &tree,
        tiny_skia::Transform::from_scale(PNG_SCALE, PNG_SCALE),
        &mut pixmap.as_mut(),
    );
    pixmap
        .encode_png()
        .map_err(|e| Failure::runtime(format!("cannot encode the PNG: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tagging_finds_one_curve_per_series_and_view() {
        let svg = "<svg>\n<polyline fill=\"none\" stroke=\"#0072B2\" points=\"1,2 3,4 \"/>\n\
                   <polyline fill=\"none\" stroke=\"#000000\" points=\"1,2 \"/>\n\
                   <polyline fill=\"none\" stroke=\"#0072B2\" points=\"1,2 \"/>\n</svg>\n";
        let series = [Series {
            name: "qpso-mpc",
            colour: colour_of("qpso-mpc"),
            width: CURVE_WIDTH,
        }];
        let tagged = tag_curves(svg, &series, &["oblique", "top"]).expect("tagged");
        assert_eq!(tagged.matches("class=\"curve\"").count(), 2);
        assert!(tagged.contains("id=\"oblique-qpso-mpc\""));
        assert!(tagged.contains("id=\"top-qpso-mpc\""));
        assert!(tag_curves(svg, &series, &["error"]).is_err());
    }

    #[test]
    fn equal_ranges_are_centred_and_padded() {
        let (lo, hi) = padded([1.0, 3.0].into_iter(), 0.1, 0.5);
        assert!((lo - 0.8).abs() < 1e-12 && (hi - 3.2).abs() < 1e-12);
        let (lo, hi) = padded([2.0].into_iter(), 0.0, 2.0);
        assert!((lo - 1.0).abs() < 1e-12 && (hi - 3.0).abs() < 1e-12);
        let r = widened((0.0, 2.0), 4.0);
        assert!((r.start + 1.0).abs() < 1e-12 && (r.end - 3.0).abs() < 1e-12);
    }
}
