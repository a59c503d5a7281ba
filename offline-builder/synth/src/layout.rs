//! Procedural floor plan: aisles on a grid of lines, blocks between them filled with hall
//! content (shelving, pallet stacks, timber, steel, machinery, open areas), columns on a
//! structural grid, fixtures on the walls and paint on the floor.
//!
//! Aisles are kept free by construction (content stays inside blocks, columns are pushed
//! out of aisles), so every aisle of the graph is driveable.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::WorldConfig;
use crate::font::CHARSET;
use crate::math::{Rgb, V3, srgb};
use crate::world::{Aisle, FloorMark, Kind, MarkKind, Material, Shape, World};

/// The driveable network: nodes at aisle intersections, edges along aisles.
#[derive(Debug, Clone, Serialize)]
pub struct AisleGraph {
    pub nodes: Vec<[f64; 2]>,
    pub edges: Vec<GraphEdge>,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct GraphEdge {
    pub a: usize,
    pub b: usize,
    /// Index into `World::aisles`.
    pub aisle: usize,
}

/// What fills a block between aisles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockContent {
    Shelving,
    Pallets,
    Timber,
    Steel,
    Machinery,
    Mixed,
    Open,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Block {
    pub min: [f64; 2],
    pub max: [f64; 2],
    pub content: BlockContent,
}

pub struct Layout {
    pub world: World,
    pub graph: AisleGraph,
    pub blocks: Vec<Block>,
}

/// Margin between an aisle edge and block content.
const BLOCK_MARGIN: f64 = 0.2;
/// Free strip between a wall and the perimeter aisle (wall fixtures live there).
const WALL_STRIP: f64 = 0.3;

pub fn generate(cfg: &WorldConfig, seed: u64) -> Layout {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1);
    let (wd, dp, ht) = (cfg.width_m, cfg.depth_m, cfg.height_m);
    let mut world = World::new(wd as f32, dp as f32, ht as f32, cfg.grid_cell_m as f32, rng.random());
    world.pilaster_spacing = cfg.column_spacing_m as f32;
    world.lamp_spacing = (cfg.column_spacing_m as f32).clamp(4.0, 8.0);

    let xs = aisle_lines(cfg, wd, &mut rng); // lines of constant x (running along y)
    let ys = aisle_lines(cfg, dp, &mut rng); // lines of constant y (running along x)
    for &(at, width) in &ys {
        world.aisles.push(Aisle { along_x: true, at, width });
    }
    for &(at, width) in &xs {
        world.aisles.push(Aisle { along_x: false, at, width });
    }
    let graph = build_graph(&xs, &ys);

    let columns = place_columns(&mut world, cfg, &xs, &ys, &mut rng);
    add_pilasters(&mut world, cfg, &mut rng);

    let mut blocks = Vec::new();
    let mut contents: Vec<BlockContent> = Vec::new();
    for j in 0..ys.len() - 1 {
        for i in 0..xs.len() - 1 {
            let x0 = xs[i].0 + xs[i].1 / 2.0 + BLOCK_MARGIN;
            let x1 = xs[i + 1].0 - xs[i + 1].1 / 2.0 - BLOCK_MARGIN;
            let y0 = ys[j].0 + ys[j].1 / 2.0 + BLOCK_MARGIN;
            let y1 = ys[j + 1].0 - ys[j + 1].1 / 2.0 - BLOCK_MARGIN;
            if x1 - x0 < 0.8 || y1 - y0 < 0.8 {
                continue;
            }
            // Long blocks hold two kinds of content side by side.
            let halves = if x1 - x0 >= 3.2 && x1 - x0 >= y1 - y0 {
                let m = 0.5 * (x0 + x1);
                vec![(x0, y0, m - 0.2, y1), (m + 0.2, y0, x1, y1)]
            } else if y1 - y0 >= 3.2 {
                let m = 0.5 * (y0 + y1);
                vec![(x0, y0, x1, m - 0.2), (x0, m + 0.2, x1, y1)]
            } else {
                vec![(x0, y0, x1, y1)]
            };
            for (x0, y0, x1, y1) in halves {
                if contents.is_empty() {
                    contents = vec![
                        BlockContent::Shelving,
                        BlockContent::Pallets,
                        BlockContent::Timber,
                        BlockContent::Steel,
                        BlockContent::Machinery,
                        BlockContent::Mixed,
                    ];
                    shuffle(&mut contents, &mut rng);
                }
                let content =
                    if rng.random_bool(cfg.p_open_block.clamp(0.0, 1.0)) { BlockContent::Open } else { contents.pop().unwrap_or(BlockContent::Mixed) };
                blocks.push(Block { min: [x0, y0], max: [x1, y1], content });
            }
        }
    }
    // At least one wide open area and one shelving block when there is room.
    if blocks.len() >= 6 && !blocks.iter().any(|b| b.content == BlockContent::Open) {
        let k = rng.random_range(0..blocks.len());
        blocks[k].content = BlockContent::Open;
    }
    if blocks.len() >= 2
        && !blocks.iter().any(|b| b.content == BlockContent::Shelving)
        && let Some(b) = blocks.iter_mut().find(|b| b.content != BlockContent::Open)
    {
        b.content = BlockContent::Shelving;
    }
    let mut filler = Filler { world: &mut world, rng: &mut rng, columns: &columns };
    for (bi, b) in blocks.iter().enumerate() {
        filler.fill(b, bi);
    }
    add_wall_fixtures(&mut world, cfg, &mut rng);
    add_floor_marks(&mut world, &xs, &ys, &blocks, &mut rng);
    Layout { world, graph, blocks }
}

