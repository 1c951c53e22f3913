//! SVG figures in the style of the paper: trajectories over the obstacles
//! with each core's track (fig. 7/9/11/19), pairwise distances (fig. 8/10),
//! distance to core (fig. 12/16), distance to target (fig. 14). Other
//! sites' vehicles (`[cluster]`), as this site planned them, are in each:
//! named `site/sysid`, grey on the time plots.
//!
//! Axes follow the paper: x (north) horizontal, y (east) vertical.

use super::{Event, EventRecord, ReportError, RunMeta, TickRecord};
use crate::swarm::{GroupId, UavId};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// Most pairs drawn one by one on the pairwise plot.
const MAX_PAIRS: usize = 28;

/// Beyond this many UAVs a plot draws them in their group's colour, thin,
/// with a legend line per group instead of one per UAV (100 legend lines
/// hid the field), and the pairwise plot shows the closest pair and the
/// mean nearest neighbour instead of the first pairs.
const MANY_UAVS: usize = 12;

/// The legend of the fills on `trajectories.svg` (what a reader, or a
/// test, finds there when the run placed any).
pub const FILL_LABEL: &str = "virtual obstacle (fill)";

/// One labelled, coloured line of (x, y) points.
type Series = (String, RGBColor, Vec<(f64, f64)>);

fn plot_err<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> ReportError + '_ {
    move |e| ReportError::Plot { path: path.to_path_buf(), message: e.to_string() }
}

