// Shared declarations of the Gaussian rasteriser; prepended to project.wgsl, tiles.wgsl and
// rasterize.wgsl by plumb-render. The Rust reference is shared/render/src/project.rs.

const TILE: u32 = 16u;

struct View {
    r0: vec4<f32>,        // world-to-camera rotation rows, w = translation
    r1: vec4<f32>,
    r2: vec4<f32>,
    cam_pos: vec4<f32>,   // camera centre in the world, w = near plane
    intr: vec4<f32>,      // fx, fy, cx, cy
    params: vec4<f32>,    // width, height, low-pass (px^2), Mip-Splatting compensation (0 / 1)
    dims: vec4<u32>,      // width, height, tiles x, tiles y
    counts: vec4<u32>,    // Gaussians, SH coefficients per channel, 0, u32 words of f16 SH per Gaussian
}

struct Splat {
    mean_opacity: vec4<f32>,  // mean x, mean y, opacity, view depth
    conic_radius: vec4<f32>,  // conic a, b, c, radius (0 = culled)
    color: vec4<f32>,
}

// Tiles [x0, x1) x [y0, y1) holding a pixel centre within `r` of `m` (box test), as tile_rect in project.rs.
fn tile_span(m: f32, r: f32, size: u32, tiles: u32) -> vec2<u32> {
    let lo = max(ceil(m - r), 0.0);
    let hi = min(floor(m + r), f32(size) - 1.0);
    if (lo > hi) {
        return vec2<u32>(0u, 0u);
    }
    let t0 = u32(floor(lo / f32(TILE)));
    let t1 = min(u32(floor(hi / f32(TILE))) + 1u, tiles);
    return vec2<u32>(t0, t1);
}

fn tile_rect(mean: vec2<f32>, r: f32, v: View) -> vec4<u32> {
    let sx = tile_span(mean.x, r, v.dims.x, v.dims.z);
    let sy = tile_span(mean.y, r, v.dims.y, v.dims.w);
    return vec4<u32>(sx.x, sy.x, sx.y, sy.y);
}