/// Aisle centre lines across one dimension of length `len`: two perimeter aisles close to
/// the walls and interior aisles spaced by the block size.
fn aisle_lines(cfg: &WorldConfig, len: f64, rng: &mut ChaCha8Rng) -> Vec<(f64, f64)> {
    let width = |rng: &mut ChaCha8Rng, perimeter: bool| {
        let r: f64 = rng.random();
        let range = if perimeter || r >= cfg.p_narrow + cfg.p_wide {
            cfg.normal_aisle_m
        } else if r < cfg.p_narrow {
            cfg.narrow_aisle_m
        } else {
            cfg.wide_aisle_m
        };
        rng.random_range(range[0]..=range[1])
    };
    let w_first = width(rng, true);
    let w_last = width(rng, true);
    let first = WALL_STRIP + w_first / 2.0;
    let last = len - WALL_STRIP - w_last / 2.0;
    let mean_aisle = 0.5 * (cfg.normal_aisle_m[0] + cfg.normal_aisle_m[1]);
    let mean_block = 0.5 * (cfg.block_size_m[0] + cfg.block_size_m[1]);
    let n = (((last - first) / (mean_block + mean_aisle)).round() as usize).max(1);
    let spacing = (last - first) / n as f64;
    let mut lines = vec![(first, w_first)];
    for k in 1..n {
        let jitter = rng.random_range(-0.12..=0.12) * spacing;
        lines.push((first + k as f64 * spacing + jitter, width(rng, false)));
    }
    lines.push((last, w_last));
    lines
}

fn build_graph(xs: &[(f64, f64)], ys: &[(f64, f64)]) -> AisleGraph {
    let nx = xs.len();
    let mut nodes = Vec::new();
    for &(y, _) in ys {
        for &(x, _) in xs {
            nodes.push([x, y]);
        }
    }
    let mut edges = Vec::new();
    for j in 0..ys.len() {
        for i in 0..nx - 1 {
            edges.push(GraphEdge { a: j * nx + i, b: j * nx + i + 1, aisle: j });
        }
    }
    for i in 0..nx {
        for j in 0..ys.len() - 1 {
            edges.push(GraphEdge { a: j * nx + i, b: (j + 1) * nx + i, aisle: ys.len() + i });
        }
    }
    AisleGraph { nodes, edges }
}

/// Interior columns on the structural grid, pushed out of aisles; returns their footprints.
fn place_columns(world: &mut World, cfg: &WorldConfig, xs: &[(f64, f64)], ys: &[(f64, f64)], rng: &mut ChaCha8Rng) -> Vec<[f64; 4]> {
    let s = cfg.column_spacing_m;
    let style = rng.random_range(0..3);
    let colour = [srgb(170, 40, 35), srgb(40, 80, 150), srgb(120, 120, 125)][rng.random_range(0..3)];
    let mut footprints = Vec::new();
    let half = 0.22;
    let push_out = |v: f64, lines: &[(f64, f64)]| -> Option<f64> {
        let mut v = v;
        for &(at, w) in lines {
            let reach = w / 2.0 + half + 0.05;
            if (v - at).abs() < reach {
                v = if v < at { at - reach } else { at + reach };
            }
        }
        // Still inside another aisle after the push: drop the column.
        lines.iter().all(|&(at, w)| (v - at).abs() >= w / 2.0 + half).then_some(v)
    };
    let (nxg, nyg) = ((cfg.width_m / s).ceil() as i32, (cfg.depth_m / s).ceil() as i32);
    for gj in 1..nyg {
        for gi in 1..nxg {
            let (gx, gy) = (gi as f64 * s, gj as f64 * s);
            if gx > cfg.width_m - 1.0 || gy > cfg.depth_m - 1.0 {
                continue;
            }
            let (Some(x), Some(y)) = (push_out(gx, xs), push_out(gy, ys)) else { continue };
            let (xf, yf, h) = (x as f32, y as f32, cfg.height_m as f32);
            let label = [CHARSET[10 + (gj as usize - 1) % 26], CHARSET[(gi as usize) % 10]];
            match style {
                0 => world.add_box(
                    [xf - half as f32, yf - half as f32, 0.0],
                    [xf + half as f32, yf + half as f32, h],
                    Material::Concrete { tone: 0.42, seed: rng.random() },
                    Kind::Column,
                ),
                1 => world.add_box(
                    [xf - half as f32, yf - half as f32, 0.0],
                    [xf + half as f32, yf + half as f32, h],
                    Material::SteelColumn { colour, seed: rng.random() },
                    Kind::Column,
                ),
                _ => world.add(
                    Shape::Cylinder { axis: 2, c: [xf, yf], r: half as f32, lo: 0.0, hi: h },
                    Material::Concrete { tone: 0.45, seed: rng.random() },
                    Kind::Column,
                ),
            }
            // Column labels on all four sides, just proud of the surface.
            let (a, t) = (half as f32 + 0.005, 0.01);
            let (z0, z1, hw) = (1.55, 1.85, 0.15);
            let mut text = [b' '; 8];
            text[..2].copy_from_slice(&label);
            let sign = Material::Sign { bg: srgb(240, 240, 235), fg: srgb(20, 20, 20), text, len: 2 };
            world.add_box([xf - hw, yf - a - t, z0], [xf + hw, yf - a, z1], sign, Kind::Sign);
            world.add_box([xf - hw, yf + a, z0], [xf + hw, yf + a + t, z1], sign, Kind::Sign);
            world.add_box([xf - a - t, yf - hw, z0], [xf - a, yf + hw, z1], sign, Kind::Sign);
            world.add_box([xf + a, yf - hw, z0], [xf + a + t, yf + hw, z1], sign, Kind::Sign);
            footprints.push([x - half - 0.1, y - half - 0.1, x + half + 0.1, y + half + 0.1]);
        }
    }
    footprints
}

