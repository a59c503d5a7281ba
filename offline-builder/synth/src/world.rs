//! The ground-truth world: an enclosed hall (floor z = 0, walls, roof) holding axis-aligned
//! boxes and cylinders, with a floor-plan grid that the ray caster walks.
//!
//! World frame: x along the hall's width, y along its depth, z up, metres; the floor spans
//! [0, width] x [0, depth].

use serde::Serialize;

use crate::math::{Rgb, V3};

/// What an object is; recorded in scene.toml and used by the texturing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Column,
    Door,
    Sign,
    WallPanel,
    Pallet,
    Goods,
    Timber,
    SteelProfile,
    Machinery,
    Shelving,
    Barrier,
}

impl Kind {
    pub const ALL: [Kind; 11] = [
        Kind::Column,
        Kind::Door,
        Kind::Sign,
        Kind::WallPanel,
        Kind::Pallet,
        Kind::Goods,
        Kind::Timber,
        Kind::SteelProfile,
        Kind::Machinery,
        Kind::Shelving,
        Kind::Barrier,
    ];
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Box {
        min: V3,
        max: V3,
    },
    /// Axis along world axis `axis`; `c` is the centre in the other two axes (ascending
    /// order), `lo..hi` its extent along the axis.
    Cylinder {
        axis: u8,
        c: [f32; 2],
        r: f32,
        lo: f32,
        hi: f32,
    },
}

impl Shape {
    pub fn aabb(&self) -> (V3, V3) {
        match *self {
            Shape::Box { min, max } => (min, max),
            Shape::Cylinder { axis, c, r, lo, hi } => {
                let (a, b) = other_axes(axis as usize);
                let mut min = V3::default();
                let mut max = V3::default();
                set(&mut min, axis as usize, lo);
                set(&mut max, axis as usize, hi);
                set(&mut min, a, c[0] - r);
                set(&mut max, a, c[0] + r);
                set(&mut min, b, c[1] - r);
                set(&mut max, b, c[1] + r);
                (min, max)
            }
        }
    }
}

pub fn other_axes(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

fn set(v: &mut V3, axis: usize, value: f32) {
    match axis {
        0 => v.x = value,
        1 => v.y = value,
        _ => v.z = value,
    }
}

/// Surface appearance; parameters are drawn once per object so that repeated objects
/// (rack bays, pallets) repeat exactly, as they do in real halls.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Material {
    Concrete {
        tone: f32,
        seed: u32,
    },
    /// Smooth paint: deliberately low texture.
    Paint {
        colour: Rgb,
        seed: u32,
    },
    /// Painted steel with a hazard-striped foot.
    SteelColumn {
        colour: Rgb,
        seed: u32,
    },
    Timber {
        colour: Rgb,
        seed: u32,
        grain_axis: u8,
    },
    Pallet {
        seed: u32,
    },
    Cardboard {
        seed: u32,
    },
    Sacks {
        colour: Rgb,
        seed: u32,
    },
    Bricks {
        seed: u32,
    },
    Metal {
        seed: u32,
        rust: f32,
    },
    Machine {
        colour: Rgb,
        seed: u32,
    },
    Rack {
        colour: Rgb,
    },
    RollerDoor {
        colour: Rgb,
    },
    Door {
        colour: Rgb,
    },
    Sign {
        bg: Rgb,
        fg: Rgb,
        text: [u8; 8],
        len: u8,
    },
    Hazard,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Object {
    pub shape: Shape,
    pub material: Material,
    pub kind: Kind,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MarkKind {
    Yellow,
    White,
    /// Diagonal yellow/black hatching of a keep-clear zone.
    Hatch,
    /// Painted lettering (zone labels), read along +x.
    Text {
        text: [u8; 4],
        len: u8,
    },
}

/// A painted rectangle on the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorMark {
    pub min: [f32; 2],
    pub max: [f32; 2],
    pub kind: MarkKind,
}

/// An aisle: a driveable strip along a line of constant y (`along_x`) or constant x.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Aisle {
    pub along_x: bool,
    /// The constant coordinate of the centre line.
    pub at: f64,
    pub width: f64,
}

/// Which surface a ray hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    Floor,
    Roof,
    /// 0: x = 0, 1: x = width, 2: y = 0, 3: y = depth.
    Wall(u8),
    Object(u32),
}

