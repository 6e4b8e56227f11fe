// 2D convolution (group 1, zero padding, any kernel size, stride, dilation and pads) as an
// implicit GEMM: out[o][m] = sum_k W[o][k] * A[k][m], with m an output pixel (row-major over
// OH x OW) and k = (ci, ky, kx) in ONNX weight order. A is never materialised: each workgroup
// gathers its A tile straight from the input map, so every kernel shape is one code path.
//
// Entry points
//   conv2d           out = [ReLU](conv(x) + bias)
//   conv2d_residual  out = [ReLU](conv(x) + bias + residual)   (residual added before the ReLU)
//
// Bindings (group 0)
//   0 uniform        Params (below)
//   1 storage, read  input     f32 [cin][in_h][in_w], first float at in_base
//   2 storage, read  weights   vec4<f32> [k_padded][out_padded / 4]: transposed to K-major and
//                              zero-padded on the host (k to a multiple of 16, o to 32) so a
//                              tile's weights load as whole vec4s without bounds checks
//   3 storage, read  bias      f32 [out_padded]
//   4 storage, rw    output    f32 [cout][out_h][out_w], first float at out_base
//   5 storage, read  residual  f32 [cout][out_h][out_w], first float at res_base (conv2d_residual only)
//
// Dispatch: (tiles_x, out_padded / 32, ceil(tiles / tiles_x)) workgroups of 128 invocations;
// workgroup (x, y, z) computes pixels [128 t, 128 t + 128) with t = x + z * tiles_x, times output
// channels [32 y, 32 y + 32). Each invocation accumulates 4 adjacent pixels x 8 channels.

struct Params {
    in_h: i32,
    in_w: i32,
    out_w: u32,
    // out_h * out_w: pixels per output channel (M of the GEMM).
    out_plane: u32,
    cin: u32,
    cout: u32,
    kh: u32,
    kw: u32,
    stride_h: i32,
    stride_w: i32,
    dil_h: i32,
    dil_w: i32,
    pad_top: i32,
    pad_left: i32,
    // Number of 16-deep K chunks (k_padded / 16).
    chunks: u32,
    // out_padded / 4: row length of the weight matrix in vec4s.
    out_vec4: u32,
    tiles: u32,
    tiles_x: u32,
    relu: u32,
    in_base: u32,
    out_base: u32,
    res_base: u32,
    _pad0: u32,
    _pad1: u32,
}

const TILE_M: u32 = 128u;
const TILE_N: u32 = 32u;
const TILE_K: u32 = 16u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> output: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;

// A tile [16 k][128 pixels] as vec4s of 4 adjacent pixels, so the inner loop reads one vec4 of A
// per k; B tile [16 k][32 channels]. 10 KiB in all.
var<workgroup> tile_a: array<vec4<f32>, 512>;
var<workgroup> tile_b: array<vec4<f32>, 128>;

