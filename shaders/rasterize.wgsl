// Front-to-back compositing: one workgroup per 16x16 tile, one invocation per pixel. Splats of
// the tile are staged through workgroup memory 256 at a time; the workgroup stops when every
// pixel's transmittance has fallen below 1e-4 or the tile's list ends.

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> tile_vals: array<u32>;
@group(0) @binding(3) var<storage, read> splats: array<Splat>;
@group(0) @binding(4) var<storage, read_write> out_color: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out_depth: array<f32>;

var<workgroup> s_mean_opacity: array<vec4<f32>, 256>;
var<workgroup> s_conic: array<vec4<f32>, 256>;
var<workgroup> s_color: array<vec4<f32>, 256>;
var<workgroup> done_count: atomic<u32>;
var<workgroup> stop_flag: u32;

@compute @workgroup_size(16, 16)
fn rasterize(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let x = wg.x * TILE + lid.x;
    let y = wg.y * TILE + lid.y;
    let inside = x < view.dims.x && y < view.dims.y;
    let tile = wg.y * view.dims.z + wg.x;
    let range = ranges[tile];
    if (li == 0u) {
        atomicStore(&done_count, 0u);
    }
    workgroupBarrier();
    var done = !inside;
    if (done) {
        atomicAdd(&done_count, 1u);
    }
    let px = f32(x);
    let py = f32(y);
    var t = 1.0;
    var c = vec3<f32>(0.0);
    var d = 0.0;
    var start = range.x;
    loop {
        workgroupBarrier();
        if (li == 0u) {
            stop_flag = select(0u, 1u, atomicLoad(&done_count) == 256u || start >= range.y);
        }
        if (workgroupUniformLoad(&stop_flag) != 0u) {
            break;
        }
        let idx = start + li;
        if (idx < range.y) {
            let s = splats[tile_vals[idx]];
            s_mean_opacity[li] = s.mean_opacity;
            s_conic[li] = s.conic_radius;
            s_color[li] = s.color;
        }
        workgroupBarrier();
        let count = min(256u, range.y - start);
        if (!done) {
            for (var k = 0u; k < count; k++) {
                let mo = s_mean_opacity[k];
                let cn = s_conic[k];
                let dx = mo.x - px;
                let dy = mo.y - py;
                if (abs(dx) > cn.w || abs(dy) > cn.w) {
                    continue;
                }
                let power = -0.5 * (cn.x * dx * dx + cn.z * dy * dy) - cn.y * dx * dy;
                if (power > 0.0) {
                    continue;
                }
                let alpha = min(0.99, mo.z * exp(power));
                if (alpha < 1.0 / 255.0) {
                    continue;
                }
                let next_t = t * (1.0 - alpha);
                if (next_t < 1e-4) {
                    done = true;
                    atomicAdd(&done_count, 1u);
                    break;
                }
                let w = alpha * t;
                c += s_color[k].xyz * w;
                d += mo.w * w;
                t = next_t;
            }
        }
        start += 256u;
    }
    if (inside) {
        let o = y * view.dims.x + x;
        let a = 1.0 - t;
        out_color[o] = vec4<f32>(c, a);
        out_depth[o] = select(0.0, d / a, a > 0.0);
    }
}