impl Surface {
    /// Compact id for edge detection (with the face index).
    pub fn id(self) -> u32 {
        match self {
            Surface::Floor => u32::MAX,
            Surface::Roof => u32::MAX - 1,
            Surface::Wall(k) => u32::MAX - 2 - k as u32,
            Surface::Object(i) => i,
        }
    }
}

/// A ray-surface intersection with the surface coordinates the textures need.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub t: f32,
    pub p: V3,
    pub n: V3,
    pub surface: Surface,
    /// 0..5 for box faces (axis * 2 + positive), 6 cylinder mantle, 7/8 cylinder caps.
    pub face: u8,
    /// Face coordinates in metres: u to the right and v up as seen from outside for
    /// vertical faces, (x, y) for horizontal ones.
    pub uv: [f32; 2],
    /// Face extent in u and v.
    pub size: [f32; 2],
}

pub struct World {
    pub width: f32,
    pub depth: f32,
    pub height: f32,
    pub objects: Vec<Object>,
    pub marks: Vec<FloorMark>,
    pub aisles: Vec<Aisle>,
    pub pilaster_spacing: f32,
    pub lamp_spacing: f32,
    pub seed: u32,
    grid: Grid,
}

struct Grid {
    cell: f32,
    nx: usize,
    ny: usize,
    objects: Vec<Vec<u32>>,
    /// Highest object top per cell: rays passing above it skip the cell's objects.
    top: Vec<f32>,
    marks: Vec<Vec<u32>>,
}

impl Grid {
    fn new(width: f32, depth: f32, cell: f32) -> Self {
        let nx = (width / cell).ceil().max(1.0) as usize;
        let ny = (depth / cell).ceil().max(1.0) as usize;
        Grid { cell, nx, ny, objects: vec![Vec::new(); nx * ny], top: vec![0.0; nx * ny], marks: vec![Vec::new(); nx * ny] }
    }

    fn cell_range(&self, min: [f32; 2], max: [f32; 2]) -> (usize, usize, usize, usize) {
        let c = |v: f32, n: usize| ((v / self.cell).floor().max(0.0) as usize).min(n - 1);
        (c(min[0], self.nx), c(max[0], self.nx), c(min[1], self.ny), c(max[1], self.ny))
    }
}

impl World {
    pub fn new(width: f32, depth: f32, height: f32, cell: f32, seed: u32) -> Self {
        World {
            width,
            depth,
            height,
            objects: Vec::new(),
            marks: Vec::new(),
            aisles: Vec::new(),
            pilaster_spacing: 6.0,
            lamp_spacing: 6.0,
            seed,
            grid: Grid::new(width, depth, cell),
        }
    }

