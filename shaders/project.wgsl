// Projection + SH evaluation: one invocation per Gaussian. Writes the splat, its depth sort key
// (view-depth bits, all-ones when culled), its index and how many tiles it touches.

struct Gauss {
    pos: vec4<f32>,    // xyz, w = opacity logit
    rot: vec4<f32>,    // quaternion w, x, y, z
    scale: vec4<f32>,  // log-scale xyz
    dc: vec4<f32>,     // SH degree-0 coefficient, rgb
}

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read> gauss: array<Gauss>;
// Non-DC SH as f16 pairs: Gaussian i owns words [i * counts.w, (i + 1) * counts.w), halves in
// (coefficient, channel) order.
@group(0) @binding(2) var<storage, read> sh: array<u32>;
@group(0) @binding(3) var<storage, read_write> splats: array<Splat>;
@group(0) @binding(4) var<storage, read_write> depth_keys: array<u32>;
@group(0) @binding(5) var<storage, read_write> depth_vals: array<u32>;
@group(0) @binding(6) var<storage, read_write> touched: array<u32>;

const SH_C0: f32 = 0.2820948;
const SH_C1: f32 = 0.48860252;

fn sh_half(i: u32, h: u32) -> f32 {
    let pair = unpack2x16float(sh[i * view.counts.w + h / 2u]);
    return select(pair.x, pair.y, (h & 1u) == 1u);
}

fn sh_coeff(i: u32, j: u32) -> vec3<f32> {
    if (j == 0u) {
        return gauss[i].dc.xyz;
    }
    let h = (j - 1u) * 3u;
    return vec3<f32>(sh_half(i, h), sh_half(i, h + 1u), sh_half(i, h + 2u));
}

fn eval_sh(i: u32, d: vec3<f32>) -> vec3<f32> {
    let k = view.counts.y;
    var c = vec3<f32>(0.5) + SH_C0 * sh_coeff(i, 0u);
    if (k > 1u) {
        c += -SH_C1 * d.y * sh_coeff(i, 1u) + SH_C1 * d.z * sh_coeff(i, 2u) - SH_C1 * d.x * sh_coeff(i, 3u);
    }
    if (k > 4u) {
        let xx = d.x * d.x; let yy = d.y * d.y; let zz = d.z * d.z;
        let xy = d.x * d.y; let yz = d.y * d.z; let xz = d.x * d.z;
        c += 1.0925485 * xy * sh_coeff(i, 4u)
           + -1.0925485 * yz * sh_coeff(i, 5u)
           + 0.31539157 * (2.0 * zz - xx - yy) * sh_coeff(i, 6u)
           + -1.0925485 * xz * sh_coeff(i, 7u)
           + 0.5462742 * (xx - yy) * sh_coeff(i, 8u);
        if (k > 9u) {
            c += -0.5900436 * d.y * (3.0 * xx - yy) * sh_coeff(i, 9u)
               + 2.8906114 * xy * d.z * sh_coeff(i, 10u)
               + -0.4570458 * d.y * (4.0 * zz - xx - yy) * sh_coeff(i, 11u)
               + 0.37317633 * d.z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh_coeff(i, 12u)
               + -0.4570458 * d.x * (4.0 * zz - xx - yy) * sh_coeff(i, 13u)
               + 1.4453057 * d.z * (xx - yy) * sh_coeff(i, 14u)
               + -0.5900436 * d.x * (xx - 3.0 * yy) * sh_coeff(i, 15u);
        }
    }
    return max(c, vec3<f32>(0.0));
}

fn cull(i: u32) {
    splats[i].conic_radius = vec4<f32>(0.0);
    depth_keys[i] = 0xffffffffu;
    touched[i] = 0u;
}

