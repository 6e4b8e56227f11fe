// 3D transposed convolution, kernel 3x3x3, stride 2, padding 1, output_padding 0 or 1 per dim
// (PSMNet hourglass up-sampling), with the epilogue out = [ReLU](deconv(x) + bias [+ residual]).
//
// Entry points
//   deconv3d           no residual
//   deconv3d_residual  adds a residual tensor of the output's shape before the ReLU
//
// Bindings (@group(0))
//   0  uniform               Params (below)
//   1  storage, read         input levels iz0 .. iz0 + n: [n][in_c][in_h][in_w] f32, from float in_base
//   2  storage, read         weights, vec4 of 4 output channels, layout
//                            [kd 3][oc block][ic padded to 8][kh*3+kw 9][32 oc of the block]
//                            (ONNX [I, O, 3, 3, 3] reordered and zero-padded on the host)
//   3  storage, read         bias, one per output channel, zero-padded to whole oc blocks
//   4  storage, read_write   output levels z0 .. z0 + m: [m][out_c][out_h][out_w], from float out_base
//   5  storage, read         (deconv3d_residual only) residual, same shape and range as the output,
//                            from float res_base
//
// Dispatch: x = ceil(in_w / 16) tiles, y = ceil(in_h / 8) tiles * oc_blocks, z = output levels of
// the chunk. The host splits a large volume into chunks of output levels and binds each chunk's
// levels only (D is outermost, so every range of levels is contiguous).
//
// Gather formulation: out[z] takes in[iz]·w[k] where z = 2·iz − 1 + k (per dim), so an even output
// coordinate 2a sees only k = 1 (iz = a) and an odd one 2a+1 sees k = 0 (iz = a+1) and k = 2 (iz = a).
// The 2x2 outputs (2b..2b+1, 2a..2a+1) of one "super-pixel" (b, a) thus read inputs {b, b+1} x
// {a, a+1} and use all 9 (kh, kw) taps once between them; no atomics, no wasted zero taps.
// Output level z uses input level z/2 (kd = 1) when even, (z−1)/2 (kd = 2) and (z+1)/2 (kd = 0)
// when odd; the latter is skipped past the last input level (output_padding).
//
// Tiling: a workgroup of 256 invocations computes 8 x 16 super-pixels (16 x 32 output pixels) of one
// output level for a block of 32 output channels. Invocation = oc group og (8 channels) x (ty, tx):
// super-pixels (ty, 2tx) and (ty, 2tx+1), i.e. 2 x 4 pixels x 8 channels = 64 accumulators, so each
// weight vec4 read from workgroup memory feeds 9 FMAs and each input 1-4. Inputs (9 x 17 per channel)
// and weights (9 taps x 32 channels per input channel) are staged 8 input channels at a time:
// (8·153 + 8·9·32) floats = 14112 bytes of workgroup memory.

struct Params {
    in_c: u32,
    in_h: u32,
    in_w: u32,
    // Input levels of the whole tensor: the (z+1)/2 tap of the last odd output level may not exist.
    in_d: u32,
    out_c: u32,
    out_h: u32,
    out_w: u32,
    // Global index of the chunk's first output level (its parity picks the taps).
    z0: u32,
    // Global index of the first bound input level.
    iz0: u32,
    in_base: u32,
    out_base: u32,
    res_base: u32,
    // Input channels padded to 8, in chunks of 8.
    ic_chunks: u32,
    oc_blocks: u32,
    relu: u32,
    _pad: u32,
}

const IC_CHUNK: u32 = 8u;
const TILE_H: u32 = 9u;           // 8 super-pixel rows + 1 (odd rows read iy = b + 1)
const TILE_W: u32 = 17u;          // 16 super-pixel columns + 1
const TILE_IN: u32 = 153u;        // TILE_H * TILE_W
const W_CHUNK: u32 = 576u;        // vec4s of weights per chunk: 8 ic x 9 taps x 8 vec4

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> output: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;