/// Wall coordinates (wall k, along-wall u as seen from inside, distance from the wall)
/// to a world box.
fn wall_box(world: &World, k: u8, u0: f32, u1: f32, depth: f32, z0: f32, z1: f32) -> ([f32; 3], [f32; 3]) {
    let (w, d) = (world.width, world.depth);
    match k {
        0 => ([0.0, u0, z0], [depth, u1, z1]),
        1 => ([w - depth, d - u1, z0], [w, d - u0, z1]),
        2 => ([w - u1, 0.0, z0], [w - u0, depth, z1]),
        _ => ([u0, d - depth, z0], [u1, d, z1]),
    }
}

fn wall_len(world: &World, k: u8) -> f32 {
    if k < 2 { world.depth } else { world.width }
}

fn add_pilasters(world: &mut World, cfg: &WorldConfig, rng: &mut ChaCha8Rng) {
    let s = cfg.column_spacing_m as f32;
    let tone = rng.random_range(0.35..0.5);
    for k in 0..4u8 {
        let len = wall_len(world, k);
        let mut u = s;
        while u < len - 0.5 {
            let (min, max) = wall_box(world, k, u - 0.2, u + 0.2, 0.3, 0.0, world.height);
            world.add_box(min, max, Material::Concrete { tone, seed: rng.random() }, Kind::Column);
            u += s;
        }
    }
}

fn random_text(rng: &mut ChaCha8Rng, out: &mut [u8; 8]) -> u8 {
    let patterns: [&[u8]; 6] = [b"A9", b"A-99", b"AA-9", b"AAA9", b"9A-A", b"AA99"];
    let p = patterns[rng.random_range(0..patterns.len())];
    for (i, &c) in p.iter().enumerate() {
        out[i] = match c {
            b'A' => CHARSET[rng.random_range(10..36)],
            b'9' => CHARSET[rng.random_range(0..10)],
            other => other,
        };
    }
    p.len() as u8
}

fn sign_colours(rng: &mut ChaCha8Rng) -> (Rgb, Rgb) {
    let options = [
        (srgb(0, 130, 70), srgb(240, 240, 240)),
        (srgb(20, 70, 160), srgb(240, 240, 240)),
        (srgb(240, 190, 0), srgb(15, 15, 15)),
        (srgb(200, 30, 30), srgb(240, 240, 240)),
        (srgb(235, 235, 230), srgb(15, 15, 15)),
    ];
    options[rng.random_range(0..options.len())]
}

fn add_wall_fixtures(world: &mut World, cfg: &WorldConfig, rng: &mut ChaCha8Rng) {
    let s = cfg.column_spacing_m as f32;
    let h = world.height;
    for k in 0..4u8 {
        let len = wall_len(world, k);
        let mut bay0 = 0.0f32;
        while bay0 < len - 0.5 {
            let bay1 = (bay0 + s).min(len);
            let (lo, hi) = (bay0 + 0.35, bay1 - 0.35);
            bay0 += s;
            if hi - lo < 1.0 {
                continue;
            }
            let r: f32 = rng.random();
            let mut used = (lo, lo);
            if r < 0.18 && hi - lo > 3.6 {
                let dw = rng.random_range(3.0..(hi - lo).min(4.5));
                let u0 = rng.random_range(lo..hi - dw);
                let dh = (h - 1.2).min(4.5);
                let (min, max) = wall_box(world, k, u0, u0 + dw, 0.08, 0.0, dh);
                let colour = [srgb(150, 155, 160), srgb(60, 90, 140), srgb(180, 60, 40)][rng.random_range(0..3)];
                world.add_box(min, max, Material::RollerDoor { colour }, Kind::Door);
                used = (u0, u0 + dw);
            } else if r < 0.45 {
                let u0 = rng.random_range(lo..hi - 1.0);
                let (min, max) = wall_box(world, k, u0, u0 + 1.0, 0.05, 0.0, 2.1);
                let colour = [srgb(90, 110, 120), srgb(200, 200, 190), srgb(30, 100, 60)][rng.random_range(0..3)];
                world.add_box(min, max, Material::Door { colour }, Kind::Door);
                // Exit sign above the door.
                let mut text = [b' '; 8];
                text[..4].copy_from_slice(b"EXIT");
                let (min, max) = wall_box(world, k, u0 + 0.2, u0 + 0.8, 0.03, 2.25, 2.5);
                world.add_box(min, max, Material::Sign { bg: srgb(0, 130, 70), fg: srgb(240, 240, 240), text, len: 4 }, Kind::Sign);
                used = (u0, u0 + 1.0);
            }
            // Electrical cabinets and notice panels in the free part of the bay.
            let free: Vec<(f32, f32)> = [(lo, used.0 - 0.2), (used.1 + 0.2, hi)].into_iter().filter(|(a, b)| b - a > 0.8).collect();
            for (a, b) in free {
                if rng.random_bool(0.5) {
                    let cw = rng.random_range(0.5..0.9f32.min(b - a));
                    let u0 = rng.random_range(a..b - cw);
                    let z0 = rng.random_range(0.6..1.1);
                    let (min, max) = wall_box(world, k, u0, u0 + cw, 0.22, z0, z0 + rng.random_range(0.6..1.0));
                    let colour = [srgb(200, 200, 195), srgb(120, 125, 130), srgb(220, 120, 30)][rng.random_range(0..3)];
                    world.add_box(min, max, Material::Machine { colour, seed: rng.random() }, Kind::WallPanel);
                }
                if rng.random_bool(0.7) && b - a > 0.9 {
                    let sw = rng.random_range(0.4..0.9f32.min(b - a - 0.1));
                    let u0 = rng.random_range(a..b - sw);
                    let z0 = rng.random_range(1.9..2.6);
                    let (bg, fg) = sign_colours(rng);
                    let mut text = [b' '; 8];
                    let len = random_text(rng, &mut text);
                    let sh = (sw * 0.45).clamp(0.2, 0.45);
                    let (min, max) = wall_box(world, k, u0, u0 + sw, 0.02, z0, z0 + sh);
                    world.add_box(min, max, Material::Sign { bg, fg, text, len }, Kind::Sign);
                }
            }
        }
    }
}

