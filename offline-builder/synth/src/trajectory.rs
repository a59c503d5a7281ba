//! Robot runs: the mapping run drives every aisle in both directions (an Euler circuit of
//! the aisle graph with each aisle doubled) and keeps keyframes by distance or angle; the
//! localisation run drives elsewhere at 10 fps: laterally offset lanes, crab-wise and
//! weaving headings, diagonal crossings, turns on the spot.

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use plumb_geometry::Pose;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::{MappingConfig, QueryConfig};
use crate::layout::{AisleGraph, Block, BlockContent};
use crate::world::World;

/// What the robot was doing at a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Along an aisle's centre line (mapping).
    Aisle,
    /// Along an aisle, laterally offset from its centre line.
    OffsetLane,
    /// Along an aisle with the camera turned away from the direction of travel.
    Crab,
    /// Weaving across an aisle; the heading follows the curve.
    Weave,
    /// Diagonally through an intersection or between lanes (more than 20 deg off both aisle axes).
    Diagonal,
    /// Along an aisle between two manoeuvres.
    Transit,
    /// Diagonally across an open area.
    OpenAreaDiagonal,
    /// Rotating in place.
    TurnOnSpot,
    /// Standing still, the camera settled (no wobble): where the robot asks for a precision fix.
    Standing,
}

/// Planar robot state at one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct State {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub motion: Motion,
}

/// Appends states at a fixed frame rate.
struct PathBuilder {
    dt: f64,
    states: Vec<State>,
    x: f64,
    y: f64,
    yaw: f64,
}