fn color(i: usize) -> RGBColor {
    const C: [RGBColor; 10] = [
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
    C[i % C.len()]
}

/// Draws the four figures into `dir`.
pub(super) fn draw_all(
    dir: &Path,
    meta: &RunMeta,
    samples: Vec<&TickRecord>,
    events: &[EventRecord],
) -> Result<(), ReportError> {
    trajectories(&dir.join("trajectories.svg"), meta, &samples, events)?;
    let uav_ids: Vec<UavId> = {
        let mut v: Vec<UavId> = samples.iter().flat_map(|s| s.uavs.iter().map(|u| u.id)).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let many = uav_ids.len() > MANY_UAVS;
    let groups = group_colours(&samples);
    let color_of = |id: UavId| {
        if many {
            groups.of(id)
        } else {
            color(uav_ids.iter().position(|x| *x == id).unwrap_or(0))
        }
    };
    let mut series = if many { closest_pairs(&samples) } else { first_pairs(&samples) };
    series.extend(closest_cross_site(&samples));
    time_plot(
        &dir.join("pairwise.svg"),
        &format!("{}: distance between UAVs", meta.name),
        "distance between UAVs, m",
        &series,
        Some(meta.options.collision_m),
    )?;

    // Distance to own core and to own target.
    let mut core: BTreeMap<UavId, Vec<(f64, f64)>> = BTreeMap::new();
    let mut target: BTreeMap<UavId, Vec<(f64, f64)>> = BTreeMap::new();
    for s in &samples {
        let groups: BTreeMap<GroupId, &super::GroupRecord> = s.groups.iter().map(|g| (g.id, g)).collect();
        for u in s.uavs.iter().filter(|u| u.live) {
            if let Some(g) = u.group.and_then(|g| groups.get(&g)) {
                core.entry(u.id).or_default().push((s.t_s, (u.pos.xy() - g.core).norm()));
                target.entry(u.id).or_default().push((s.t_s, (u.pos.xy() - g.target).norm()));
            }
        }
    }
    let (remote_core, remote_target) = remote_distances(&samples);
    let to_series = |m: BTreeMap<UavId, Vec<(f64, f64)>>, remote: BTreeMap<String, Vec<(f64, f64)>>| {
        let ours = m
            .into_iter()
            .map(|(id, v)| (if many { String::new() } else { format!("UAV {id}") }, color_of(id), v));
        // Another site's in a shade apart, named `site/sysid`.
        let theirs = remote.into_iter().enumerate().map(|(k, (name, v))| (name, remote_colour(k), v));
        ours.chain(theirs).collect::<Vec<Series>>()
    };
    time_plot(
        &dir.join("core_distance.svg"),
        &format!("{}: distance from each UAV to its virtual core", meta.name),
        "distance to core, m",
        &to_series(core, remote_core),
        None,
    )?;
    time_plot(
        &dir.join("target_distance.svg"),
        &format!("{}: distance from each UAV to its target", meta.name),
        "distance to target, m",
        &to_series(target, remote_target),
        Some(meta.options.arrival_radius_m),
    )?;
    Ok(())
}

/// Each UAV's group (the last one it was seen in) and the group's colour.
struct GroupColours {
    of_uav: BTreeMap<UavId, GroupId>,
    groups: Vec<GroupId>,
}

impl GroupColours {
    fn of(&self, id: UavId) -> RGBColor {
        let g = self.of_uav.get(&id);
        color(g.and_then(|g| self.groups.iter().position(|x| x == g)).unwrap_or(self.groups.len()))
    }
}

fn group_colours(samples: &[&TickRecord]) -> GroupColours {
    let mut of_uav = BTreeMap::new();
    let mut groups = Vec::new();
    for s in samples {
        for u in &s.uavs {
            if let Some(g) = u.group {
                of_uav.insert(u.id, g);
                if !groups.contains(&g) {
                    groups.push(g);
                }
            }
        }
    }
    groups.sort_unstable();
    GroupColours { of_uav, groups }
}

/// The first [`MAX_PAIRS`] pairs of live UAVs, one line each.
fn first_pairs(samples: &[&TickRecord]) -> Vec<Series> {
    let mut pairs: BTreeMap<(UavId, UavId), Vec<(f64, f64)>> = BTreeMap::new();
    for s in samples {
        for (i, a) in s.uavs.iter().enumerate() {
            for b in &s.uavs[i + 1..] {
                if a.live && b.live {
                    let key = if a.id < b.id { (a.id, b.id) } else { (b.id, a.id) };
                    if pairs.len() < MAX_PAIRS || pairs.contains_key(&key) {
                        pairs.entry(key).or_default().push((s.t_s, (a.pos.xy() - b.pos.xy()).norm()));
                    }
                }
            }
        }
    }
    pairs.into_iter().enumerate().map(|(k, ((a, b), v))| (format!("UAV {a}-{b}"), color(k), v)).collect()
}

/// Two lines for a large swarm: the closest pair of live UAVs and the
/// mean distance to the nearest neighbour, sample by sample.
fn closest_pairs(samples: &[&TickRecord]) -> Vec<Series> {
    let (mut closest, mut mean) = (Vec::new(), Vec::new());
    let mut pts: Vec<crate::frame::Vec2> = Vec::new();
    for s in samples {
        pts.clear();
        pts.extend(s.uavs.iter().filter(|u| u.live).map(|u| u.pos.xy()));
        if pts.len() < 2 {
            continue;
        }
        let (mut min, mut sum) = (f64::INFINITY, 0.0);
        for (i, a) in pts.iter().enumerate() {
            let nn = pts
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, b)| (a - b).norm())
                .fold(f64::INFINITY, f64::min);
            min = min.min(nn);
            sum += nn;
        }
        closest.push((s.t_s, min));
        mean.push((s.t_s, sum / pts.len() as f64));
    }
    vec![
        ("closest pair".to_string(), color(3), closest),
        ("mean nearest neighbour".to_string(), color(0), mean),
    ]
}

/// The closest pair of one of ours (live) and another site's vehicle,
/// sample by sample; nothing without sites.
fn closest_cross_site(samples: &[&TickRecord]) -> Option<Series> {
    let v: Vec<(f64, f64)> =
        samples.iter().filter_map(|s| s.closest_cross_site().map(|(d, _, _)| (s.t_s, d))).collect();
    (!v.is_empty()).then(|| ("closest cross-site pair".to_string(), RGBColor(0, 0, 0), v))
}