fn add_floor_marks(world: &mut World, xs: &[(f64, f64)], ys: &[(f64, f64)], blocks: &[Block], rng: &mut ChaCha8Rng) {
    let line_w = 0.08f32;
    let colour = if rng.random_bool(0.7) { MarkKind::Yellow } else { MarkKind::White };
    // Edge lines along every aisle, interrupted where other aisles cross.
    for (lines, cross, along_x) in [(ys, xs, true), (xs, ys, false)] {
        for &(at, w) in lines.iter() {
            let (at, w) = (at as f32, w as f32);
            let mut cuts: Vec<(f32, f32)> = cross.iter().map(|&(c, cw)| (c as f32 - cw as f32 / 2.0, c as f32 + cw as f32 / 2.0)).collect();
            cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
            for win in cuts.windows(2) {
                let (s0, s1) = (win[0].1, win[1].0);
                if s1 - s0 < 0.2 {
                    continue;
                }
                for side in [-1.0f32, 1.0] {
                    let c = at + side * (w / 2.0 - 0.12);
                    let (lo, hi) = (c - line_w / 2.0, c + line_w / 2.0);
                    let mark = if along_x {
                        FloorMark { min: [s0, lo], max: [s1, hi], kind: colour }
                    } else {
                        FloorMark { min: [lo, s0], max: [hi, s1], kind: colour }
                    };
                    world.add_mark(mark);
                }
                // Painted aisle label in the middle of the segment.
                if s1 - s0 > 2.0 && w > 1.3 && rng.random_bool(0.6) {
                    let mut text = [b' '; 4];
                    text[0] = CHARSET[rng.random_range(10..36)];
                    text[1] = CHARSET[rng.random_range(0..10)];
                    let (tw, th) = (0.55f32, 0.35f32);
                    let mid = 0.5 * (s0 + s1) + rng.random_range(-0.5..0.5);
                    let (min, max) = if along_x {
                        ([mid - tw / 2.0, at - th / 2.0], [mid + tw / 2.0, at + th / 2.0])
                    } else {
                        ([at - tw / 2.0, mid - th / 2.0], [at + tw / 2.0, mid + th / 2.0])
                    };
                    world.add_mark(FloorMark { min, max, kind: MarkKind::Text { text, len: 2 } });
                }
            }
        }
    }
    // Keep-clear hatching and zone lettering in open areas.
    for b in blocks.iter().filter(|b| b.content == BlockContent::Open) {
        let (x0, y0, x1, y1) = (b.min[0] as f32, b.min[1] as f32, b.max[0] as f32, b.max[1] as f32);
        let hx = rng.random_range(x0..x0 + 0.5 * (x1 - x0));
        let hy = rng.random_range(y0..y0 + 0.5 * (y1 - y0));
        let (hw, hh) = ((x1 - x0) * 0.35, (y1 - y0) * 0.35);
        world.add_mark(FloorMark { min: [hx, hy], max: [hx + hw, hy + hh], kind: MarkKind::Hatch });
        let mut text = [b' '; 4];
        let len = 3;
        text[0] = CHARSET[rng.random_range(10..36)];
        text[1] = b'-';
        text[2] = CHARSET[rng.random_range(0..10)];
        let (tx, ty) = (x0 + 0.2 * (x1 - x0), y0 + 0.7 * (y1 - y0));
        let tw = (0.3 * (x1 - x0)).min(1.2);
        world.add_mark(FloorMark { min: [tx, ty], max: [tx + tw, ty + tw * 7.0 / 17.0], kind: MarkKind::Text { text, len } });
    }
}

fn shuffle<T>(v: &mut [T], rng: &mut ChaCha8Rng) {
    for i in (1..v.len()).rev() {
        let j = rng.random_range(0..=i);
        v.swap(i, j);
    }
}

