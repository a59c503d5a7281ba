// Between the depth sort and the tile sort: gather tile counts in depth order, write one
// (tile, Gaussian) pair per touched tile in that order, and find each tile's range in the
// tile-sorted list. Depth order survives because the tile sort is stable.

struct Params {
    n: u32,          // Gaussians
    m: u32,          // intersections
    num_tiles: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read> depth_vals: array<u32>;
@group(0) @binding(2) var<storage, read> touched: array<u32>;
@group(0) @binding(3) var<storage, read_write> touched_sorted: array<u32>;
@group(0) @binding(4) var<storage, read> offsets: array<u32>;
@group(0) @binding(5) var<storage, read> splats: array<Splat>;
@group(0) @binding(6) var<storage, read_write> tile_keys: array<u32>;
@group(0) @binding(7) var<storage, read_write> tile_vals: array<u32>;
@group(0) @binding(8) var<storage, read> sorted_keys: array<u32>;
@group(0) @binding(9) var<storage, read_write> ranges: array<vec2<u32>>;
@group(0) @binding(10) var<uniform> params: Params;

@compute @workgroup_size(256)
fn gather_touched(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j < params.n) {
        touched_sorted[j] = touched[depth_vals[j]];
    }
}

@compute @workgroup_size(256)
fn duplicate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j >= params.n) {
        return;
    }
    let g = depth_vals[j];
    let s = splats[g];
    if (s.conic_radius.w <= 0.0) {
        return;
    }
    let rect = tile_rect(s.mean_opacity.xy, s.conic_radius.w, view);
    var o = offsets[j];
    for (var ty = rect.y; ty < rect.w; ty++) {
        for (var tx = rect.x; tx < rect.z; tx++) {
            if (o < params.m) {
                tile_keys[o] = ty * view.dims.z + tx;
                tile_vals[o] = g;
            }
            o++;
        }
    }
}

@compute @workgroup_size(256)
fn tile_ranges(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= params.m) {
        return;
    }
    let t = sorted_keys[i];
    if (i == 0u || sorted_keys[i - 1u] != t) {
        ranges[t].x = i;
    }
    if (i + 1u == params.m || sorted_keys[i + 1u] != t) {
        ranges[t].y = i + 1u;
    }
}
