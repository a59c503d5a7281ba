//! Surface appearance: procedural albedo per material and a simple, shadow-free lighting
//! model (roof lamps, sky-like ambient, darkening towards the floor).
//!
//! Detail lives at several scales (stains at metres, boards and panels at decimetres, grain
//! and speckle at millimetres) so that keypoints exist at every distance. Some materials
//! repeat exactly (cladding ribs, rack bays, bricks) and some are nearly flat (paint,
//! machine panels), as in real halls.

use crate::font;
use crate::math::{Rgb, V3, mix, scale, smoothstep, srgb};
use crate::noise::{band, band_weight, fbm, ffloor, hash_unit, rect, stripes, value_noise};
use crate::world::{Hit, MarkKind, Material, Surface, World};

const YELLOW: Rgb = [0.75, 0.52, 0.02];
const BLACK: Rgb = [0.02, 0.02, 0.02];

/// Radiance leaving the hit point towards the camera (linear, before exposure).
/// `w` is the pixel footprint in metres on the surface.
pub fn radiance(world: &World, hit: &Hit, w: f32) -> Rgb {
    let a = albedo(world, hit, w);
    if a[0] > 1.5 {
        return a; // lamps are emitters
    }
    scale(a, irradiance(world, hit))
}

fn irradiance(world: &World, hit: &Hit) -> f32 {
    let n = hit.n;
    let p = hit.p;
    // Sky-like ambient from the roof lights and the bright walls: up-facing surfaces get
    // more, and the two horizontal axes differ slightly so box faces separate.
    let mut e = 0.30 + 0.18 * n.z + 0.05 * n.x - 0.03 * n.y;
    // Point lamps under the roof, the nearest 3 x 3 of a regular grid, no shadows.
    let s = world.lamp_spacing;
    let lz = world.height - 0.3;
    let (cx, cy) = (ffloor(p.x / s), ffloor(p.y / s));
    for j in -1..=1 {
        for i in -1..=1 {
            let l = V3::new((cx + i as f32 + 0.5) * s, (cy + j as f32 + 0.5) * s, lz);
            if l.x > world.width || l.y > world.depth {
                continue;
            }
            let d = l - p;
            let d2 = d.dot(d).max(0.25);
            let cos = (n.dot(d) / d2.sqrt()).max(0.0);
            e += 5.5 * cos / d2 * (lz / 7.7).powi(2);
        }
    }
    // Crude ambient occlusion: vertical faces darken towards the floor.
    if n.z.abs() < 0.5 {
        e *= 0.72 + 0.28 * smoothstep(0.0, 0.7, p.z);
    }
    e
}

fn albedo(world: &World, hit: &Hit, w: f32) -> Rgb {
    match hit.surface {
        Surface::Floor => floor(world, hit.p.x, hit.p.y, w),
        Surface::Roof => roof(world, hit.p.x, hit.p.y, w),
        Surface::Wall(k) => wall(world, k, hit.uv[0], hit.uv[1], w),
        Surface::Object(i) => object(&world.objects[i as usize].material, hit, w),
    }
}

fn concrete(x: f32, y: f32, tone: f32, seed: u32, w: f32) -> Rgb {
    let low = fbm(x, y, seed, 0.35, 4, 0.5, w);
    let mid = fbm(x, y, seed ^ 0x51, 3.0, 4, 0.55, w);
    let fine = fbm(x, y, seed ^ 0xa7, 24.0, 3, 0.6, w);
    let stain = smoothstep(0.25, 0.6, fbm(x + 31.0, y - 7.0, seed ^ 0x3c, 0.2, 3, 0.5, w));
    let v = tone * (1.0 + 0.20 * low + 0.12 * mid + 0.10 * fine) * (1.0 - 0.3 * stain);
    [v * 1.02, v, v * 0.95]
}

