// Exclusive prefix sum of u32, in place, 1024 elements per workgroup (256 threads x 4).
// The host scans the block sums recursively and adds them back with add_offsets.

struct ScanParams {
    n: u32,
    _a: u32,
    _b: u32,
    _c: u32,
}

@group(0) @binding(0) var<uniform> sp: ScanParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> block_sums: array<u32>;

var<workgroup> partial: array<u32, 256>;

@compute @workgroup_size(256)
fn scan_blocks(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let base = wg.x * 1024u + li * 4u;
    var v: array<u32, 4>;
    var sum = 0u;
    for (var k = 0u; k < 4u; k++) {
        let i = base + k;
        var x = 0u;
        if (i < sp.n) {
            x = data[i];
        }
        v[k] = x;
        sum += x;
    }
    partial[li] = sum;
    workgroupBarrier();
    for (var off = 1u; off < 256u; off = off * 2u) {
        var add = 0u;
        if (li >= off) {
            add = partial[li - off];
        }
        workgroupBarrier();
        partial[li] += add;
        workgroupBarrier();
    }
    var run = partial[li] - sum;
    for (var k = 0u; k < 4u; k++) {
        let i = base + k;
        if (i < sp.n) {
            data[i] = run;
        }
        run += v[k];
    }
    if (li == 255u) {
        block_sums[wg.x] = partial[255];
    }
}

@compute @workgroup_size(256)
fn add_offsets(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let off = block_sums[wg.x];
    for (var k = 0u; k < 4u; k++) {
        let i = wg.x * 1024u + li * 4u + k;
        if (i < sp.n) {
            data[i] += off;
        }
    }
}