    pub fn add(&mut self, shape: Shape, material: Material, kind: Kind) {
        let id = self.objects.len() as u32;
        self.objects.push(Object { shape, material, kind });
        let (min, max) = shape.aabb();
        let (x0, x1, y0, y1) = self.grid.cell_range([min.x, min.y], [max.x, max.y]);
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                let c = iy * self.grid.nx + ix;
                self.grid.objects[c].push(id);
                self.grid.top[c] = self.grid.top[c].max(max.z);
            }
        }
    }

    pub fn add_box(&mut self, min: [f32; 3], max: [f32; 3], material: Material, kind: Kind) {
        let shape = Shape::Box { min: V3::new(min[0], min[1], min[2]), max: V3::new(max[0], max[1], max[2]) };
        self.add(shape, material, kind);
    }

    pub fn add_mark(&mut self, mark: FloorMark) {
        let id = self.marks.len() as u32;
        self.marks.push(mark);
        let (x0, x1, y0, y1) = self.grid.cell_range(mark.min, mark.max);
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                self.grid.marks[iy * self.grid.nx + ix].push(id);
            }
        }
    }

    /// Floor marks whose cell contains (x, y).
    pub fn marks_at(&self, x: f32, y: f32) -> impl Iterator<Item = &FloorMark> {
        let (ix, _, iy, _) = self.grid.cell_range([x, y], [x, y]);
        self.grid.marks[iy * self.grid.nx + ix].iter().map(|&i| &self.marks[i as usize])
    }

    /// Horizontal distance from (x, y) to the nearest obstacle footprint below `below_z`
    /// or wall, searched up to `radius` (returns `radius` if nothing is nearer).
    pub fn clearance(&self, x: f32, y: f32, radius: f32, below_z: f32) -> f32 {
        let mut best = radius.min(x).min(self.width - x).min(y).min(self.depth - y);
        if best <= 0.0 {
            return 0.0;
        }
        let (x0, x1, y0, y1) = self.grid.cell_range([x - radius, y - radius], [x + radius, y + radius]);
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                for &id in &self.grid.objects[iy * self.grid.nx + ix] {
                    let (min, max) = self.objects[id as usize].shape.aabb();
                    if min.z > below_z {
                        continue;
                    }
                    let dx = (min.x - x).max(x - max.x).max(0.0);
                    let dy = (min.y - y).max(y - max.y).max(0.0);
                    best = best.min((dx * dx + dy * dy).sqrt());
                }
            }
        }
        best
    }

    /// Nearest intersection of the ray `o + t d` (t > 0); `None` only for rays that start
    /// outside the hall.
    pub fn trace(&self, o: V3, d: V3) -> Option<Hit> {
        let mut best = self.trace_hall(o, d)?;
        // 2D DDA over the floor-plan grid, nearest cell first; stop once the best hit lies
        // before the next cell.
        let g = &self.grid;
        let cell = g.cell;
        let mut ix = ((o.x / cell).floor() as i64).clamp(0, g.nx as i64 - 1);
        let mut iy = ((o.y / cell).floor() as i64).clamp(0, g.ny as i64 - 1);
        let step_x = if d.x > 0.0 { 1 } else { -1 };
        let step_y = if d.y > 0.0 { 1 } else { -1 };
        let inv_x = if d.x.abs() > 1e-9 { 1.0 / d.x } else { f32::INFINITY };
        let inv_y = if d.y.abs() > 1e-9 { 1.0 / d.y } else { f32::INFINITY };
        let next_bound = |i: i64, step: i64| (if step > 0 { i + 1 } else { i }) as f32 * cell;
        let mut t_max_x = if inv_x.is_finite() { (next_bound(ix, step_x) - o.x) * inv_x } else { f32::INFINITY };
        let mut t_max_y = if inv_y.is_finite() { (next_bound(iy, step_y) - o.y) * inv_y } else { f32::INFINITY };
        let t_dx = (cell * inv_x).abs();
        let t_dy = (cell * inv_y).abs();
        let mut t_enter = 0.0f32;
        loop {
            let c = iy as usize * g.nx + ix as usize;
            let t_exit = t_max_x.min(t_max_y);
            // Lowest point of the ray inside this cell (the ray is straight, so an end).
            let z_low = (o.z + d.z * t_enter).min(o.z + d.z * t_exit.min(best.t));
            if z_low <= g.top[c] {
                for &id in &g.objects[c] {
                    if let Some(h) = intersect(&self.objects[id as usize].shape, o, d, best.t) {
                        best = Hit { surface: Surface::Object(id), ..h };
                    }
                }
            }
            t_enter = t_exit;
            if best.t <= t_exit {
                break;
            }
            if t_max_x < t_max_y {
                ix += step_x;
                t_max_x += t_dx;
            } else {
                iy += step_y;
                t_max_y += t_dy;
            }
            if ix < 0 || iy < 0 || ix >= g.nx as i64 || iy >= g.ny as i64 {
                break;
            }
        }
        Some(best)
    }

    /// The enclosing hall, seen from inside.
    fn trace_hall(&self, o: V3, d: V3) -> Option<Hit> {
        if o.x < 0.0 || o.y < 0.0 || o.z < 0.0 || o.x > self.width || o.y > self.depth || o.z > self.height {
            return None;
        }
        let mut best = (f32::INFINITY, 0usize, false);
        for axis in 0..3 {
            let (dv, ov) = (d.get(axis), o.get(axis));
            let hi = [self.width, self.depth, self.height][axis];
            if dv > 1e-9 {
                let t = (hi - ov) / dv;
                if t < best.0 {
                    best = (t, axis, true);
                }
            } else if dv < -1e-9 {
                let t = -ov / dv;
                if t < best.0 {
                    best = (t, axis, false);
                }
            }
        }
        let (t, axis, high) = best;
        if !t.is_finite() {
            return None;
        }
        let p = o + d * t;
        let (surface, n, uv, size) = match (axis, high) {
            (2, false) => (Surface::Floor, V3::new(0.0, 0.0, 1.0), [p.x, p.y], [self.width, self.depth]),
            (2, true) => (Surface::Roof, V3::new(0.0, 0.0, -1.0), [p.x, p.y], [self.width, self.depth]),
            // Walls: u runs to the right as seen from inside the hall.
            (0, false) => (Surface::Wall(0), V3::new(1.0, 0.0, 0.0), [p.y, p.z], [self.depth, self.height]),
            (0, true) => (Surface::Wall(1), V3::new(-1.0, 0.0, 0.0), [self.depth - p.y, p.z], [self.depth, self.height]),
            (1, false) => (Surface::Wall(2), V3::new(0.0, 1.0, 0.0), [self.width - p.x, p.z], [self.width, self.height]),
            _ => (Surface::Wall(3), V3::new(0.0, -1.0, 0.0), [p.x, p.z], [self.width, self.height]),
        };
        Some(Hit { t, p, n, surface, face: (axis * 2 + high as usize) as u8, uv, size })
    }

    pub fn count(&self, kind: Kind) -> usize {
        self.objects.iter().filter(|o| o.kind == kind).count()
    }
}

