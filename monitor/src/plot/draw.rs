//! Drawing a prepared chart into the image buffer: grid, frame, captions, lines and legend.

use plotters::backend::BitMapBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::ranged1d::Ranged;
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::element::{Circle, PathElement, Rectangle};
use plotters::style::{Color as _, RGBColor, ShapeStyle, TextStyle, WHITE};

use super::font::{draw_raster, i32_from, rasterize, text_size};
use super::layout::{legend_box, legend_rows, LegendPlace, Prepared};

pub(super) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
pub(super) type DrawResult<'a> = Result<
    (),
    plotters::drawing::DrawingAreaErrorKind<
        <BitMapBackend<'a> as plotters::backend::DrawingBackend>::ErrorType,
    >,
>;

const GRID_MAJOR: RGBColor = RGBColor(218, 218, 218);
const GRID_MINOR: RGBColor = RGBColor(240, 240, 240);
const FRAME: RGBColor = RGBColor(60, 60, 60);
const TEXT: RGBColor = RGBColor(20, 20, 20);

/// Draws one prepared chart. Long because it is the drawing, layer by layer in paint order
/// (frame, grid, series, axes, legend).
pub(super) fn draw_chart<'a>(cell: &Area<'a>, p: &Prepared) -> DrawResult<'a> {
    let (cell_w, _) = cell.dim_in_pixel();
    let (title_area, rest) = cell.split_vertically(p.title_h);
    if !p.title.is_empty() {
        let title = rasterize(&p.m.title_font(), &p.title);
        draw_raster(
            &title_area,
            &title,
            TEXT,
            ((i32_from(cell_w) - title.width) / 2, p.m.title_gap()),
            false,
        )?;
    }
    let (legend_area, rest) = rest.split_vertically(p.legend_h);

    let mut chart = ChartBuilder::on(&rest)
        .margin_top(p.top)
        .margin_bottom(p.bottom)
        .margin_left(p.left)
        .margin_right(p.right)
        .x_label_area_size(p.x_area)
        .y_label_area_size(p.y_area)
        .build_cartesian_2d(p.x.clone(), p.y.clone())?;

    let tick_style = TextStyle::from(p.m.tick_font()).color(&TEXT);
    chart
        .configure_mesh()
        .bold_line_style(GRID_MAJOR)
        .light_line_style(GRID_MINOR)
        .axis_style(FRAME)
        .set_all_tick_mark_size(p.m.tick)
        .label_style(tick_style)
        .draw()?;

    // Axis captions: x centred below the tick labels, y rotated at the far left, both centred
    // on the plot (not on the cell, which would look off-centre next to wide y labels).
    let plot_left = p.left + p.y_area;
    let plot_top = p.title_h + p.legend_h + p.top;
    let caption_font = p.m.label_font();
    if !p.x_label.is_empty() {
        let r = rasterize(&caption_font, &p.x_label);
        let y = plot_top + p.plot_h + 2 * p.m.tick + text_size(&p.m.tick_font(), "0").1 + p.m.pad;
        draw_raster(cell, &r, TEXT, (plot_left + (p.plot_w - r.width) / 2, y), false)?;
    }
    if !p.y_label.is_empty() {
        let r = rasterize(&caption_font, &p.y_label);
        let bottom = plot_top + (p.plot_h + r.width) / 2;
        draw_raster(cell, &r, TEXT, (p.left, bottom), true)?;
    }

    // Lines are drawn in pixel coordinates of the plotting area so that the 1-pixel offsets
    // below are exact integers. A 2 px line is drawn as three 1 px copies shifted right / up
    // instead of plotters' `stroke_width(2)`: that one polygonises the path and produces
    // spikes on the near-duplicate vertices a decimated 100k-sample trace is made of.
    let plot = chart.plotting_area().strip_coord_spec();
    let (pw, ph) = plot.dim_in_pixel();
    let (pw, ph) = (i32_from(pw), i32_from(ph));
    let to_px = |&(x, y): &(f64, f64)| (p.x.map(&x, (0, pw - 1)), p.y.map(&y, (ph - 1, 0)));
    for (color, width, paths) in &p.lines {
        let style = ShapeStyle::from(color).stroke_width(1);
        let offsets: &[(i32, i32)] = if *width >= 2 { &[(0, 0), (1, 0), (0, -1)] } else { &[(0, 0)] };
        for path in paths {
            let mut pixels: Vec<(i32, i32)> = path.iter().map(to_px).collect();
            pixels.dedup();
            match pixels.as_slice() {
                [] => {}
                [single] => plot.draw(&Circle::new(*single, *width + 1, color.filled()))?,
                _ => {
                    for &(dx, dy) in offsets {
                        let shifted: Vec<(i32, i32)> =
                            pixels.iter().map(|&(x, y)| (x + dx, y + dy)).collect();
                        plot.draw(&PathElement::new(shifted, style))?;
                    }
                }
            }
        }
    }
    plot.draw(&Rectangle::new([(0, 0), (pw - 1, ph - 1)], FRAME.stroke_width(1)))?;

    match p.legend_place {
        LegendPlace::None => {}
        LegendPlace::Inside(bx, by) => draw_inside_legend(&plot, p, bx, by)?,
        LegendPlace::Above => {
            // The plot starts `left + y_area` pixels into the cell; centre the rows on it.
            draw_above_legend(&legend_area, p, p.left + p.y_area, pw)?;
        }
    }
    Ok(())
}