/// Each other site's vehicle's distance to its group's core and target
/// here, by `site/sysid`, while it is in one of our groups.
fn remote_distances(samples: &[&TickRecord]) -> (ByName, ByName) {
    let (mut core, mut target) = (BTreeMap::new(), BTreeMap::new());
    for s in samples {
        for r in &s.remote {
            let Some(g) = r.group.and_then(|g| s.groups.iter().find(|x| x.id == g)) else { continue };
            let p = r.pos.xy();
            core.entry(r.name()).or_insert_with(Vec::new).push((s.t_s, (p - g.core).norm()));
            target.entry(r.name()).or_insert_with(Vec::new).push((s.t_s, (p - g.target).norm()));
        }
    }
    (core, target)
}

/// Lines by a vehicle's name.
type ByName = BTreeMap<String, Vec<(f64, f64)>>;

/// Another site's vehicles' lines: greys, darker to lighter.
fn remote_colour(k: usize) -> RGBColor {
    let v = 60 + (k % 6) as u8 * 25;
    RGBColor(v, v, v)
}

/// The trajectories chart's drawing context (north horizontal, east vertical).
type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn trajectories(
    path: &Path,
    meta: &RunMeta,
    samples: &[&TickRecord],
    events: &[EventRecord],
) -> Result<(), ReportError> {
    let e = plot_err(path);
    let (n0, n1, e0, e1) = extent(meta, samples);
    let plot_w = 760.0;
    let plot_h = (plot_w * (e1 - e0) / (n1 - n0)).clamp(300.0, 1400.0);
    let root = SVGBackend::new(path, (900, (plot_h + 110.0) as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: trajectories", meta.name), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(n0..n1, e0..e1)
        .map_err(&e)?;
    chart
        .configure_mesh()
        .x_desc("x (north), m")
        .y_desc("y (east), m")
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(&e)?;
    draw_obstacles(&mut chart, meta, path)?;
    draw_fills(&mut chart, events, path)?;
    draw_tracks(&mut chart, samples, path)?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(&e)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// The map's extent grown to every recorded position, padded 3 %:
/// `(min_n, max_n, min_e, max_e)`.
fn extent(meta: &RunMeta, samples: &[&TickRecord]) -> (f64, f64, f64, f64) {
    let [mut n0, mut e0, mut n1, mut e1] = meta.bounds;
    for s in samples {
        for p in s.uavs.iter().map(|u| u.pos).chain(s.remote.iter().map(|r| r.pos)) {
            n0 = n0.min(p.x);
            n1 = n1.max(p.x);
            e0 = e0.min(p.y);
            e1 = e1.max(p.y);
        }
    }
    let finite = [n0, e0, n1, e1].iter().all(|v| v.is_finite());
    if !finite || n1 <= n0 || e1 <= e0 {
        n0 = 0.0;
        e0 = 0.0;
        n1 = 1.0;
        e1 = 1.0;
    }
    let pad = 0.03 * (n1 - n0).max(e1 - e0);
    (n0 - pad, n1 + pad, e0 - pad, e1 + pad)
}

/// The static obstacles, from the map raster.
fn draw_obstacles(chart: &mut Chart<'_, '_>, meta: &RunMeta, path: &Path) -> Result<(), ReportError> {
    let Some(r) = &meta.raster else { return Ok(()) };
    let obstacle = RGBColor(110, 110, 110);
    let c = r.cell_m;
    let rects = r.runs.iter().map(|&(row, a, b)| {
        let x0 = r.origin[0] + row as f64 * c;
        let y0 = r.origin[1] + a as f64 * c;
        Rectangle::new([(x0, y0), (x0 + c, y0 + (b + 1 - a) as f64 * c)], obstacle.filled())
    });
    chart
        .draw_series(rects)
        .map_err(plot_err(path))?
        .label("obstacle")
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], obstacle.filled()));
    Ok(())
}