/// Ray-shape intersection nearer than `t_max` (t > small epsilon).
fn intersect(shape: &Shape, o: V3, d: V3, t_max: f32) -> Option<Hit> {
    const EPS: f32 = 1e-4;
    match *shape {
        Shape::Box { min, max } => {
            let mut t0 = EPS;
            let mut t1 = t_max;
            let mut axis = 3usize;
            let mut positive = false;
            for a in 0..3 {
                let (ov, dv, lo, hi) = (o.get(a), d.get(a), min.get(a), max.get(a));
                if dv.abs() < 1e-12 {
                    if ov < lo || ov > hi {
                        return None;
                    }
                    continue;
                }
                let inv = 1.0 / dv;
                let (mut ta, mut tb) = ((lo - ov) * inv, (hi - ov) * inv);
                let mut enter_positive = false;
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                    enter_positive = true;
                }
                if ta > t0 {
                    t0 = ta;
                    axis = a;
                    positive = enter_positive;
                }
                t1 = t1.min(tb);
                if t0 > t1 {
                    return None;
                }
            }
            if axis == 3 {
                return None; // origin inside the box
            }
            let p = o + d * t0;
            let n = V3::axis(axis, if positive { 1.0 } else { -1.0 });
            let (uv, size) = box_face_uv(min, max, p, axis, positive);
            Some(Hit { t: t0, p, n, surface: Surface::Floor, face: (axis * 2 + positive as usize) as u8, uv, size })
        }
        Shape::Cylinder { axis, c, r, lo, hi } => {
            let ax = axis as usize;
            let (a, b) = other_axes(ax);
            let (oa, ob) = (o.get(a) - c[0], o.get(b) - c[1]);
            let (da, db) = (d.get(a), d.get(b));
            let mut best: Option<Hit> = None;
            let qa = da * da + db * db;
            if qa > 1e-12 {
                let qb = 2.0 * (oa * da + ob * db);
                let qc = oa * oa + ob * ob - r * r;
                let disc = qb * qb - 4.0 * qa * qc;
                if disc >= 0.0 && qc > 0.0 {
                    let t = (-qb - disc.sqrt()) / (2.0 * qa);
                    if t > EPS && t < t_max {
                        let p = o + d * t;
                        let along = p.get(ax);
                        if along >= lo && along <= hi {
                            let (na, nb) = ((p.get(a) - c[0]) / r, (p.get(b) - c[1]) / r);
                            let mut n = V3::default();
                            n = n + V3::axis(a, na) + V3::axis(b, nb);
                            let ang = nb.atan2(na) + std::f32::consts::PI;
                            let uv = [ang * r, along - lo];
                            let size = [std::f32::consts::TAU * r, hi - lo];
                            best = Some(Hit { t, p, n, surface: Surface::Floor, face: 6, uv, size });
                        }
                    }
                }
            }
            // End caps.
            let (oax, dax) = (o.get(ax), d.get(ax));
            if dax.abs() > 1e-12 {
                for (plane, sign, face) in [(lo, -1.0f32, 7u8), (hi, 1.0, 8)] {
                    if (oax - plane) * sign <= 0.0 {
                        continue; // seen from inside
                    }
                    let t = (plane - oax) / dax;
                    let limit = best.map_or(t_max, |h| h.t);
                    if t > EPS && t < limit {
                        let p = o + d * t;
                        let (pa, pb) = (p.get(a) - c[0], p.get(b) - c[1]);
                        if pa * pa + pb * pb <= r * r {
                            let uv = [pa + r, pb + r];
                            best = Some(Hit { t, p, n: V3::axis(ax, sign), surface: Surface::Floor, face, uv, size: [2.0 * r; 2] });
                        }
                    }
                }
            }
            best
        }
    }
}