/// Places block content, skipping anything that would touch a column.
struct Filler<'a> {
    world: &'a mut World,
    rng: &'a mut ChaCha8Rng,
    columns: &'a [[f64; 4]],
}

impl Filler<'_> {
    fn free(&self, x0: f32, y0: f32, x1: f32, y1: f32) -> bool {
        self.columns.iter().all(|c| x1 as f64 <= c[0] || x0 as f64 >= c[2] || y1 as f64 <= c[1] || y0 as f64 >= c[3])
    }

    fn fill(&mut self, b: &Block, index: usize) {
        let (x0, y0, x1, y1) = (b.min[0] as f32, b.min[1] as f32, b.max[0] as f32, b.max[1] as f32);
        let long_x = x1 - x0 >= y1 - y0;
        match b.content {
            BlockContent::Shelving => self.shelving(x0, y0, x1, y1, long_x),
            BlockContent::Pallets => self.pallets(x0, y0, x1, y1, long_x),
            BlockContent::Timber => self.timber(x0, y0, x1, y1, long_x),
            BlockContent::Steel => self.steel(x0, y0, x1, y1, long_x),
            BlockContent::Machinery => self.machinery(x0, y0, x1, y1, index),
            BlockContent::Mixed => self.mixed(x0, y0, x1, y1),
            BlockContent::Open => {}
        }
    }

    /// A box given in block-aligned coordinates (a along the long axis, b across).
    #[allow(clippy::too_many_arguments)]
    fn put(&mut self, long_x: bool, a0: f32, b0: f32, z0: f32, a1: f32, b1: f32, z1: f32, m: Material, k: Kind) -> bool {
        let (min, max) = if long_x { ([a0, b0, z0], [a1, b1, z1]) } else { ([b0, a0, z0], [b1, a1, z1]) };
        if !self.free(min[0], min[1], max[0], max[1]) {
            return false;
        }
        self.world.add_box(min, max, m, k);
        true
    }

    fn shelving(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, long_x: bool) {
        let (a0, a1, b0, b1) = if long_x { (x0, x1, y0, y1) } else { (y0, y1, x0, x1) };
        let depth = 0.9f32;
        let across = b1 - b0;
        let rows: Vec<f32> = if across >= 2.0 * depth + 0.05 {
            let c = 0.5 * (b0 + b1);
            vec![c - depth - 0.025, c + 0.025]
        } else if across >= depth {
            vec![0.5 * (b0 + b1) - depth / 2.0]
        } else {
            return;
        };
        let height = (self.world.height - 1.5).clamp(2.0, 4.2);
        let levels = ((height / 1.2).floor() as usize).max(2);
        let upright = Material::Rack { colour: srgb(30, 70, 150) };
        let beam = Material::Paint { colour: srgb(230, 100, 20), seed: 3 };
        let deck = Material::Paint { colour: srgb(150, 150, 150), seed: 4 };
        // Standard 2.7 m bays; a short block gets fewer, shorter ones (at least 1.2 m).
        let usable = a1 - a0 - 0.1;
        if usable < 1.2 {
            return;
        }
        let nbays = ((usable / 2.7).floor() as usize).max(1);
        let bay = (usable / nbays as f32).min(2.7);
        let start = a0 + 0.5 * (a1 - a0 - nbays as f32 * bay);
        for &r0 in &rows {
            let r1 = r0 + depth;
            for bi in 0..=nbays {
                let a = start + bi as f32 * bay;
                for bb in [r0, r1 - 0.08] {
                    self.put(long_x, a - 0.04, bb, 0.0, a + 0.04, bb + 0.08, height, upright, Kind::Shelving);
                }
            }
            for bi in 0..nbays {
                let a = start + bi as f32 * bay + 0.04;
                let a_end = a + bay - 0.08;
                for l in 1..=levels {
                    let z = l as f32 * (height / levels as f32) - 0.1;
                    if l < levels || z < height - 0.2 {
                        for bb in [r0, r1 - 0.05] {
                            self.put(long_x, a, bb, z - 0.1, a_end, bb + 0.05, z, beam, Kind::Shelving);
                        }
                        self.put(long_x, a, r0 + 0.05, z - 0.03, a_end, r1 - 0.05, z, deck, Kind::Shelving);
                    }
                }
                // Goods on the floor level and on every deck.
                for l in 0..levels {
                    let z = if l == 0 { 0.0 } else { l as f32 * (height / levels as f32) - 0.1 };
                    let clear = height / levels as f32 - 0.3;
                    let mut a_cur = a + 0.05;
                    while a_cur < a_end - 0.3 {
                        let wdt = self.rng.random_range(0.3..0.8f32).min(a_end - a_cur - 0.02);
                        if self.rng.random_bool(0.75) {
                            let hgt = self.rng.random_range(0.25..clear.max(0.3));
                            let dpt = self.rng.random_range(0.5..depth - 0.12);
                            let m = if self.rng.random_bool(0.8) {
                                Material::Cardboard { seed: self.rng.random() }
                            } else {
                                Material::Paint { colour: srgb(40, 90, 160), seed: self.rng.random() }
                            };
                            self.put(long_x, a_cur, r0 + 0.06, z, a_cur + wdt, r0 + 0.06 + dpt, z + hgt, m, Kind::Goods);
                        }
                        a_cur += wdt + 0.04;
                    }
                }
            }
        }
    }

    fn pallet_stack(&mut self, long_x: bool, a: f32, b: f32, layers: usize) {
        let (pl, pw) = (1.2f32, 0.8f32);
        let mut z = 0.0;
        for _ in 0..layers {
            if !self.put(long_x, a, b, z, a + pl, b + pw, z + 0.144, Material::Pallet { seed: 1 }, Kind::Pallet) {
                return;
            }
            z += 0.144;
            let kind = self.rng.random_range(0..4);
            let h = match kind {
                0 => {
                    // Cardboard boxes, 2 x 2 with individual labels.
                    let hh = self.rng.random_range(0.4..0.55);
                    for (i, j) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let (ca, cb) = (a + i as f32 * 0.6, b + j as f32 * 0.4);
                        let seed: u32 = self.rng.random();
                        self.put(long_x, ca + 0.01, cb + 0.01, z, ca + 0.59, cb + 0.39, z + hh, Material::Cardboard { seed }, Kind::Goods);
                    }
                    hh
                }
                1 => {
                    let hh = self.rng.random_range(0.5..0.7);
                    let seed: u32 = self.rng.random();
                    self.put(long_x, a + 0.02, b + 0.02, z, a + pl - 0.02, b + pw - 0.02, z + hh, Material::Bricks { seed }, Kind::Goods);
                    hh
                }
                2 => {
                    let hh = 0.6;
                    let colour = [srgb(200, 195, 180), srgb(170, 170, 165), srgb(210, 180, 120)][self.rng.random_range(0..3)];
                    let seed: u32 = self.rng.random();
                    self.put(long_x, a + 0.03, b + 0.03, z, a + pl - 0.03, b + pw - 0.03, z + hh, Material::Sacks { colour, seed }, Kind::Goods);
                    hh
                }
                _ => {
                    // Wrapped machine part: low texture.
                    let hh = self.rng.random_range(0.4..0.9);
                    self.put(
                        long_x,
                        a + 0.1,
                        b + 0.1,
                        z,
                        a + pl - 0.1,
                        b + pw - 0.1,
                        z + hh,
                        Material::Paint { colour: srgb(220, 222, 225), seed: 9 },
                        Kind::Goods,
                    );
                    hh
                }
            };
            z += h;
            if z > 2.4 {
                return;
            }
        }
    }

    fn pallets(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, long_x: bool) {
        let (a0, a1, b0, b1) = if long_x { (x0, x1, y0, y1) } else { (y0, y1, x0, x1) };
        let mut b = b0;
        while b + 0.8 <= b1 {
            let mut a = a0;
            while a + 1.2 <= a1 {
                if self.rng.random_bool(0.8) {
                    let layers = self.rng.random_range(1..=3);
                    self.pallet_stack(long_x, a, b, layers);
                }
                a += 1.2 + self.rng.random_range(0.05..0.3);
            }
            b += 0.8 + 0.2;
        }
    }

    fn timber(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, long_x: bool) {
        let (a0, a1, b0, b1) = if long_x { (x0, x1, y0, y1) } else { (y0, y1, x0, x1) };
        let colour = srgb(205, 170, 120);
        let grain_axis = if long_x { 0 } else { 1 };
        let mut b = b0;
        while b + 0.8 <= b1 {
            let len = self.rng.random_range(2.4..5.0f32).min(a1 - a0);
            let a = a0 + self.rng.random_range(0.0..(a1 - a0 - len).max(0.01));
            let (bw, bh) = ([(0.1f32, 0.2f32), (0.08, 0.16), (0.06, 0.12)])[self.rng.random_range(0..3)];
            let per_layer = ((0.9 / (bw + 0.02)).floor() as usize).clamp(3, 8);
            let layers = self.rng.random_range(3..=6);
            let mut z = 0.0;
            // Sleepers under the stack.
            for s in [a + 0.3, a + len * 0.5, a + len - 0.4] {
                self.put(
                    long_x,
                    s,
                    b,
                    0.0,
                    s + 0.1,
                    b + per_layer as f32 * (bw + 0.02),
                    0.08,
                    Material::Timber { colour: srgb(120, 95, 60), seed: 2, grain_axis: 1 - grain_axis },
                    Kind::Timber,
                );
            }
            z += 0.08;
            for l in 0..layers {
                let seed: u32 = self.rng.random();
                for i in 0..per_layer {
                    let bb = b + i as f32 * (bw + 0.02);
                    self.put(
                        long_x,
                        a,
                        bb,
                        z,
                        a + len,
                        bb + bw,
                        z + bh,
                        Material::Timber { colour, seed: seed.wrapping_add(i as u32), grain_axis },
                        Kind::Timber,
                    );
                }
                z += bh;
                if l + 1 < layers {
                    for s in [a + 0.3, a + len - 0.4] {
                        self.put(
                            long_x,
                            s,
                            b,
                            z,
                            s + 0.04,
                            b + per_layer as f32 * (bw + 0.02),
                            z + 0.025,
                            Material::Timber { colour: srgb(150, 120, 80), seed: 5, grain_axis: 1 - grain_axis },
                            Kind::Timber,
                        );
                    }
                    z += 0.025;
                }
            }
            b += per_layer as f32 * (bw + 0.02) + self.rng.random_range(0.3..0.6);
        }
    }

    fn steel(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, long_x: bool) {
        let (a0, a1, b0, b1) = if long_x { (x0, x1, y0, y1) } else { (y0, y1, x0, x1) };
        let mut b = b0;
        let mut pipes = false;
        while b + 0.7 <= b1 {
            let len = self.rng.random_range(3.0..6.0f32).min(a1 - a0);
            let a = a0 + self.rng.random_range(0.0..(a1 - a0 - len).max(0.01));
            let rust = self.rng.random_range(0.0..0.5);
            if pipes {
                // A pyramid of pipes lying along the long axis.
                let r = self.rng.random_range(0.08..0.16f32);
                let n = ((0.9 / (2.0 * r)).floor() as usize).clamp(2, 5);
                for layer in 0..n {
                    for i in 0..n - layer {
                        let cb = b + r + (i as f32 + 0.5 * layer as f32) * 2.0 * r;
                        let cz = r + layer as f32 * r * 1.732;
                        // The two coordinates across the pipe axis: (across, up) either way.
                        let c = [cb, cz];
                        let shape = Shape::Cylinder { axis: if long_x { 0 } else { 1 }, c, r, lo: a, hi: a + len };
                        let (min, max) = shape.aabb();
                        if self.free(min.x, min.y, max.x, max.y) {
                            self.world.add(shape, Material::Metal { seed: self.rng.random(), rust }, Kind::SteelProfile);
                        }
                    }
                }
                b += n as f32 * 2.0 * r + 0.4;
            } else {
                // I-profiles: flanges and web, two or three layers on sleepers.
                let (hgt, fl) = (self.rng.random_range(0.2..0.4f32), self.rng.random_range(0.12..0.2f32));
                let per = ((0.9 / (fl + 0.05)).floor() as usize).clamp(2, 6);
                for s in [a + 0.4, a + len - 0.5] {
                    self.put(
                        long_x,
                        s,
                        b,
                        0.0,
                        s + 0.1,
                        b + per as f32 * (fl + 0.05),
                        0.1,
                        Material::Timber { colour: srgb(120, 95, 60), seed: 7, grain_axis: if long_x { 1 } else { 0 } },
                        Kind::Timber,
                    );
                }
                let mut z = 0.1;
                for _ in 0..self.rng.random_range(1..=3) {
                    for i in 0..per {
                        let bb = b + i as f32 * (fl + 0.05);
                        let m = Material::Metal { seed: self.rng.random(), rust };
                        let t = 0.015;
                        self.put(long_x, a, bb, z, a + len, bb + fl, z + t, m, Kind::SteelProfile);
                        self.put(long_x, a, bb + fl / 2.0 - 0.006, z + t, a + len, bb + fl / 2.0 + 0.006, z + hgt - t, m, Kind::SteelProfile);
                        self.put(long_x, a, bb, z + hgt - t, a + len, bb + fl, z + hgt, m, Kind::SteelProfile);
                    }
                    z += hgt + 0.01;
                }
                b += per as f32 * (fl + 0.05) + 0.4;
            }
            pipes = !pipes;
        }
    }

    fn machinery(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, index: usize) {
        let colours = [srgb(235, 170, 20), srgb(220, 90, 20), srgb(40, 120, 70), srgb(50, 90, 170), srgb(200, 200, 195)];
        let colour = colours[self.rng.random_range(0..colours.len())];
        let (w, d) = ((x1 - x0).min(3.0), (y1 - y0).min(2.0));
        if w < 1.0 || d < 0.8 {
            return;
        }
        let mx = x0 + self.rng.random_range(0.0..(x1 - x0 - w).max(0.01));
        let my = y0 + self.rng.random_range(0.0..(y1 - y0 - d).max(0.01));
        let h = self.rng.random_range(1.4..2.4f32);
        let seed = self.rng.random();
        if self.put(true, mx, my, 0.0, mx + w, my + d, h, Material::Machine { colour, seed }, Kind::Machinery) {
            // Hopper on top, a control cabinet beside, a vertical pipe.
            let (hw, hd) = (w * 0.4, d * 0.5);
            self.put(true, mx + 0.2, my + 0.2, h, mx + 0.2 + hw, my + 0.2 + hd, h + 0.7, Material::Machine { colour, seed: seed ^ 1 }, Kind::Machinery);
            let pipe = Shape::Cylinder { axis: 2, c: [mx + w - 0.3, my + d - 0.3], r: 0.12, lo: h, hi: (h + 1.8).min(self.world.height - 0.5) };
            self.world.add(pipe, Material::Metal { seed: seed ^ 2, rust: 0.1 }, Kind::Machinery);
            let mut text = [b' '; 8];
            text[..2].copy_from_slice(b"M-");
            text[2] = CHARSET[(index / 10) % 10];
            text[3] = CHARSET[index % 10];
            self.put(
                true,
                mx + 0.3,
                my - 0.02,
                h - 0.5,
                mx + 0.9,
                my,
                h - 0.25,
                Material::Sign { bg: srgb(240, 240, 235), fg: srgb(20, 20, 20), text, len: 4 },
                Kind::Sign,
            );
            if x1 - (mx + w) > 0.7 {
                self.put(
                    true,
                    mx + w + 0.1,
                    my,
                    0.0,
                    mx + w + 0.6,
                    my + 0.4,
                    1.8,
                    Material::Machine { colour: srgb(150, 150, 150), seed: seed ^ 3 },
                    Kind::Machinery,
                );
            }
        }
        // Hazard barriers along part of the block edge.
        if y1 - (my + d) > 0.3 {
            let by = y1 - 0.15;
            self.put(true, x0, by, 0.0, x0 + (x1 - x0) * 0.6, by + 0.1, 1.0, Material::Hazard, Kind::Barrier);
        }
    }

    fn mixed(&mut self, x0: f32, y0: f32, x1: f32, y1: f32) {
        let n = (((x1 - x0) * (y1 - y0)) / 2.5).ceil() as usize;
        for _ in 0..n {
            let choice = self.rng.random_range(0..4);
            let (x, y) = (self.rng.random_range(x0..x1), self.rng.random_range(y0..y1));
            match choice {
                0 if x + 1.2 <= x1 && y + 0.8 <= y1 => {
                    let layers = self.rng.random_range(1..=2);
                    self.pallet_stack(true, x, y, layers);
                }
                1 => {
                    // Drums.
                    let r = 0.29;
                    if x - r >= x0
                        && x + r <= x1
                        && y - r >= y0
                        && y + r <= y1
                        && self.free(x - r, y - r, x + r, y + r)
                        && self.world.clearance(x, y, r + 0.05, 2.0) > r + 0.02
                    {
                        let colour = [srgb(30, 80, 170), srgb(190, 40, 30), srgb(60, 60, 60)][self.rng.random_range(0..3)];
                        self.world.add(Shape::Cylinder { axis: 2, c: [x, y], r, lo: 0.0, hi: 0.88 }, Material::Paint { colour, seed: 1 }, Kind::Goods);
                    }
                }
                2 if x + 0.6 <= x1 && y + 0.6 <= y1 => {
                    if self.world.clearance(x + 0.3, y + 0.3, 0.5, 2.0) > 0.35 {
                        let h = self.rng.random_range(0.4..1.2);
                        let seed: u32 = self.rng.random();
                        self.put(true, x, y, 0.0, x + 0.6, y + 0.6, h, Material::Cardboard { seed }, Kind::Goods);
                    }
                }
                _ => {
                    // Traffic cone-like bollard.
                    if x - 0.15 >= x0 && x + 0.15 <= x1 && y - 0.15 >= y0 && y + 0.15 <= y1 && self.free(x - 0.15, y - 0.15, x + 0.15, y + 0.15) {
                        self.world.add(Shape::Cylinder { axis: 2, c: [x, y], r: 0.1, lo: 0.0, hi: 1.0 }, Material::Hazard, Kind::Barrier);
                    }
                }
            }
        }
    }
}