var<workgroup> s_in: array<f32, 1224>;        // IC_CHUNK * TILE_IN
var<workgroup> s_w: array<vec4<f32>, 576>;    // W_CHUNK

// acc[h*8 + j*4 + py*2 + px]: channels og*8 + h*4 .. +4 of super-pixel (ty, 2tx + j), output
// pixel (2b + py, 2a + px). Indexed only from constant-bound loops, which the compiler unrolls, so
// it stays in registers.
var<private> acc: array<vec4<f32>, 16>;

fn accumulate(l: u32, wid: vec3<u32>) {
    let og = l / 64u;
    let tx = l % 8u;
    let ty = (l / 8u) % 8u;
    let ob = wid.y % P.oc_blocks;
    let a0 = wid.x * 16u;
    let b0 = (wid.y / P.oc_blocks) * 8u;
    let z = P.z0 + wid.z;
    let odd = (z & 1u) == 1u;
    let ntaps = select(1u, select(1u, 2u, (z + 1u) / 2u < P.in_d), odd);
    let plane = P.in_h * P.in_w;

    for (var k = 0u; k < 16u; k++) {
        acc[k] = vec4<f32>(0.0);
    }
    for (var t = 0u; t < ntaps; t++) {
        var iz = z / 2u;
        var kd = 1u;
        if (odd) {
            if (t == 0u) {
                iz = (z - 1u) / 2u;
                kd = 2u;
            } else {
                iz = (z + 1u) / 2u;
                kd = 0u;
            }
        }
        let level = P.in_base + (iz - P.iz0) * P.in_c * plane;
        for (var c = 0u; c < P.ic_chunks; c++) {
            workgroupBarrier();
            for (var e = l; e < IC_CHUNK * TILE_IN; e += 256u) {
                let ic = c * IC_CHUNK + e / TILE_IN;
                let r = e % TILE_IN;
                let iy = b0 + r / TILE_W;
                let ix = a0 + r % TILE_W;
                var v = 0.0;
                if (ic < P.in_c && iy < P.in_h && ix < P.in_w) {
                    v = input[level + ic * plane + iy * P.in_w + ix];
                }
                s_in[e] = v;
            }
            let wbase = ((kd * P.oc_blocks + ob) * P.ic_chunks + c) * W_CHUNK;
            for (var e = l; e < W_CHUNK; e += 256u) {
                s_w[e] = weights[wbase + e];
            }
            workgroupBarrier();
            for (var i = 0u; i < IC_CHUNK; i++) {
                let sb = i * TILE_IN + ty * TILE_W + 2u * tx;
                let v00 = s_in[sb];
                let v01 = s_in[sb + 1u];
                let v02 = s_in[sb + 2u];
                let v10 = s_in[sb + TILE_W];
                let v11 = s_in[sb + TILE_W + 1u];
                let v12 = s_in[sb + TILE_W + 2u];
                // s_w[(i*9 + kh*3 + kw)*8 + og*2 + h]
                let wb = i * 72u + og * 2u;
                {
                    let w0 = s_w[wb + 0u];
                    let w1 = s_w[wb + 0u + 8u];
                    let w2 = s_w[wb + 0u + 16u];
                    let w3 = s_w[wb + 0u + 24u];
                    let w4 = s_w[wb + 0u + 32u];
                    let w5 = s_w[wb + 0u + 40u];
                    let w6 = s_w[wb + 0u + 48u];
                    let w7 = s_w[wb + 0u + 56u];
                    let w8 = s_w[wb + 0u + 64u];

                    // super-pixel j = 0: inputs (b, a) = v00, (b, a+1) = v01, (b+1, a) = v10, (b+1, a+1) = v11
                    acc[0u] += v00 * w4;
                    acc[1u] += v01 * w3 + v00 * w5;
                    acc[2u] += v10 * w1 + v00 * w7;
                    acc[3u] += v11 * w0 + v10 * w2 + v01 * w6 + v00 * w8;
                    // super-pixel j = 1: one input column to the right
                    acc[4u] += v01 * w4;
                    acc[5u] += v02 * w3 + v01 * w5;
                    acc[6u] += v11 * w1 + v01 * w7;
                    acc[7u] += v12 * w0 + v11 * w2 + v02 * w6 + v01 * w8;
                }
                {
                    let w0 = s_w[wb + 1u];
                    let w1 = s_w[wb + 1u + 8u];
                    let w2 = s_w[wb + 1u + 16u];
                    let w3 = s_w[wb + 1u + 24u];
                    let w4 = s_w[wb + 1u + 32u];
                    let w5 = s_w[wb + 1u + 40u];
                    let w6 = s_w[wb + 1u + 48u];
                    let w7 = s_w[wb + 1u + 56u];
                    let w8 = s_w[wb + 1u + 64u];

                    // super-pixel j = 0: inputs (b, a) = v00, (b, a+1) = v01, (b+1, a) = v10, (b+1, a+1) = v11
                    acc[8u] += v00 * w4;
                    acc[9u] += v01 * w3 + v00 * w5;
                    acc[10u] += v10 * w1 + v00 * w7;
                    acc[11u] += v11 * w0 + v10 * w2 + v01 * w6 + v00 * w8;
                    // super-pixel j = 1: one input column to the right
                    acc[12u] += v01 * w4;
                    acc[13u] += v02 * w3 + v01 * w5;
                    acc[14u] += v11 * w1 + v01 * w7;
                    acc[15u] += v12 * w0 + v11 * w2 + v02 * w6 + v01 * w8;
                }
            }
        }
    }
}

