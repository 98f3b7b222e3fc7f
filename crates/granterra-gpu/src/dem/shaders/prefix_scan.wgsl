// Stage prefix_scan (CPU twin: granterra_core::granular::grid::prefix_scan): exclusive prefix
// sum of the cell counts, in place, over cells + 1 entries (the last one becomes the total).
//
// A three-phase parallel scan: `scan_blocks` scans blocks of 1024 entries per workgroup (four
// per invocation, then a Hillis-Steele scan of the 256 invocation sums in workgroup memory) and
// writes each block's total into the next level; the levels are scanned the same way up to a
// single block; `scan_add` then adds each level's scanned block sums back into the level below.

const BLOCK: u32 = 1024u;

@group(0) @binding(0) var<uniform> level: ScanLevel;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

var<workgroup> partial: array<u32, 256>;

@compute @workgroup_size(256)
fn scan_blocks(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let block = linear_group(wid, nwg);
    if block * BLOCK >= level.n {
        return;
    }
    let base = block * BLOCK + lid * 4u;
    var v: array<u32, 4>;
    for (var j = 0u; j < 4u; j++) {
        let idx = base + j;
        v[j] = select(0u, data[min(idx, level.n - 1u)], idx < level.n);
    }
    let total = v[0] + v[1] + v[2] + v[3];
    partial[lid] = total;
    workgroupBarrier();
    for (var off = 1u; off < WG; off = off * 2u) {
        var x = 0u;
        if lid >= off {
            x = partial[lid - off];
        }
        workgroupBarrier();
        partial[lid] = partial[lid] + x;
        workgroupBarrier();
    }
    var acc = partial[lid] - total;
    for (var j = 0u; j < 4u; j++) {
        let idx = base + j;
        if idx < level.n {
            data[idx] = acc;
        }
        acc = acc + v[j];
    }
    if lid == WG - 1u {
        sums[block] = partial[WG - 1u];
    }
}

@compute @workgroup_size(256)
fn scan_add(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let block = linear_group(wid, nwg);
    if block * BLOCK >= level.n {
        return;
    }
    let add = sums[block];
    let base = block * BLOCK + lid * 4u;
    for (var j = 0u; j < 4u; j++) {
        let idx = base + j;
        if idx < level.n {
            data[idx] = data[idx] + add;
        }
    }
}