// Runs the whole K loop for one output tile and returns the 8 channels x 4 pixels this invocation
// owns (acc[i][j]: channel 8 * (lid / 32) + i, pixel 4 * (lid % 32) + j of the tile).
fn accumulate(lid: u32, tile: u32, ntile: u32) -> array<vec4<f32>, 8> {
    // Gather role: invocation lid loads pixel lid of the tile for all 16 k of every chunk. It walks
    // k = 0, 1, 2, ... in order, so (ci, ky, kx) advance incrementally and no division is needed
    // inside the loop.
    let m = tile * TILE_M + lid;
    let pixel_ok = m < p.out_plane;
    let oy = i32(m / p.out_w);
    let ox = i32(m % p.out_w);
    let iy0 = oy * p.stride_h - p.pad_top;
    let ix0 = ox * p.stride_w - p.pad_left;
    let in_plane = u32(p.in_h * p.in_w);
    var ci = 0u;
    var ky = 0u;
    var kx = 0u;
    var iy = iy0;
    var ix = ix0;
    var plane = p.in_base;
    // Weight role: one vec4 of the B tile per invocation.
    let b_row = lid / 8u;
    let b_col = ntile * 8u + lid % 8u;
    // Compute role: warps share a channel group, so B reads are broadcasts and A reads are
    // consecutive vec4s.
    let pg = lid % 32u;
    let cg = lid / 32u;

    var acc: array<vec4<f32>, 8>;
    var ra: array<f32, 16>;
    var rb = vec4<f32>(0.0);
    // Iteration c gathers chunk c into registers while computing on chunk c - 1 from workgroup
    // memory, so global loads overlap the arithmetic; one trip more than chunks drains the last.
    for (var c = 0u; c <= p.chunks; c++) {
        if c < p.chunks {
            for (var j = 0u; j < TILE_K; j++) {
                let ok = pixel_ok && ci < p.cin && iy >= 0 && iy < p.in_h && ix >= 0 && ix < p.in_w;
                var v = 0.0;
                if ok {
                    v = input[plane + u32(iy * p.in_w + ix)];
                }
                ra[j] = v;
                kx += 1u;
                ix += p.dil_w;
                if kx == p.kw {
                    kx = 0u;
                    ix = ix0;
                    ky += 1u;
                    iy += p.dil_h;
                    if ky == p.kh {
                        ky = 0u;
                        iy = iy0;
                        ci += 1u;
                        plane += in_plane;
                    }
                }
            }
            rb = weights[(c * TILE_K + b_row) * p.out_vec4 + b_col];
        }
        if c > 0u {
            for (var kk = 0u; kk < TILE_K; kk++) {
                let a = tile_a[kk * 32u + pg];
                let b0 = tile_b[kk * 8u + cg * 2u];
                let b1 = tile_b[kk * 8u + cg * 2u + 1u];
                acc[0] = fma(vec4<f32>(b0.x), a, acc[0]);
                acc[1] = fma(vec4<f32>(b0.y), a, acc[1]);
                acc[2] = fma(vec4<f32>(b0.z), a, acc[2]);
                acc[3] = fma(vec4<f32>(b0.w), a, acc[3]);
                acc[4] = fma(vec4<f32>(b1.x), a, acc[4]);
                acc[5] = fma(vec4<f32>(b1.y), a, acc[5]);
                acc[6] = fma(vec4<f32>(b1.z), a, acc[6]);
                acc[7] = fma(vec4<f32>(b1.w), a, acc[7]);
            }
        }
        workgroupBarrier();
        if c < p.chunks {
            for (var j = 0u; j < TILE_K; j++) {
                tile_a[j * 32u + lid / 4u][lid % 4u] = ra[j];
            }
            tile_b[lid] = rb;
        }
        workgroupBarrier();
    }
    return acc;
}

@compute @workgroup_size(128)
fn conv2d(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x + wid.z * p.tiles_x;
    // Whole workgroups past the end (from folding tiles into z) leave together: uniform.
    if tile >= p.tiles {
        return;
    }
    let acc = accumulate(lid, tile, wid.y);
    let m0 = tile * TILE_M + (lid % 32u) * 4u;
    let c0 = wid.y * TILE_N + (lid / 32u) * 8u;
    for (var i = 0u; i < 8u; i++) {
        let o = c0 + i;
        if o >= p.cout {
            break;
        }
        let b = bias[o];
        for (var j = 0u; j < 4u; j++) {
            let m = m0 + j;
            if m < p.out_plane {
                var v = acc[i][j] + b;
                if p.relu != 0u {
                    v = max(v, 0.0);
                }
                output[p.out_base + o * p.out_plane + m] = v;
            }
        }
    }
}

@compute @workgroup_size(128)
fn conv2d_residual(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let tile = wid.x + wid.z * p.tiles_x;
    if tile >= p.tiles {
        return;
    }
    let acc = accumulate(lid, tile, wid.y);
    let m0 = tile * TILE_M + (lid % 32u) * 4u;
    let c0 = wid.y * TILE_N + (lid / 32u) * 8u;
    for (var i = 0u; i < 8u; i++) {
        let o = c0 + i;
        if o >= p.cout {
            break;
        }
        let b = bias[o];
        for (var j = 0u; j < 4u; j++) {
            let m = m0 + j;
            if m < p.out_plane {
                var v = acc[i][j] + b + residual[p.res_base + o * p.out_plane + m];
                if p.relu != 0u {
                    v = max(v, 0.0);
                }
                output[p.out_base + o * p.out_plane + m] = v;
            }
        }
    }
}