fn floor(world: &World, x: f32, y: f32, w: f32) -> Rgb {
    let mut c = concrete(x, y, 0.28, world.seed, w);
    // Saw-cut joints on a 6 m grid.
    let joint = stripes(x + 0.005, 6.0, 0.012 / 6.0, w).max(stripes(y + 0.005, 6.0, 0.012 / 6.0, w));
    c = mix(c, scale(c, 0.35), joint);
    for m in world.marks_at(x, y) {
        let (x0, y0, x1, y1) = (m.min[0], m.min[1], m.max[0], m.max[1]);
        let cover = rect(x, y, x0, x1, y0, y1, w);
        if cover <= 0.0 {
            continue;
        }
        let wear = 0.75 + 0.25 * smoothstep(-0.6, 0.2, fbm(x, y, world.seed ^ 0x77, 2.0, 4, 0.5, w));
        match m.kind {
            MarkKind::Yellow => c = mix(c, scale(YELLOW, 0.8), cover * wear),
            MarkKind::White => c = mix(c, [0.62, 0.62, 0.6], cover * wear),
            MarkKind::Hatch => {
                let s = stripes(x + y, 0.5, 0.5, w * 1.4);
                c = mix(c, mix(scale(BLACK, 2.0), YELLOW, s), cover * wear);
            }
            MarkKind::Text { text, len } => {
                let t = &text[..len as usize];
                let cells_u = 6.0 * len as f32 - 1.0;
                let (cu, cv) = ((x1 - x0) / cells_u, (y1 - y0) / 7.0);
                let ink = font::text_ink(t, (x - x0) / cu, (y1 - y) / cv, w / cu.min(cv));
                c = mix(c, [0.65, 0.65, 0.62], ink * cover * wear);
            }
        }
    }
    c
}

fn roof(world: &World, x: f32, y: f32, w: f32) -> Rgb {
    let s = world.lamp_spacing;
    let (lx, ly) = (x - (ffloor(x / s) + 0.5) * s, y - (ffloor(y / s) + 0.5) * s);
    if lx.abs() < 0.6 && ly.abs() < 0.15 {
        return [6.0, 6.0, 5.6];
    }
    let base = 0.16 * (1.0 + 0.1 * fbm(x, y, world.seed ^ 0x99, 0.5, 3, 0.5, w));
    let purlin = stripes(y, 1.5, 0.12, w);
    let beam = stripes(x + 0.2, s, 0.4 / s, w);
    let v = base * (1.0 - 0.45 * purlin) * (1.0 - 0.5 * beam);
    [v, v, v * 1.05]
}

fn wall(world: &World, k: u8, u: f32, v: f32, w: f32) -> Rgb {
    let seed = world.seed.wrapping_add(k as u32 * 7919);
    let s = world.pilaster_spacing;
    let bay = ffloor(u / s) as i32;
    let bu = u - bay as f32 * s;
    let grime = 1.0 + 0.06 * fbm(u * 3.0, v * 0.25, seed ^ 0x11, 0.6, 4, 0.5, w * 3.0);
    // Precast concrete plinth, joints at each bay.
    if v < 1.0 {
        let mut c = concrete(u, v, 0.38, seed, w);
        c = mix(c, scale(c, 0.4), band(bu, 0.0, 0.02, w).max(band(v, 0.98, 1.0, w)));
        return c;
    }
    // Window band high up: bright, structured by mullions.
    let h = world.height;
    if v > h - 1.8 && v < h - 0.8 && hash_unit(bay, k as i32, seed) < 0.7 {
        let frame = stripes(bu + 0.04, 1.5, 0.08 / 1.5, w).max(band(v, h - 1.8, h - 1.74, w)).max(band(v, h - 0.86, h - 0.8, w));
        let sky = [1.6, 1.7, 1.9];
        return mix(sky, [0.08, 0.08, 0.09], frame);
    }
    let palette = [srgb(205, 208, 210), srgb(180, 190, 200), srgb(215, 210, 195), srgb(160, 170, 175)];
    let colour = palette[(hash_unit(bay, 3 + k as i32, seed) * 4.0) as usize % 4];
    let kind = hash_unit(bay, 11 + k as i32, seed);
    let c = if kind < 0.45 {
        // Corrugated cladding: exactly repetitive vertical ribs.
        let rib = stripes(bu, 0.2, 0.35, w);
        scale(colour, (0.78 + 0.22 * rib) * grime)
    } else if kind < 0.75 {
        // Horizontal sandwich panels: seams every metre, weak micro-ribs.
        let seam = stripes(v - 1.0, 1.0, 0.015, w);
        let micro = stripes(v, 0.1, 0.5, w);
        scale(colour, (0.95 + 0.04 * micro) * (1.0 - 0.6 * seam) * grime)
    } else {
        // Plain painted bay: almost no texture.
        scale(colour, 1.0 + 0.015 * value_noise(u * 0.5, v * 0.5, seed))
    };
    // Pilaster edges between bays.
    mix(c, scale(c, 0.55), band(bu, 0.0, 0.03, w).max(band(bu, s - 0.03, s, w)))
}