/// Every fill the run recorded (`fill_placed` events), as a disc.
fn draw_fills(chart: &mut Chart<'_, '_>, events: &[EventRecord], path: &Path) -> Result<(), ReportError> {
    let fill_color = RGBColor(255, 160, 60);
    let fills: Vec<(f64, f64, f64)> = events
        .iter()
        .filter_map(|ev| match &ev.event {
            Event::FillPlaced { center, radius_m, .. } => Some((center.x, center.y, *radius_m)),
            _ => None,
        })
        .collect();
    if fills.is_empty() {
        return Ok(());
    }
    let polys = fills.iter().map(|&(cx, cy, rad)| {
        let pts: Vec<(f64, f64)> = (0..36)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 36.0;
                (cx + rad * a.cos(), cy + rad * a.sin())
            })
            .collect();
        Polygon::new(pts, fill_color.mix(0.6).filled())
    });
    chart
        .draw_series(polys)
        .map_err(plot_err(path))?
        .label(FILL_LABEL)
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], fill_color.mix(0.6).filled()));
    Ok(())
}

/// Each live UAV's track with a dot at its start: above `MANY_UAVS` thin
/// and in its group's colour with a legend line per group, otherwise one
/// colour and legend line each.
fn draw_uav_tracks(
    chart: &mut Chart<'_, '_>,
    samples: &[&TickRecord],
    tracks: &BTreeMap<UavId, Vec<(f64, f64)>>,
    path: &Path,
) -> Result<(), ReportError> {
    let e = plot_err(path);
    if tracks.len() > MANY_UAVS {
        // A line per group in the legend, each UAV thin in its colour.
        let colours = group_colours(samples);
        let mut labelled: Vec<GroupId> = Vec::new();
        for (id, pts) in tracks {
            let c = colours.of(*id);
            let s = chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.mix(0.7).stroke_width(1)))
                .map_err(&e)?;
            if let Some(&g) = colours.of_uav.get(id).filter(|g| !labelled.contains(g)) {
                labelled.push(g);
                let n = colours.of_uav.values().filter(|x| **x == g).count();
                s.label(format!("group {g} ({n} UAVs)"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
            }
            if let Some(&p0) = pts.first() {
                chart.draw_series(std::iter::once(Circle::new(p0, 2, c.filled()))).map_err(&e)?;
            }
        }
    } else {
        for (k, (id, pts)) in tracks.iter().enumerate() {
            let c = color(k);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
                .map_err(&e)?
                .label(format!("UAV {id}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
            if let Some(&p0) = pts.first() {
                chart.draw_series(std::iter::once(Circle::new(p0, 4, c.filled()))).map_err(&e)?;
            }
        }
    }
    Ok(())
}

/// Other sites' vehicles' tracks, dotted with a ring at their start: a
/// colour and legend line each, or above `MANY_UAVS` thin in their site's
/// colour with a legend line per site (`site B (50 vehicles)`).
fn draw_remote_tracks(
    chart: &mut Chart<'_, '_>,
    remote: &ByName,
    ours: usize,
    path: &Path,
) -> Result<(), ReportError> {
    let e = plot_err(path);
    let many = remote.len() > MANY_UAVS;
    let site_of = |name: &str| name.rsplit_once('/').map_or(name, |(site, _)| site).to_string();
    let mut sites: Vec<String> = remote.keys().map(|n| site_of(n)).collect();
    sites.dedup();
    let mut labelled: Vec<String> = Vec::new();
    for (k, (name, pts)) in remote.iter().enumerate() {
        let site = site_of(name);
        let ix = sites.iter().position(|s| *s == site).unwrap_or(0);
        let (c, width, ring) = if many { (color(ours + ix), 1, 2) } else { (color(ours + k), 2, 4) };
        let s = chart
            .draw_series(DashedLineSeries::new(pts.iter().copied(), 2, 3, c.mix(0.8).stroke_width(width)))
            .map_err(&e)?;
        let label = if !many {
            Some(name.clone())
        } else if !labelled.contains(&site) {
            let n = remote.keys().filter(|r| site_of(r) == site).count();
            labelled.push(site.clone());
            Some(format!("site {site} ({n} vehicles)"))
        } else {
            None
        };
        if let Some(l) = label {
            s.label(l).legend(move |(x, y)| Circle::new((x + 10, y), 4, c.stroke_width(2)));
        }
        if let Some(&p0) = pts.first() {
            chart.draw_series(std::iter::once(Circle::new(p0, ring, c.stroke_width(width)))).map_err(&e)?;
        }
    }
    Ok(())
}

/// Each live UAV's track (a dot at its start), other sites' vehicles as
/// this site saw them (dotted, a ring at their start, named `site/sysid`),
/// each core's track, dashed, and the targets.
fn draw_tracks(chart: &mut Chart<'_, '_>, samples: &[&TickRecord], path: &Path) -> Result<(), ReportError> {
    let e = plot_err(path);
    let mut remote: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for r in samples.iter().flat_map(|s| s.remote.iter()) {
        remote.entry(r.name()).or_default().push((r.pos.x, r.pos.y));
    }
    let mut tracks: BTreeMap<UavId, Vec<(f64, f64)>> = BTreeMap::new();
    let mut cores: BTreeMap<GroupId, Vec<(f64, f64)>> = BTreeMap::new();
    let mut targets: Vec<(f64, f64)> = Vec::new();
    for s in samples {
        for u in s.uavs.iter().filter(|u| u.live) {
            tracks.entry(u.id).or_default().push((u.pos.x, u.pos.y));
        }
        for g in &s.groups {
            cores.entry(g.id).or_default().push((g.core.x, g.core.y));
            let t = (g.target.x, g.target.y);
            if !targets.contains(&t) {
                targets.push(t);
            }
        }
    }
    draw_uav_tracks(chart, samples, &tracks, path)?;
    // Other sites' colours after ours (a group's each, or a UAV's each).
    let ours = if tracks.len() > MANY_UAVS { group_colours(samples).groups.len() } else { tracks.len() };
    draw_remote_tracks(chart, &remote, ours, path)?;
    for (k, pts) in cores.values().enumerate() {
        let style = BLACK.stroke_width(1);
        let s = chart.draw_series(DashedLineSeries::new(pts.iter().copied(), 6, 4, style)).map_err(&e)?;
        if k == 0 {
            s.label(if cores.len() == 1 { "virtual core".to_string() } else { "virtual cores".to_string() })
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1)));
        }
    }
    if !targets.is_empty() {
        chart
            .draw_series(targets.iter().map(|&t| Cross::new(t, 7, RED.stroke_width(3))))
            .map_err(&e)?
            .label("target")
            .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(3)));
    }
    Ok(())
}