// The chunk-relative output index of channel `o` at the pixel of accumulator k, or 0xffffffff when
// the pixel or channel lies outside the output (partial tiles, output_padding 0, padded channels).
fn out_index(l: u32, wid: vec3<u32>, k: u32, q: u32) -> u32 {
    let og = l / 64u;
    let tx = l % 8u;
    let ty = (l / 8u) % 8u;
    let h = k / 8u;
    let j = (k / 4u) % 2u;
    let py = (k / 2u) % 2u;
    let px = k % 2u;
    let y = 2u * ((wid.y / P.oc_blocks) * 8u + ty) + py;
    let x = 2u * (wid.x * 16u + 2u * tx + j) + px;
    let o = (wid.y % P.oc_blocks) * 32u + og * 8u + h * 4u + q;
    if (y >= P.out_h || x >= P.out_w || o >= P.out_c) {
        return 0xffffffffu;
    }
    return ((wid.z * P.out_c + o) * P.out_h + y) * P.out_w + x;
}

fn out_channel(l: u32, wid: vec3<u32>, k: u32, q: u32) -> u32 {
    return (wid.y % P.oc_blocks) * 32u + (l / 64u) * 8u + (k / 8u) * 4u + q;
}

fn finish(v: f32) -> f32 {
    return select(v, max(v, 0.0), P.relu != 0u);
}

@compute @workgroup_size(256)
fn deconv3d(@builtin(local_invocation_index) l: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    accumulate(l, wid);
    for (var k = 0u; k < 16u; k++) {
        let v = acc[k];
        for (var q = 0u; q < 4u; q++) {
            let idx = out_index(l, wid, k, q);
            if (idx != 0xffffffffu) {
                output[P.out_base + idx] = finish(v[q] + bias[out_channel(l, wid, k, q)]);
            }
        }
    }
}

@compute @workgroup_size(256)
fn deconv3d_residual(@builtin(local_invocation_index) l: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    accumulate(l, wid);
    for (var k = 0u; k < 16u; k++) {
        let v = acc[k];
        for (var q = 0u; q < 4u; q++) {
            let idx = out_index(l, wid, k, q);
            if (idx != 0xffffffffu) {
                output[P.out_base + idx] = finish(v[q] + bias[out_channel(l, wid, k, q)] + residual[P.res_base + idx]);
            }
        }
    }
}
