// LCV shift step (SPEC section 2, "Learnable cost volume"): one application of the 7x1 depthwise
// filter S with replicate padding in rows, level i = S(level i-1). Driven by ops/lcv.rs, one
// dispatch per level (each level depends on the previous one).
//
// Entry point: `shift`.
// Bindings:
//   0  storage, read_write  `levels`: levels i-1 and i of the shifted volume, [2][C][H][W] f32,
//      starting at float `p.base` of the bound range. Both levels are one binding because wgpu
//      forbids binding one buffer read-only and read_write in the same dispatch; they are
//      contiguous in the [D][C][H][W] layout.
//   1  storage, read        `weight`: the 7 taps w[0..7]; S(f)[y] = Σ_k w[k]·f[clamp(y+k-3, 0, H-1)].
//   2  uniform              `p`: Params below.
// Dispatch: tiles of 64 columns x ROWS rows of one channel, tiles_x·tiles_y·C tiles folded into the
// x and y workgroup counts (tile = wid.x + wid.y·num_workgroups.x).
//
// A column filter needs no workgroup memory: each invocation owns one column of ROWS outputs and
// keeps its ROWS+6 input rows in registers (a sliding window), so every input is read once per
// tile and neighbouring invocations read neighbouring floats (coalesced).

struct Params {
    channels: u32,
    height: u32,
    width: u32,
    // Index of level i-1's first float in the bound range; level i follows at base + C·H·W.
    base: u32,
    tiles_x: u32,
    tiles_y: u32,
    tiles: u32,
    _pad: u32,
}

const ROWS: u32 = 8u;
const WIN: u32 = 14u; // ROWS + 6

@group(0) @binding(0) var<storage, read_write> levels: array<f32>;
@group(0) @binding(1) var<storage, read> weight: array<f32>;
@group(0) @binding(2) var<uniform> p: Params;

@compute @workgroup_size(64, 1, 1)
fn shift(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= p.tiles) {
        return;
    }
    let tx = tile % p.tiles_x;
    let rest = tile / p.tiles_x;
    let ty = rest % p.tiles_y;
    let c = rest / p.tiles_y;
    let x = tx * 64u + lid.x;
    if (x >= p.width) {
        return;
    }
    var w: array<f32, 7>;
    for (var k = 0u; k < 7u; k++) {
        w[k] = weight[k];
    }
    let plane = p.height * p.width;
    let src = p.base + c * plane + x;
    let dst = src + p.channels * plane;
    let y0 = ty * ROWS;
    let last = p.height - 1u;
    // Window row j holds input row clamp(y0 + j - 3): the replicate padding is the clamp.
    var win: array<f32, WIN>;
    for (var j = 0u; j < WIN; j++) {
        let y = u32(clamp(i32(y0 + j) - 3, 0, i32(last)));
        win[j] = levels[src + y * p.width];
    }
    for (var r = 0u; r < ROWS; r++) {
        let y = y0 + r;
        if (y > last) {
            break;
        }
        var acc = 0.0;
        for (var k = 0u; k < 7u; k++) {
            acc = fma(w[k], win[r + k], acc);
        }
        levels[dst + y * p.width] = acc;
    }
}
