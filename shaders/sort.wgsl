// Stable LSD radix sort of (u32 key, u32 value) pairs, 4 bits per pass.
// count: per-block digit histogram, stored digit-major (hist[digit * blocks + block]) so that
// one exclusive scan of hist gives every block's output offset per digit.
// scatter: each thread owns 8 consecutive elements; a workgroup scan over the per-thread digit
// counts gives each element its stable rank.

struct SortParams {
    n: u32,
    shift: u32,
    num_blocks: u32,
    _pad: u32,
}

const WG: u32 = 128u;
const ITEMS: u32 = 8u;
const BLOCK: u32 = 1024u;
const RADIX: u32 = 16u;

@group(0) @binding(0) var<uniform> sp: SortParams;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> vals_in: array<u32>;
@group(0) @binding(3) var<storage, read_write> hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> vals_out: array<u32>;

var<workgroup> wg_hist: array<atomic<u32>, 16>;
var<workgroup> local_counts: array<u32, 2048>; // [digit * WG + thread]
var<workgroup> sums: array<u32, 128>;

@compute @workgroup_size(128)
fn count(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    if (li < RADIX) {
        atomicStore(&wg_hist[li], 0u);
    }
    workgroupBarrier();
    let base = wg.x * BLOCK + li * ITEMS;
    for (var k = 0u; k < ITEMS; k++) {
        let i = base + k;
        if (i < sp.n) {
            atomicAdd(&wg_hist[(keys_in[i] >> sp.shift) & 15u], 1u);
        }
    }
    workgroupBarrier();
    if (li < RADIX) {
        hist[li * sp.num_blocks + wg.x] = atomicLoad(&wg_hist[li]);
    }
}

@compute @workgroup_size(128)
fn scatter(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    for (var d = 0u; d < RADIX; d++) {
        local_counts[d * WG + li] = 0u;
    }
    let base = wg.x * BLOCK + li * ITEMS;
    for (var k = 0u; k < ITEMS; k++) {
        let i = base + k;
        if (i < sp.n) {
            let d = (keys_in[i] >> sp.shift) & 15u;
            local_counts[d * WG + li] += 1u;
        }
    }
    workgroupBarrier();
    // Exclusive scan of local_counts in digit-major order; thread li owns 16 consecutive entries.
    var s = 0u;
    for (var e = 0u; e < 16u; e++) {
        s += local_counts[li * 16u + e];
    }
    sums[li] = s;
    workgroupBarrier();
    for (var off = 1u; off < WG; off = off * 2u) {
        var add = 0u;
        if (li >= off) {
            add = sums[li - off];
        }
        workgroupBarrier();
        sums[li] += add;
        workgroupBarrier();
    }
    var run = sums[li] - s;
    for (var e = 0u; e < 16u; e++) {
        let c = local_counts[li * 16u + e];
        local_counts[li * 16u + e] = run;
        run += c;
    }
    workgroupBarrier();
    var seen: array<u32, 16>;
    for (var d = 0u; d < RADIX; d++) {
        seen[d] = 0u;
    }
    for (var k = 0u; k < ITEMS; k++) {
        let i = base + k;
        if (i < sp.n) {
            let key = keys_in[i];
            let d = (key >> sp.shift) & 15u;
            let dst = hist[d * sp.num_blocks + wg.x] + local_counts[d * WG + li] - local_counts[d * WG] + seen[d];
            seen[d] += 1u;
            keys_out[dst] = key;
            vals_out[dst] = vals_in[i];
        }
    }
}