@compute @workgroup_size(256)
fn project(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= view.counts.x) {
        return;
    }
    depth_vals[i] = i;
    let g = gauss[i];
    let p = g.pos.xyz;
    let pc = vec3<f32>(dot(view.r0.xyz, p) + view.r0.w, dot(view.r1.xyz, p) + view.r1.w, dot(view.r2.xyz, p) + view.r2.w);
    let z = pc.z;
    if (!(z > view.cam_pos.w)) {
        cull(i);
        return;
    }
    let qn = length(g.rot);
    let w = g.rot.x / qn; let a = g.rot.y / qn; let b = g.rot.z / qn; let c = g.rot.w / qn;
    let s = exp(g.scale.xyz);
    // Rows of R(q) scaled by s per column: M = R diag(s).
    let m0 = vec3<f32>(1.0 - 2.0 * (b * b + c * c), 2.0 * (a * b - w * c), 2.0 * (a * c + w * b)) * s;
    let m1 = vec3<f32>(2.0 * (a * b + w * c), 1.0 - 2.0 * (a * a + c * c), 2.0 * (b * c - w * a)) * s;
    let m2 = vec3<f32>(2.0 * (a * c - w * b), 2.0 * (b * c + w * a), 1.0 - 2.0 * (a * a + b * b)) * s;
    let s00 = dot(m0, m0); let s01 = dot(m0, m1); let s02 = dot(m0, m2);
    let s11 = dot(m1, m1); let s12 = dot(m1, m2); let s22 = dot(m2, m2);

    let fx = view.intr.x; let fy = view.intr.y; let cx = view.intr.z; let cy = view.intr.w;
    let wi = view.params.x; let hi = view.params.y;
    let tx = clamp(pc.x / z, (-0.5 - 0.15 * wi - cx) / fx, (wi - 0.5 + 0.15 * wi - cx) / fx);
    let ty = clamp(pc.y / z, (-0.5 - 0.15 * hi - cy) / fy, (hi - 0.5 + 0.15 * hi - cy) / fy);
    let j0 = vec3<f32>(fx / z, 0.0, -fx * tx / z);
    let j1 = vec3<f32>(0.0, fy / z, -fy * ty / z);
    // T = J W: row r of T is sum_k J[r][k] * (row k of W).
    let t0 = j0.x * view.r0.xyz + j0.y * view.r1.xyz + j0.z * view.r2.xyz;
    let t1 = j1.x * view.r0.xyz + j1.y * view.r1.xyz + j1.z * view.r2.xyz;
    let st0 = vec3<f32>(t0.x * s00 + t0.y * s01 + t0.z * s02, t0.x * s01 + t0.y * s11 + t0.z * s12, t0.x * s02 + t0.y * s12 + t0.z * s22);
    let st1 = vec3<f32>(t1.x * s00 + t1.y * s01 + t1.z * s02, t1.x * s01 + t1.y * s11 + t1.z * s12, t1.x * s02 + t1.y * s12 + t1.z * s22);
    let a0 = dot(st0, t0);
    let b0 = dot(st0, t1);
    let c0 = dot(st1, t1);
    let ca = a0 + view.params.z;
    let cb = b0;
    let cc = c0 + view.params.z;
    let det = ca * cc - cb * cb;
    if (!(det > 0.0)) {
        cull(i);
        return;
    }
    var opacity = 1.0 / (1.0 + exp(-g.pos.w));
    if (view.params.w > 0.5) {
        opacity *= sqrt(max(a0 * c0 - b0 * b0, 0.0) / det);
    }
    let mid = 0.5 * (ca + cc);
    let lambda = mid + sqrt(max(mid * mid - det, 0.1));
    let mean = vec2<f32>(fx * pc.x / z + cx, fy * pc.y / z + cy);
    // 3 sigma, or less for a faint splat: its alpha reaches 1/255 only within
    // sqrt(-2 min_power lambda) of the mean (project.rs, splat_radius), so nothing changes.
    let min_power = log(1.0 / (255.0 * opacity)) - 1e-3;
    if (!(min_power < 0.0)) {
        cull(i);
        return;
    }
    let radius = ceil(min(3.0 * sqrt(lambda), sqrt(-2.0 * min_power * lambda)));
    let rect = tile_rect(mean, radius, view);
    if (rect.x >= rect.z || rect.y >= rect.w) {
        cull(i);
        return;
    }
    let d = p - view.cam_pos.xyz;
    let dir = d / max(length(d), 1e-12);
    let color = eval_sh(i, dir);
    splats[i] = Splat(vec4<f32>(mean, opacity, z), vec4<f32>(cc / det, -cb / det, ca / det, radius), vec4<f32>(color, 0.0));
    depth_keys[i] = bitcast<u32>(z);
    touched[i] = (rect.z - rect.x) * (rect.w - rect.y);
}
