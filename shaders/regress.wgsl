// Disparity regression (SPEC section 2, "Output"), fused: trilinear upsampling of the cost
// [D][h][w] to [B][H][W] (PyTorch align_corners=False / ONNX half_pixel, source positions clamped
// below at 0), softmax over the B bins, disparity = bin_deg · Σ_k p_k·k. Driven by ops/regress.rs.
//
// Entry point: `regress`, workgroup 8x8, one workgroup per tile of 8 output rows x 32 columns;
// each invocation owns 4 pixels of one row (columns lid.x + 8j, j = 0..3, so stores coalesce).
// Bindings:
//   0  storage, read        `cost`: [D][h][w] f32 from float `p.base_cost` of the bound range.
//   1  storage, read_write  `disparity`: [H][W] f32 from float `p.base_out`.
//   2  uniform              `p`: Params below.
//
// The [B][H][W] volume never exists: trilinear = bilinear in (y, x) per level, then linear in d;
// the depth weights depend on the bin only, so every pixel walks the levels in the same order,
// evaluating each level's bilinear value once, and accumulates the softmax online (running max, so
// exp never overflows and the peak bin's term is exactly 1). When the tile's source patch of all D
// levels fits `PATCH` floats (host-checked, `p.staged` = 1) it is staged in workgroup memory once;
// otherwise (strong downsampling) the corners are read from `cost` directly.

struct Params {
    levels: u32,     // D
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    bins: u32,       // B
    staged: u32,
    // Pitches of the staged patch: the largest source patch of any tile (host-computed).
    patch_rows: u32,
    patch_cols: u32,
    base_cost: u32,
    base_out: u32,
    bin_deg: f32,
}

const TILE_W: u32 = 32u;
const TILE_H: u32 = 8u;
const PATCH: u32 = 3072u; // 12 KiB

@group(0) @binding(0) var<storage, read> cost: array<f32>;
@group(0) @binding(1) var<storage, read_write> disparity: array<f32>;
@group(0) @binding(2) var<uniform> p: Params;

var<workgroup> patch_buf: array<f32, PATCH>;

// Interpolation source of output index `dst` along an axis of `n_in` -> `n_out`.
struct Src {
    i0: u32,
    i1: u32,
    t: f32,
}

// src = (dst + 0.5)·n_in/n_out − 0.5 = ((2·dst + 1)·n_in − n_out) / (2·n_out), done in integers so
// the host computes the same patch extents bit for bit (the host checks it cannot overflow).
fn source(dst: u32, n_in: u32, n_out: u32) -> Src {
    let num = (2u * dst + 1u) * n_in;
    let den = 2u * n_out;
    var s: Src;
    if (num <= n_out) {
        s.i0 = 0u;
        s.t = 0.0;
    } else {
        let q = num - n_out;
        s.i0 = q / den;
        s.t = f32(q % den) / f32(den);
    }
    s.i0 = min(s.i0, n_in - 1u);
    s.i1 = min(s.i0 + 1u, n_in - 1u);
    return s;
}

// Where one invocation's 4 pixels sample each level.
struct Geo {
    y0: u32,
    y1: u32,
    ty: f32,
    x0: vec4<u32>,
    x1: vec4<u32>,
    tx: vec4<f32>,
    // Patch origin (source row and column of patch_buf[d, 0, 0]).
    r0: u32,
    c0: u32,
}

fn corner(d: u32, y: u32, x: u32, g: Geo) -> f32 {
    if (p.staged != 0u) {
        return patch_buf[(d * p.patch_rows + y - g.r0) * p.patch_cols + x - g.c0];
    }
    return cost[p.base_cost + (d * p.in_h + y) * p.in_w + x];
}

fn row(d: u32, y: u32, g: Geo) -> vec4<f32> {
    let a = vec4<f32>(corner(d, y, g.x0.x, g), corner(d, y, g.x0.y, g), corner(d, y, g.x0.z, g), corner(d, y, g.x0.w, g));
    let b = vec4<f32>(corner(d, y, g.x1.x, g), corner(d, y, g.x1.y, g), corner(d, y, g.x1.z, g), corner(d, y, g.x1.w, g));
    return mix(a, b, g.tx);
}