fn wrap(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

impl PathBuilder {
    fn new(fps: f64, x: f64, y: f64, yaw: f64) -> Self {
        PathBuilder { dt: 1.0 / fps, states: Vec::new(), x, y, yaw }
    }

    fn push(&mut self, motion: Motion) {
        let t = self.states.len() as f64 * self.dt;
        self.states.push(State { t, x: self.x, y: self.y, yaw: self.yaw, motion });
    }

    /// Rotates in place (shortest way) unless `by` is given, which turns that far.
    fn turn(&mut self, target: f64, rate_dps: f64, by: Option<f64>) {
        let delta = by.unwrap_or_else(|| wrap(target - self.yaw));
        let steps = (delta.abs() / (rate_dps.to_radians() * self.dt)).ceil() as usize;
        let y0 = self.yaw;
        for s in 1..=steps {
            self.yaw = wrap(y0 + delta * s as f64 / steps as f64);
            self.push(Motion::TurnOnSpot);
        }
    }

    /// Drives straight to (x, y); `lateral(s)` shifts sideways (s in [0, 1]), `heading(s)`
    /// is added to the direction of travel.
    fn drive(&mut self, x: f64, y: f64, speed: f64, motion: Motion, lateral: &dyn Fn(f64) -> f64, heading: &dyn Fn(f64) -> f64) {
        let (x0, y0) = (self.x, self.y);
        let (dx, dy) = (x - x0, y - y0);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-6 {
            return;
        }
        let (ux, uy) = (dx / len, dy / len);
        let dir = uy.atan2(ux);
        let steps = (len / (speed * self.dt)).ceil().max(1.0) as usize;
        for s in 1..=steps {
            let f = s as f64 / steps as f64;
            let off = lateral(f);
            // Normal to the left of the travel direction.
            self.x = x0 + dx * f - uy * off;
            self.y = y0 + dy * f + ux * off;
            // The lateral profile tilts the direction of travel.
            let eps = 1e-3;
            let slope = (lateral((f + eps).min(1.0)) - lateral((f - eps).max(0.0))) / (2.0 * eps) / len;
            self.yaw = wrap(dir + slope.atan() + heading(f));
            self.push(motion);
        }
    }
}

/// Camera pose of a planar state: height `h`, a slow deterministic pitch/roll wobble while the
/// robot moves (none while it stands: every standing frame has the same pose).
pub fn camera_pose(s: &State, h: f64, wobble_deg: f64, phase: u64) -> Pose {
    let ph = (phase % 1000) as f64 * 0.731;
    let w = if s.motion == Motion::Standing { 0.0 } else { wobble_deg.to_radians() };
    let pitch = w * (0.7 * (0.9 * s.t + ph).sin() + 0.3 * (2.3 * s.t + 2.0 * ph).sin());
    let roll = w * (0.6 * (1.3 * s.t + 1.7 * ph).sin() + 0.4 * (3.1 * s.t + ph).sin());
    let bob = if s.motion == Motion::Standing { 0.0 } else { 0.004 * (5.0 * s.t + ph).sin() };
    let (c, sn) = (s.yaw.cos(), s.yaw.sin());
    // Level camera: z forward along the heading, x to the right, y down.
    let fwd = nalgebra::Vector3::new(c, sn, 0.0);
    let right = nalgebra::Vector3::new(sn, -c, 0.0);
    let down = nalgebra::Vector3::new(0.0, 0.0, -1.0);
    let level = Matrix3::from_columns(&[right, down, fwd]);
    // Pitch about the camera x axis, roll about its z axis.
    let tilt = Rotation3::from_euler_angles(pitch, 0.0, roll);
    let r = Rotation3::from_matrix_unchecked(level) * tilt;
    Pose::from_parts(Translation3::new(s.x, s.y, h + bob), UnitQuaternion::from_rotation_matrix(&r))
}

/// The mapping run: dense states at the SLAM rate and the indices of the keyframes.
pub struct MappingRun {
    pub states: Vec<State>,
    pub keyframes: Vec<usize>,
}

/// Euler circuit over the directed graph that holds every edge in both directions
/// (always exists for a connected graph: in-degree equals out-degree everywhere).
fn euler_circuit(graph: &AisleGraph, start: usize) -> Vec<usize> {
    let n = graph.nodes.len();
    let mut out: Vec<Vec<usize>> = vec![Vec::new(); n];
    for e in &graph.edges {
        out[e.a].push(e.b);
        out[e.b].push(e.a);
    }
    // Reverse so that pops take the lowest-numbered neighbour first (straight runs).
    for o in &mut out {
        o.reverse();
    }
    let mut stack = vec![start];
    let mut circuit = Vec::new();
    while let Some(&v) = stack.last() {
        if let Some(w) = out[v].pop() {
            stack.push(w);
        } else {
            circuit.push(v);
            stack.pop();
        }
    }
    circuit.reverse();
    circuit
}

pub fn mapping_run(graph: &AisleGraph, cfg: &MappingConfig, seed: u64) -> MappingRun {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(2);
    let circuit = euler_circuit(graph, 0);
    let p0 = graph.nodes[circuit[0]];
    let p1 = graph.nodes[circuit[1]];
    let mut pb = PathBuilder::new(cfg.fps, p0[0], p0[1], (p1[1] - p0[1]).atan2(p1[0] - p0[0]));
    pb.push(Motion::Aisle);
    for pair in circuit.windows(2) {
        let b = graph.nodes[pair[1]];
        let dir = (b[1] - pb.y).atan2(b[0] - pb.x);
        pb.turn(dir, cfg.turn_rate_dps, None);
        let (amp, ph, cycles) = (cfg.wander_m * rng.random_range(0.3..1.0), rng.random_range(0.0..std::f64::consts::TAU), rng.random_range(0.5..1.5));
        let wander = move |s: f64| amp * (std::f64::consts::PI * s).sin() * (cycles * std::f64::consts::TAU * s + ph).sin();
        pb.drive(b[0], b[1], cfg.speed_mps, Motion::Aisle, &wander, &|_| 0.0);
    }
    let states = pb.states;
    let mut keyframes = vec![0usize];
    let (dmin, amin) = (cfg.keyframe_distance_m, cfg.keyframe_angle_deg.to_radians());
    for (i, s) in states.iter().enumerate().skip(1) {
        let k = &states[*keyframes.last().expect("keyframes start non-empty")];
        let d = ((s.x - k.x).powi(2) + (s.y - k.y).powi(2)).sqrt();
        if d >= dmin || wrap(s.yaw - k.yaw).abs() >= amin - 1e-9 {
            keyframes.push(i);
        }
    }
    MappingRun { states, keyframes }
}

/// True when the straight segment keeps `clearance` to every obstacle.
fn segment_free(world: &World, a: [f64; 2], b: [f64; 2], clearance: f64) -> bool {
    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let n = (len / 0.1).ceil().max(1.0) as usize;
    (0..=n).all(|k| {
        let f = k as f64 / n as f64;
        let (x, y) = (a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f);
        world.clearance(x as f32, y as f32, clearance as f32 + 0.05, 2.2) >= clearance as f32
    })
}

/// The localisation run at `cfg.fps`, cut at `cfg.max_frames`; its last `cfg.stop_frames`
/// frames stand still where the drive ended.
pub fn query_run(world: &World, graph: &AisleGraph, blocks: &[Block], cfg: &QueryConfig, seed: u64) -> Vec<State> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(3);
    let n = graph.nodes.len();
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (i, e) in graph.edges.iter().enumerate() {
        adj[e.a].push(i);
        adj[e.b].push(i);
    }
    // Start somewhere other than where mapping started, facing an arbitrary direction.
    let mut node = rng.random_range(0..n);
    let start = graph.nodes[node];
    let mut pb = PathBuilder::new(cfg.fps, start[0], start[1], rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
    pb.push(Motion::TurnOnSpot);
    let clearance = cfg.clearance_m;
    let mut prev_edge = usize::MAX;
    let mut guard = 0;
    let driving = cfg.max_frames - cfg.stop_frames.min(cfg.max_frames);
    while pb.states.len() < driving && guard < 10_000 {
        guard += 1;
        // Next edge: avoid going straight back unless at a dead end.
        let choices: Vec<usize> = adj[node].iter().copied().filter(|&e| e != prev_edge || adj[node].len() == 1).collect();
        let ei = choices[rng.random_range(0..choices.len())];
        let e = graph.edges[ei];
        let other = if e.a == node { e.b } else { e.a };
        let (a, b) = (graph.nodes[node], graph.nodes[other]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let (ux, uy) = ((b[0] - a[0]) / len, (b[1] - a[1]) / len);
        let (nx, ny) = (-uy, ux);
        let cut = (0.3 * len).min(1.0);
        // The lane starts somewhere in the first third of the aisle stretch (joining it
        // diagonally) and runs to its end.
        let span = len - 2.0 * cut;
        let s0 = cut + rng.random_range(0.0..=0.3) * span;
        let s1 = cut + span;
        let lane_len = s1 - s0;
        // Pick the lane: the largest feasible lateral offset up to the drawn one.
        let want = rng.random_range(cfg.offset_m[0]..=cfg.offset_m[1]);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let lane = |o: f64| ([a[0] + ux * s0 + nx * o, a[1] + uy * s0 + ny * o], [a[0] + ux * s1 + nx * o, a[1] + uy * s1 + ny * o]);
        let mut offset = None;
        'search: for s in [side, -side] {
            let mut o = want;
            while o >= cfg.offset_m[0] - 1e-9 {
                let (p0, p1) = lane(s * o);
                if segment_free(world, p0, p1, clearance) {
                    offset = Some(s * o);
                    break 'search;
                }
                o -= 0.1;
            }
        }
        let style = rng.random_range(0..10);
        let (offset, motion) = match offset {
            Some(o) if style < 5 => (o, Motion::OffsetLane),
            Some(o) if style < 8 => (o, Motion::Crab),
            Some(o) => (o, Motion::Weave),
            None => (0.0, Motion::Weave),
        };
        let (p0, p1) = lane(offset);
        // Connector from where the robot stands to the lane start: a diagonal crossing.
        let here = [pb.x, pb.y];
        if !segment_free(world, here, p0, clearance) {
            connect(&mut pb, a, cfg);
        }
        connect(&mut pb, p0, cfg);
        // The lane itself.
        let lane_dir = uy.atan2(ux);
        let h_off = rng.random_range(cfg.heading_offset_deg[0]..=cfg.heading_offset_deg[1]).to_radians() * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        match motion {
            Motion::Crab => {
                pb.turn(lane_dir + h_off, cfg.turn_rate_dps, None);
                pb.drive(p1[0], p1[1], cfg.speed_mps, Motion::Crab, &|_| 0.0, &move |_| h_off);
            }
            Motion::Weave => {
                // Amplitude bounded by what stays free on both sides of the lane.
                let mut amp: f64 = 0.6;
                while amp > 0.05 {
                    let (q0, q1) = lane(offset + amp);
                    let (r0, r1) = lane(offset - amp);
                    if segment_free(world, q0, q1, clearance) && segment_free(world, r0, r1, clearance) {
                        break;
                    }
                    amp -= 0.1;
                }
                let amp = amp.max(0.0);
                let cycles = (lane_len / 4.0).max(0.5);
                pb.turn(lane_dir, cfg.turn_rate_dps, None);
                let weave = move |s: f64| amp * (cycles * std::f64::consts::TAU * s).sin();
                pb.drive(p1[0], p1[1], cfg.speed_mps, Motion::Weave, &weave, &|_| 0.0);
            }
            _ => {
                pb.turn(lane_dir, cfg.turn_rate_dps, None);
                pb.drive(p1[0], p1[1], cfg.speed_mps, Motion::OffsetLane, &|_| 0.0, &|_| 0.0);
            }
        }
        // At the end of some lanes: a turn on the spot, or a diagonal across an open area.
        let r: f64 = rng.random();
        if r < 0.2 {
            let by = rng.random_range(90.0..300.0f64).to_radians() * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            pb.turn(0.0, cfg.turn_rate_dps, Some(by));
        } else if r < 0.4
            && let Some((c0, c1)) = open_diagonal(world, blocks, [pb.x, pb.y], clearance, &mut rng)
        {
            for c in [c0, c1] {
                if segment_free(world, [pb.x, pb.y], c, clearance) {
                    let dir = (c[1] - pb.y).atan2(c[0] - pb.x);
                    pb.turn(dir, cfg.turn_rate_dps, None);
                    pb.drive(c[0], c[1], cfg.speed_mps, Motion::OpenAreaDiagonal, &|_| 0.0, &|_| 0.0);
                }
            }
            // Continue from the graph node nearest to where the robot ended up.
            node = nearest_node(graph, pb.x, pb.y);
            prev_edge = usize::MAX;
            continue;
        }
        prev_edge = ei;
        node = other;
    }
    pb.states.truncate(driving);
    if let Some(last) = pb.states.last() {
        (pb.x, pb.y, pb.yaw) = (last.x, last.y, last.yaw);
    }
    while pb.states.len() < cfg.max_frames {
        pb.push(Motion::Standing);
    }
    pb.states
}

/// Turns towards `p` and drives there; labelled diagonal when the drive crosses the aisle
/// grid at an angle, transit when it follows an aisle.
fn connect(pb: &mut PathBuilder, p: [f64; 2], cfg: &QueryConfig) {
    let dir = (p[1] - pb.y).atan2(p[0] - pb.x);
    let off_axis = {
        let m = dir.rem_euclid(std::f64::consts::FRAC_PI_2);
        m.min(std::f64::consts::FRAC_PI_2 - m)
    };
    let motion = if off_axis > 20f64.to_radians() { Motion::Diagonal } else { Motion::Transit };
    pb.turn(dir, cfg.turn_rate_dps, None);
    pb.drive(p[0], p[1], cfg.speed_mps, motion, &|_| 0.0, &|_| 0.0);
}

fn nearest_node(graph: &AisleGraph, x: f64, y: f64) -> usize {
    let d = |p: &[f64; 2]| (p[0] - x).powi(2) + (p[1] - y).powi(2);
    (0..graph.nodes.len()).min_by(|&i, &j| d(&graph.nodes[i]).total_cmp(&d(&graph.nodes[j]))).unwrap_or(0)
}

/// Corner-to-corner diagonal of an open block near `p`: the entry corner nearest to the
/// robot, the exit corner opposite.
fn open_diagonal(world: &World, blocks: &[Block], p: [f64; 2], clearance: f64, rng: &mut ChaCha8Rng) -> Option<([f64; 2], [f64; 2])> {
    let inset = clearance + 0.25;
    let mut best: Option<(f64, [f64; 2], [f64; 2])> = None;
    for b in blocks.iter().filter(|b| b.content == BlockContent::Open) {
        if b.max[0] - b.min[0] < 2.0 * inset + 1.0 || b.max[1] - b.min[1] < 2.0 * inset + 1.0 {
            continue;
        }
        let corners = [
            [b.min[0] + inset, b.min[1] + inset],
            [b.max[0] - inset, b.max[1] - inset],
            [b.max[0] - inset, b.min[1] + inset],
            [b.min[0] + inset, b.max[1] - inset],
        ];
        for k in 0..4 {
            let (c0, c1) = (corners[k], corners[k ^ 1]);
            let d = ((c0[0] - p[0]).powi(2) + (c0[1] - p[1]).powi(2)).sqrt();
            if d < 3.5 && best.is_none_or(|(bd, _, _)| d < bd) && segment_free(world, c0, c1, clearance) {
                best = Some((d, c0, c1));
            }
        }
    }
    let _ = rng;
    best.map(|(_, a, b)| (a, b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Preset, SynthConfig};
    use crate::layout::generate;

    #[test]
    fn mapping_covers_every_aisle_in_both_directions_with_keyframe_spacing() {
        let cfg = SynthConfig::preset(Preset::Ci);
        let layout = generate(&cfg.world, 4);
        let circuit = euler_circuit(&layout.graph, 0);
        assert_eq!(circuit.len(), 2 * layout.graph.edges.len() + 1);
        for e in &layout.graph.edges {
            let fwd = circuit.windows(2).any(|w| w[0] == e.a && w[1] == e.b);
            let back = circuit.windows(2).any(|w| w[0] == e.b && w[1] == e.a);
            assert!(fwd && back);
        }
        let run = mapping_run(&layout.graph, &cfg.mapping, 4);
        let kf = &run.keyframes;
        for w in kf.windows(2) {
            let (a, b) = (&run.states[w[0]], &run.states[w[1]]);
            let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt();
            let ang = wrap(a.yaw - b.yaw).abs().to_degrees();
            // A keyframe is taken as soon as either threshold is passed (one 10 fps step late at most).
            assert!(d < cfg.mapping.keyframe_distance_m + 0.06 && ang < cfg.mapping.keyframe_angle_deg + 4.1, "d {d} ang {ang}");
            assert!(d >= cfg.mapping.keyframe_distance_m - 1e-9 || ang >= cfg.mapping.keyframe_angle_deg - 1e-6);
        }
    }

    #[test]
    fn query_run_stays_in_free_space_at_the_frame_rate() {
        let cfg = SynthConfig::preset(Preset::Ci);
        let layout = generate(&cfg.world, 4);
        let q = query_run(&layout.world, &layout.graph, &layout.blocks, &cfg.query, 4);
        assert_eq!(q.len(), cfg.query.max_frames);
        for w in q.windows(2) {
            assert!((w[1].t - w[0].t - 0.1).abs() < 1e-9);
            let step = ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt();
            assert!(step <= cfg.query.speed_mps * 0.1 * 1.6 + 1e-9, "step {step}");
        }
        for s in &q {
            let c = layout.world.clearance(s.x as f32, s.y as f32, 1.0, 2.2);
            assert!(c >= cfg.query.clearance_m as f32 - 0.05, "clearance {c} at {s:?}");
        }
        assert!(q.iter().any(|s| s.motion == Motion::TurnOnSpot));
        assert!(q.iter().any(|s| matches!(s.motion, Motion::OffsetLane | Motion::Crab | Motion::Weave)));
        let mut kinds: Vec<Motion> = q.iter().map(|s| s.motion).collect();
        kinds.sort_by_key(|m| *m as u8);
        kinds.dedup();
        assert!(kinds.len() >= 4, "only {kinds:?} in the ci query run");
    }

    #[test]
    fn query_run_ends_standing_still_with_one_camera_pose() {
        let cfg = SynthConfig::preset(Preset::Ci);
        let layout = crate::layout::generate(&cfg.world, 4);
        let q = query_run(&layout.world, &layout.graph, &layout.blocks, &cfg.query, 4);
        let stop = cfg.query.stop_frames;
        assert!(stop >= 3, "the ci run needs a stop for the demo's precision fix");
        let (driving, standing) = q.split_at(q.len() - stop);
        assert!(standing.iter().all(|s| s.motion == Motion::Standing));
        assert!(driving.iter().all(|s| s.motion != Motion::Standing));
        let first = camera_pose(&standing[0], 1.2, 0.4, 7);
        for s in standing {
            let p = camera_pose(s, 1.2, 0.4, 7);
            assert!((p.translation.vector - first.translation.vector).norm() < 1e-12 && p.rotation.angle_to(&first.rotation) < 1e-12);
        }
        let last = driving.last().unwrap();
        assert!((standing[0].x, standing[0].y) == (last.x, last.y), "the robot stops where it drove to");
    }

    #[test]
    fn camera_pose_looks_along_the_heading_at_camera_height() {
        let s = State { t: 0.0, x: 1.0, y: 2.0, yaw: 0.5, motion: Motion::Aisle };
        let p = camera_pose(&s, 1.2, 0.0, 0);
        let z_axis = p.rotation * nalgebra::Vector3::z();
        assert!((z_axis - nalgebra::Vector3::new(0.5f64.cos(), 0.5f64.sin(), 0.0)).norm() < 1e-9);
        let y_axis = p.rotation * nalgebra::Vector3::y();
        assert!((y_axis - nalgebra::Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
        assert!((p.translation.vector.z - 1.2).abs() < 0.01);
    }
}