fn object(m: &Material, hit: &Hit, w: f32) -> Rgb {
    let [u, v] = hit.uv;
    let [su, sv] = hit.size;
    let axis = (hit.face / 2) as usize;
    let p = hit.p;
    match *m {
        Material::Concrete { tone, seed } => {
            let c = concrete(u + p.x + p.y, v, tone, seed, w);
            let form = stripes(v, 0.5, 0.02, w);
            scale(c, 1.0 - 0.25 * form)
        }
        Material::Paint { colour, seed } => scale(colour, 1.0 + 0.03 * fbm(u, v, seed, 1.0, 3, 0.5, w)),
        Material::SteelColumn { colour, seed } => {
            let c = scale(colour, 1.0 + 0.05 * fbm(u, v, seed, 2.0, 4, 0.5, w));
            if p.z < 1.2 {
                let s = stripes(u + v, 0.3, 0.5, w * 1.4);
                mix(BLACK, YELLOW, s)
            } else {
                c
            }
        }
        Material::Timber { colour, seed, grain_axis } => {
            if hit.face < 6 && axis == grain_axis as usize {
                // End grain: rings about the board centre plus checks.
                let (du, dv) = (u - 0.5 * su, v - 0.5 * sv);
                let r = (du * du + dv * dv).sqrt() + 0.01 * value_noise(u * 30.0, v * 30.0, seed);
                let ring = stripes(r, 0.012, 0.4, w);
                scale(mix(colour, srgb(230, 200, 150), 0.4), 0.85 + 0.15 * ring)
            } else {
                let (along, across) = grain_coords(hit, grain_axis as usize);
                let g = fbm(along, across * 14.0, seed, 1.0, 5, 0.55, w * 14.0);
                let knot = smoothstep(0.55, 0.8, value_noise(along * 1.5, across * 6.0, seed ^ 5));
                scale(colour, (1.0 + 0.18 * g) * (1.0 - 0.45 * knot))
            }
        }
        Material::Pallet { seed } => {
            let wood = srgb(196, 164, 118);
            let g = fbm(p.x * 3.0 + p.y, p.z * 20.0, seed, 1.0, 4, 0.5, w * 20.0);
            let wood = scale(wood, 1.0 + 0.15 * g);
            let dark = [0.03, 0.025, 0.02];
            if axis == 2 {
                // Deck boards across the short side with gaps.
                let coord = if su > sv { u } else { v };
                let board = stripes(coord, 0.145, 0.7, w);
                mix(dark, wood, board)
            } else {
                // Side: bottom board, three blocks, top board; dark openings between.
                let boards = band(v, 0.0, 0.022, w).max(band(v, sv - 0.022, sv, w));
                let block = band(u, 0.0, 0.1, w).max(band(u, 0.5 * su - 0.05, 0.5 * su + 0.05, w)).max(band(u, su - 0.1, su, w));
                mix(dark, wood, boards.max(block))
            }
        }
        Material::Cardboard { seed } => {
            let base = scale(srgb(176, 130, 84), 1.0 + 0.06 * fbm(u, v, seed, 4.0, 4, 0.5, w));
            if axis == 2 {
                let tape = band(if su > sv { v } else { u }, 0.5 * su.min(sv) - 0.025, 0.5 * su.min(sv) + 0.025, w);
                mix(base, srgb(200, 170, 120), tape)
            } else {
                // Label with a barcode, unique per box.
                let (lu0, lv0) = (0.1 * su, 0.55 * sv);
                let label = rect(u, v, lu0, lu0 + 0.16, lv0, lv0 + 0.1, w);
                if label > 0.0 {
                    let bar_i = ((u - lu0) / 0.008).floor() as i32;
                    let bar = if hash_unit(bar_i, 0, seed) < 0.5 && v < lv0 + 0.07 && u > lu0 + 0.01 && u < lu0 + 0.15 { 1.0 } else { 0.0 };
                    let fade = band_weight(1.0 / 0.016, w);
                    let ink = bar * fade + 0.3 * (1.0 - fade);
                    mix(base, mix([0.8, 0.8, 0.78], BLACK, ink), label)
                } else {
                    base
                }
            }
        }
        Material::Sacks { colour, seed } => {
            let folds = fbm(u, v, seed, 3.0, 4, 0.5, w);
            let mut c = scale(colour, 1.0 + 0.1 * folds);
            let printed = band(v, 0.3 * sv, 0.5 * sv, w);
            c = mix(c, srgb(30, 60, 140), printed);
            let cell = 0.2 * sv / 7.0;
            let ink = font::text_ink(b"CEM", (u - 0.1 * su) / cell, (0.5 * sv - v) / cell, w / cell);
            mix(c, [0.8, 0.8, 0.8], ink)
        }
        Material::Bricks { seed } => {
            let row = (v / 0.081).floor();
            let off = if row as i32 % 2 == 0 { 0.0 } else { 0.125 };
            let brick = stripes(v, 0.081, 0.88, w) * stripes(u + off, 0.25, 0.96, w);
            let tint = 0.85 + 0.3 * hash_unit(((u + off) / 0.25).floor() as i32, row as i32, seed) * band_weight(4.0, w);
            mix(srgb(150, 145, 135), scale(srgb(150, 70, 50), tint), brick)
        }
        Material::Metal { seed, rust } => {
            let g = fbm(u, v, seed, 2.0, 5, 0.55, w);
            let r = smoothstep(0.6 - rust, 0.9 - rust, fbm(u, v, seed ^ 9, 1.0, 4, 0.5, w));
            mix(scale([0.09, 0.09, 0.1], 1.0 + 0.3 * g), scale(srgb(140, 70, 30), 1.0 + 0.2 * g), r)
        }
        Material::Machine { colour, seed } => {
            let mut c = scale(colour, 1.0 + 0.02 * fbm(u, v, seed, 1.0, 3, 0.5, w));
            let seam = stripes(u, 0.6, 0.01, w).max(stripes(v, 0.6, 0.01, w));
            c = mix(c, scale(c, 0.45), seam);
            let face_seed = seed.wrapping_add(hit.face as u32);
            if axis != 2 && hash_unit(hit.face as i32, 1, face_seed) < 0.6 {
                let (vu, vv) = (su * 0.15, sv * 0.2);
                let grille = rect(u, v, vu, vu + 0.5, vv, vv + 0.3, w) * stripes(v, 0.03, 0.5, w);
                c = mix(c, BLACK, grille);
                // Warning label.
                let (wu, wv) = (su * 0.6, sv * 0.6);
                let lab = rect(u, v, wu, wu + 0.12, wv, wv + 0.12, w);
                let cell = 0.12 / 9.0;
                let ink = font::text_ink(b"!", (u - wu - cell * 3.0) / cell, (wv + 0.12 - v - cell) / cell, w / cell);
                c = mix(c, mix(YELLOW, BLACK, ink), lab);
            }
            c
        }
        Material::Rack { colour } => {
            // Perforated uprights: a column of slots, exactly repetitive.
            let narrow = if axis == 2 { su.min(sv) } else { su };
            let slot = band(u, 0.3 * narrow, 0.7 * narrow, w) * stripes(v, 0.05, 0.35, w);
            mix(colour, [0.02, 0.02, 0.03], slot)
        }
        Material::RollerDoor { colour } => {
            let rib = stripes(v, 0.09, 0.12, w);
            let rubber = band(v, 0.0, 0.06, w);
            let dirt = 1.0 - 0.25 * smoothstep(0.8, 0.0, v) * (0.6 + 0.4 * fbm(u, v, 3, 2.0, 3, 0.5, w));
            mix(scale(mix(colour, scale(colour, 0.5), rib), dirt), BLACK, rubber)
        }
        Material::Door { colour } => {
            let frame = band(u, 0.0, 0.05, w).max(band(u, su - 0.05, su, w)).max(band(v, sv - 0.05, sv, w));
            let handle = rect(u, v, su - 0.2, su - 0.08, 1.0, 1.05, w);
            let window = rect(u, v, 0.25 * su, 0.75 * su, 0.65 * sv, 0.85 * sv, w);
            let c = mix(colour, [0.5, 0.55, 0.6], window);
            mix(c, [0.05, 0.05, 0.05], frame.max(handle))
        }
        Material::Sign { bg, fg, text, len } => {
            if hit.face < 6 && su > 0.05 && sv > 0.05 {
                let len = len as usize;
                let cols = 6.0 * len as f32 + 1.0;
                let cell = (su / cols).min(sv / 9.0);
                let (u0, v0) = (0.5 * (su - cell * (cols - 2.0)), 0.5 * (sv + 7.0 * cell));
                let ink = font::text_ink(&text[..len], (u - u0) / cell, (v0 - v) / cell, w / cell);
                let border = 1.0 - rect(u, v, 0.5 * cell, su - 0.5 * cell, 0.5 * cell, sv - 0.5 * cell, w);
                mix(bg, fg, ink.max(border))
            } else {
                bg
            }
        }
        Material::Hazard => {
            let s = stripes(u + v + p.z, 0.3, 0.5, w * 1.4);
            mix(BLACK, YELLOW, s)
        }
    }
}

/// Coordinates along and across the grain on a side face of a board.
fn grain_coords(hit: &Hit, grain_axis: usize) -> (f32, f32) {
    let [u, v] = hit.uv;
    if hit.face >= 6 {
        return (v, u);
    }
    if grain_axis == 2 {
        (v, u)
    } else if hit.face / 2 == 2 {
        if grain_axis == 0 { (u, v) } else { (v, u) }
    } else {
        (u, v)
    }
}