// Level d bilinearly interpolated at the 4 pixels.
fn level(d: u32, g: Geo) -> vec4<f32> {
    return mix(row(d, g.y0, g), row(d, g.y1, g), vec4<f32>(g.ty));
}

@compute @workgroup_size(8, 8, 1)
fn regress(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>, @builtin(local_invocation_index) lidx: u32) {
    let x_base = wid.x * TILE_W;
    let y_base = wid.y * TILE_H;
    var g: Geo;
    g.r0 = source(y_base, p.in_h, p.out_h).i0;
    g.c0 = source(x_base, p.in_w, p.out_w).i0;

    if (p.staged != 0u) {
        let r1 = source(min(y_base + TILE_H - 1u, p.out_h - 1u), p.in_h, p.out_h).i1;
        let c1 = source(min(x_base + TILE_W - 1u, p.out_w - 1u), p.in_w, p.out_w).i1;
        let cols = c1 - g.c0 + 1u;
        let per_level = (r1 - g.r0 + 1u) * cols;
        let total = p.levels * per_level;
        for (var i = lidx; i < total; i += TILE_W * TILE_H / 4u) {
            let d = i / per_level;
            let rc = i % per_level;
            let r = rc / cols;
            let c = rc % cols;
            patch_buf[(d * p.patch_rows + r) * p.patch_cols + c] = cost[p.base_cost + (d * p.in_h + g.r0 + r) * p.in_w + g.c0 + c];
        }
        workgroupBarrier();
    }

    // Pixels past the edge compute on the last row/column and are not stored.
    let y = y_base + lid.y;
    let sy = source(min(y, p.out_h - 1u), p.in_h, p.out_h);
    g.y0 = sy.i0;
    g.y1 = sy.i1;
    g.ty = sy.t;
    var xs: vec4<u32>;
    for (var j = 0u; j < 4u; j++) {
        xs[j] = x_base + lid.x + 8u * j;
        let sx = source(min(xs[j], p.out_w - 1u), p.in_w, p.out_w);
        g.x0[j] = sx.i0;
        g.x1[j] = sx.i1;
        g.tx[j] = sx.t;
    }

    // Online softmax over the bins. The level pair (d_lo, d_hi) only moves forward with k and is
    // the same for every pixel, so these branches are uniform.
    let s0 = source(0u, p.levels, p.bins);
    var d_lo = s0.i0;
    var d_hi = s0.i1;
    var lo = level(d_lo, g);
    var hi = lo;
    if (d_hi != d_lo) {
        hi = level(d_hi, g);
    }
    var m = mix(lo, hi, vec4<f32>(s0.t));
    var sum_e = vec4<f32>(1.0);
    var sum_ek = vec4<f32>(0.0);
    for (var k = 1u; k < p.bins; k++) {
        let sd = source(k, p.levels, p.bins);
        if (sd.i0 != d_lo) {
            if (sd.i0 == d_hi) {
                lo = hi;
            } else {
                lo = level(sd.i0, g);
            }
            d_lo = sd.i0;
            d_hi = sd.i1;
            if (d_hi == d_lo) {
                hi = lo;
            } else {
                hi = level(d_hi, g);
            }
        }
        let v = mix(lo, hi, vec4<f32>(sd.t));
        let kf = vec4<f32>(f32(k));
        // A new maximum rescales the sums by exp(m − v); otherwise the term is exp(v − m). Either
        // way the exponent is ≤ 0.
        let up = v > m;
        let e = exp(select(v - m, m - v, up));
        sum_e = select(sum_e + e, fma(sum_e, e, vec4<f32>(1.0)), up);
        sum_ek = select(fma(kf, e, sum_ek), fma(sum_ek, e, kf), up);
        m = max(m, v);
    }
    let disp = sum_ek / sum_e * p.bin_deg;

    if (y < p.out_h) {
        for (var j = 0u; j < 4u; j++) {
            if (xs[j] < p.out_w) {
                disparity[p.base_out + y * p.out_w + xs[j]] = disp[j];
            }
        }
    }
}