/// A world-frame point as the ray caster's vector type.
pub fn v3(x: f64, y: f64, z: f64) -> V3 {
    V3::new(x as f32, y as f32, z as f32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Preset, SynthConfig};

    #[test]
    fn aisles_are_free_and_the_graph_is_connected() {
        for preset in [Preset::Ci, Preset::Hall] {
            let cfg = SynthConfig::preset(preset);
            let layout = generate(&cfg.world, 7);
            let g = &layout.graph;
            assert!(g.nodes.len() >= 4);
            // Every edge's centre line keeps clearance to obstacles.
            for e in &g.edges {
                let (a, b) = (g.nodes[e.a], g.nodes[e.b]);
                for k in 0..=20 {
                    let t = k as f64 / 20.0;
                    let (x, y) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
                    let c = layout.world.clearance(x as f32, y as f32, 2.0, 2.0);
                    assert!(c >= 0.5, "{preset:?}: clearance {c} at ({x:.2}, {y:.2})");
                }
            }
            // Union-find connectivity.
            let mut parent: Vec<usize> = (0..g.nodes.len()).collect();
            fn find(p: &mut [usize], i: usize) -> usize {
                if p[i] != i {
                    let r = find(p, p[i]);
                    p[i] = r;
                }
                p[i]
            }
            for e in &g.edges {
                let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
                parent[ra] = rb;
            }
            let root = find(&mut parent, 0);
            assert!((0..g.nodes.len()).all(|i| find(&mut parent, i) == root));
        }
    }

    #[test]
    fn the_hall_holds_every_kind_of_content() {
        let cfg = SynthConfig::preset(Preset::Hall);
        let layout = generate(&cfg.world, 3);
        for kind in [Kind::Column, Kind::Door, Kind::Sign, Kind::Pallet, Kind::Goods, Kind::Timber, Kind::SteelProfile, Kind::Machinery, Kind::Shelving] {
            assert!(layout.world.count(kind) > 0, "no {kind:?}");
        }
        assert!(layout.blocks.iter().any(|b| b.content == BlockContent::Open));
        let narrow = layout.world.aisles.iter().filter(|a| a.width < 1.7).count();
        let wide = layout.world.aisles.iter().filter(|a| a.width > 3.4).count();
        assert!(narrow > 0 && wide > 0, "narrow {narrow} wide {wide}");
    }

    #[test]
    fn same_seed_same_world_other_seed_other_world() {
        let cfg = SynthConfig::preset(Preset::Ci);
        let a = generate(&cfg.world, 11);
        let b = generate(&cfg.world, 11);
        let c = generate(&cfg.world, 12);
        assert_eq!(a.world.objects, b.world.objects);
        assert_ne!(a.world.objects, c.world.objects);
    }
}