fn draw_inside_legend<'a>(plot: &Area<'a>, p: &Prepared, bx: i32, by: i32) -> DrawResult<'a> {
    let (bw, bh) = legend_box(p);
    plot.draw(&Rectangle::new([(bx, by), (bx + bw, by + bh)], WHITE.mix(0.9).filled()))?;
    plot.draw(&Rectangle::new([(bx, by), (bx + bw, by + bh)], RGBColor(170, 170, 170).stroke_width(1)))?;
    let row = p.m.legend_row();
    for (i, (label, color)) in p.legend.iter().enumerate() {
        let cy = by + p.m.pad / 2 + row * i as i32 + row / 2;
        let sx = bx + p.m.pad;
        legend_item(plot, (sx, cy), label, *color, p)?;
    }
    Ok(())
}

fn draw_above_legend<'a>(area: &Area<'a>, p: &Prepared, plot_x: i32, plot_w: i32) -> DrawResult<'a> {
    let f = p.m.legend_font();
    let gap = (p.m.base * 1.5) as i32;
    let row_h = p.m.legend_row();
    for (r, row) in legend_rows(p).iter().enumerate() {
        let widths: Vec<i32> = row
            .iter()
            .filter_map(|&i| p.legend.get(i))
            .map(|(l, _)| p.m.swatch() + p.m.pad + text_size(&f, l).0)
            .collect();
        let total: i32 = widths.iter().sum::<i32>() + gap * (widths.len() as i32 - 1).max(0);
        let mut x = plot_x + (plot_w - total).max(0) / 2;
        let cy = row_h * r as i32 + row_h / 2;
        for (&i, w) in row.iter().zip(&widths) {
            if let Some((label, color)) = p.legend.get(i) {
                legend_item(area, (x, cy), label, *color, p)?;
            }
            x += w + gap;
        }
    }
    Ok(())
}

fn legend_item<'a>(
    area: &Area<'a>,
    (x, cy): (i32, i32),
    label: &str,
    color: RGBColor,
    p: &Prepared,
) -> DrawResult<'a> {
    let swatch = p.m.swatch();
    area.draw(&PathElement::new(vec![(x, cy), (x + swatch, cy)], color.stroke_width(3)))?;
    let text = rasterize(&p.m.legend_font(), label);
    draw_raster(area, &text, TEXT, (x + swatch + p.m.pad, cy - text.height / 2), false)
}