/// Face coordinates of a box face: u to the right, v up as seen from outside for vertical
/// faces (right = z x n), plain (x, y) for horizontal ones.
fn box_face_uv(min: V3, max: V3, p: V3, axis: usize, positive: bool) -> ([f32; 2], [f32; 2]) {
    match (axis, positive) {
        (2, _) => ([p.x - min.x, p.y - min.y], [max.x - min.x, max.y - min.y]),
        // n = +x: right = +y; n = -x: right = -y; n = +y: right = -x; n = -y: right = +x.
        (0, true) => ([p.y - min.y, p.z - min.z], [max.y - min.y, max.z - min.z]),
        (0, false) => ([max.y - p.y, p.z - min.z], [max.y - min.y, max.z - min.z]),
        (1, true) => ([max.x - p.x, p.z - min.z], [max.x - min.x, max.z - min.z]),
        _ => ([p.x - min.x, p.z - min.z], [max.x - min.x, max.z - min.z]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn empty_world() -> World {
        World::new(10.0, 8.0, 5.0, 1.0, 1)
    }

    #[test]
    fn rays_hit_floor_walls_and_roof_at_the_right_distance() {
        let w = empty_world();
        let o = V3::new(2.0, 3.0, 1.2);
        let h = w.trace(o, V3::new(0.0, 0.0, -1.0)).unwrap();
        assert_eq!(h.surface, Surface::Floor);
        assert!((h.t - 1.2).abs() < 1e-5);
        let h = w.trace(o, V3::new(1.0, 0.0, 0.0)).unwrap();
        assert_eq!(h.surface, Surface::Wall(1));
        assert!((h.t - 8.0).abs() < 1e-5);
        let h = w.trace(o, V3::new(0.0, 0.0, 1.0)).unwrap();
        assert_eq!(h.surface, Surface::Roof);
        assert!(w.trace(V3::new(-1.0, 0.0, 1.0), V3::new(1.0, 0.0, 0.0)).is_none());
    }

    #[test]
    fn nearest_object_wins_across_grid_cells() {
        let mut w = empty_world();
        w.add_box([6.0, 2.5, 0.0], [6.5, 3.5, 2.0], Material::Hazard, Kind::Barrier);
        w.add_box([4.0, 2.5, 0.0], [4.2, 3.5, 2.0], Material::Hazard, Kind::Barrier);
        let cyl = Shape::Cylinder { axis: 2, c: [8.0, 3.0], r: 0.3, lo: 0.0, hi: 5.0 };
        w.add(cyl, Material::Hazard, Kind::Column);
        let o = V3::new(1.0, 3.0, 1.0);
        let h = w.trace(o, V3::new(1.0, 0.0, 0.0)).unwrap();
        assert_eq!(h.surface, Surface::Object(1));
        assert!((h.t - 3.0).abs() < 1e-5);
        assert_eq!(h.n, V3::new(-1.0, 0.0, 0.0));
        // From behind the boxes, the cylinder.
        let h = w.trace(V3::new(9.5, 3.0, 1.0), V3::new(-1.0, 0.0, 0.0)).unwrap();
        assert_eq!(h.surface, Surface::Object(2));
        assert!((h.t - 1.2).abs() < 1e-4, "{}", h.t);
        // A diagonal ray over the low boxes reaches the wall.
        let h = w.trace(o, V3::new(1.0, 0.0, 0.5).normalized()).unwrap();
        assert!(matches!(h.surface, Surface::Object(2) | Surface::Wall(_) | Surface::Roof));
    }

    #[test]
    fn clearance_measures_footprint_distance() {
        let mut w = empty_world();
        w.add_box([4.0, 2.0, 0.0], [5.0, 3.0, 1.0], Material::Hazard, Kind::Pallet);
        assert!((w.clearance(3.0, 2.5, 5.0, 2.0) - 1.0).abs() < 1e-6);
        assert_eq!(w.clearance(4.5, 2.5, 5.0, 2.0), 0.0);
        // Objects above the height band do not block.
        assert!((w.clearance(3.0, 2.5, 5.0, -0.5) - 2.5).abs() < 1e-6);
    }
}