fn time_plot(
    path: &Path,
    title: &str,
    y_desc: &str,
    series: &[Series],
    reference: Option<f64>,
) -> Result<(), ReportError> {
    let e = plot_err(path);
    let mut t1: f64 = 1.0;
    let mut y1: f64 = reference.unwrap_or(1.0) * 1.2;
    for (_, _, v) in series {
        for &(t, y) in v {
            if t.is_finite() {
                t1 = t1.max(t);
            }
            if y.is_finite() {
                y1 = y1.max(y);
            }
        }
    }
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t1, 0.0..y1 * 1.05)
        .map_err(&e)?;
    chart
        .configure_mesh()
        .x_desc("time, s")
        .y_desc(y_desc)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(&e)?;
    for (label, c, v) in series {
        let c = *c;
        // (An unlabelled line: one of many UAVs, drawn thin, no legend line.)
        let width = if label.is_empty() { 1 } else { 2 };
        let s = chart.draw_series(LineSeries::new(v.iter().copied(), c.stroke_width(width))).map_err(&e)?;
        if !label.is_empty() {
            s.label(label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
    }
    if let Some(r) = reference {
        let s = RED.stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new([(0.0, r), (t1, r)], 6, 4, s))
            .map_err(&e)?
            .label(if y_desc.starts_with("distance between") {
                format!("collision distance {r} m")
            } else {
                format!("arrival radius {r} m")
            })
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(1)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(&e)?;
    root.present().map_err(&e)?;
    Ok(())
}
