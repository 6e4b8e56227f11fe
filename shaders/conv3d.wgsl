// 3x3x3 convolution, zero padding 1 on every side, stride 1 or 2, group 1, with the epilogue
// out = [ReLU](conv(x) + bias [+ residual]). Driven by ops/conv3d.rs.
//
// Layouts (f32, batch 1): volumes are [D][C][H][W]. A dispatch covers a chunk of output levels;
// every volume binding holds only the levels that chunk needs, so indices are
// `base + (level - first bound level) * C*H*W + ...` with the bases and first levels in `P`.
//
// Entry points (workgroup = 64 invocations; grid x = W' tiles, y = H' tiles,
// z = (output levels in the chunk) x (output-channel blocks)):
//   conv_s1, conv_s1_res    stride 1; tile 8 rows x 16 cols x 16 output channels, each invocation
//                           4 adjacent pixels x 8 channels; input channels staged 4 at a time.
//   conv_s2, conv_s2_res    stride 2; tile 4 rows x 16 cols x 32 output channels, each invocation
//                           4 pixels x 8 channels; input channels staged 2 at a time.
//   conv_co1, conv_co1_res  stride 1 for very few output channels (the 1-channel heads): tile
//                           16 rows x 16 cols of ONE output channel (block = channel), each
//                           invocation 4 pixels; input channels staged 2 at a time.
//   conv_split              stride 1, the first aggregation conv on the learnable cost volume
//                           without materialising it: input channels 0..Ct are a 2D map `top`
//                           (the same at every level), Ct.. come from the volume `src`. Since top
//                           does not vary along D, its three depth taps are pre-summed on the host
//                           (one weight set per case of which depth taps fall inside the volume),
//                           making that half a 2D 3x3 conv. K1 tiling.
//
// Bindings:
//   0 uniform P (Params below)
//   1 src  storage read   input volume levels [in_lvl0, ...) from float src[in_base]
//   2 wts  storage read   weights, vec4 = 4 consecutive output channels (layouts in conv3d.rs):
//                           s1:    [co/16][ci pad 4][27 taps][16]
//                           s2:    [co/32][ci pad 2][27][32]
//                           co1:   [co][ci pad 2][28 (27 taps + 0)]
//                           split: [4 depth cases][co/16][Ct pad 12][9][16], then at vec4 w_shift
//                                  [co/16][Cb pad 4][27][16]
//                         taps in (kd, kh, kw) row-major order.
//   3 bias storage read   one per output channel, zero-padded to the channel blocks
//   4 dst  storage rw     output levels [out_lvl0, ...) from float dst[out_base]
//   5 aux  storage read   *_res: the residual, laid out as dst from aux[aux_base];
//                         conv_split: the top map [Ct][H][W] from aux[aux_base]

struct Params {
    in_d: u32, in_c: u32, in_h: u32, in_w: u32,
    out_d: u32, out_c: u32, out_h: u32, out_w: u32,
    in_base: u32, in_lvl0: u32, out_base: u32, out_lvl0: u32,
    aux_base: u32, w_cin: u32, cob: u32, relu: u32,
    top_c: u32, top_cpad: u32, w_shift: u32, pad0: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> wts: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;
@group(0) @binding(5) var<storage, read> aux: array<f32>;

// One pair of arrays serves every entry point (each sizes its staging to fit): 8640 + 6912 bytes,
// under the 16 KiB portable budget.
//   s1 / split volume half: [4 ci][3 kd][10 rows][18 cols] = 2160; weights [4][27][4 vec4] = 432
//   split top half:         [12 ci][10][18] = 2160;             weights [12][9][4] = 432
//   s2:  [2 ci][3][9][33] = 1782;                               weights [2][27][8] = 432
//   co1: [2 ci][3][18][18] = 1944;                              weights [2][7] = 14
var<workgroup> sx: array<f32, 2160>;
var<workgroup> sw: array<vec4<f32>, 432>;

// acc[2p + h]: pixel p of the invocation's 4, output channels 4h..4h+3 of its 8.
var<private> acc: array<vec4<f32>, 8>;

fn clear_acc() {
    for (var i = 0u; i < 8u; i++) {
        acc[i] = vec4<f32>(0.0);
    }
}

// Stages input channels c0..c0+nci of `src` for depth taps z0..z0+nkz, rows y0..y0+ph and columns
// x0..x0+pw into sx (row-major in that order), zero outside the volume: that is the padding.
// Called with literal sizes so that the divisions fold after inlining.
fn load_patch(c0: u32, nci: u32, nkz: u32, ph: u32, pw: u32, z0: i32, y0: i32, x0: i32, lid: u32) {
    let plane = P.in_h * P.in_w;
    let per_ci = nkz * ph * pw;
    let n = nci * per_ci;
    for (var i = lid; i < n; i += 64u) {
        let ci = i / per_ci;
        let r0 = i - ci * per_ci;
        let kz = r0 / (ph * pw);
        let r1 = r0 - kz * (ph * pw);
        let row = r1 / pw;
        let col = r1 - row * pw;
        let c = c0 + ci;
        let z = z0 + i32(kz);
        let y = y0 + i32(row);
        let x = x0 + i32(col);
        var v = 0.0;
        if (c < P.in_c && z >= 0 && z < i32(P.in_d) && y >= 0 && y < i32(P.in_h) && x >= 0 && x < i32(P.in_w)) {
            v = src[P.in_base + ((u32(z) - P.in_lvl0) * P.in_c + c) * plane + u32(y) * P.in_w + u32(x)];
        }
        sx[i] = v;
    }
}

fn load_weights(start: u32, n: u32, lid: u32) {
    for (var i = lid; i < n; i += 64u) {
        sw[i] = wts[start + i];
    }
}

// One kernel row (3 taps along W) for 4 stride-1 pixels: inputs x0..x5, weights (a: kw 0,
// b: kw 1, c: kw 2), each pair = the invocation's 8 output channels.
fn row_s1(x0: f32, x1: f32, x2: f32, x3: f32, x4: f32, x5: f32,
          a0: vec4<f32>, a1: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, c0: vec4<f32>, c1: vec4<f32>) {
    acc[0] += a0 * x0 + b0 * x1 + c0 * x2;
    acc[1] += a1 * x0 + b1 * x1 + c1 * x2;
    acc[2] += a0 * x1 + b0 * x2 + c0 * x3;
    acc[3] += a1 * x1 + b1 * x2 + c1 * x3;
    acc[4] += a0 * x2 + b0 * x3 + c0 * x4;
    acc[5] += a1 * x2 + b1 * x3 + c1 * x4;
    acc[6] += a0 * x3 + b0 * x4 + c0 * x5;
    acc[7] += a1 * x3 + b1 * x4 + c1 * x5;
}

// The same for stride 2: pixel p reads inputs 2p..2p+2.
fn row_s2(x0: f32, x1: f32, x2: f32, x3: f32, x4: f32, x5: f32, x6: f32, x7: f32, x8: f32,
          a0: vec4<f32>, a1: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, c0: vec4<f32>, c1: vec4<f32>) {
    acc[0] += a0 * x0 + b0 * x1 + c0 * x2;
    acc[1] += a1 * x0 + b1 * x1 + c1 * x2;
    acc[2] += a0 * x2 + b0 * x3 + c0 * x4;
    acc[3] += a1 * x2 + b1 * x3 + c1 * x4;
    acc[4] += a0 * x4 + b0 * x5 + c0 * x6;
    acc[5] += a1 * x4 + b1 * x5 + c1 * x6;
    acc[6] += a0 * x6 + b0 * x7 + c0 * x8;
    acc[7] += a1 * x6 + b1 * x7 + c1 * x8;
}

// ---- stride 1, 16 output channels per workgroup -------------------------------------------------

struct Tile {
    d: u32,     // absolute output level
    dl: u32,    // output level within the chunk
    blk: u32,   // output-channel block
    oy: u32,    // first output row of this invocation
    ox: u32,    // first of its 4 output columns
    co: u32,    // first of its output channels
    ty0: u32,   // first output row of the workgroup
    tx0: u32,   // first output column of the workgroup
}

fn tile_of(wid: vec3<u32>, lid: u32, rows: u32, cols: u32, blk_co: u32, inv_rows: u32, inv_cols: u32) -> Tile {
    var t: Tile;
    t.dl = wid.z / P.cob;
    t.blk = wid.z - t.dl * P.cob;
    t.d = P.out_lvl0 + t.dl;
    t.ty0 = wid.y * rows;
    t.tx0 = wid.x * cols;
    let tx = lid % inv_cols;
    let ty = (lid / inv_cols) % inv_rows;
    let tc = lid / (inv_cols * inv_rows);
    t.oy = t.ty0 + ty;
    t.ox = t.tx0 + 4u * tx;
    t.co = t.blk * blk_co + 8u * tc;
    return t;
}

// Accumulates the volume input over all P.in_c channels, weights from vec4 `wbase` on
// ([ci][27][4] vec4 per channel).
fn mac_volume_s1(t: Tile, wbase: u32, lid: u32) {
    let tx = lid % 4u;
    let ty = (lid / 4u) % 8u;
    let tc = lid / 32u;
    for (var c0 = 0u; c0 < P.in_c; c0 += 4u) {
        load_patch(c0, 4u, 3u, 10u, 18u, i32(t.d) - 1, i32(t.ty0) - 1, i32(t.tx0) - 1, lid);
        load_weights(wbase + c0 * 108u, 432u, lid);
        workgroupBarrier();
        for (var ci = 0u; ci < 4u; ci++) {
            for (var kz = 0u; kz < 3u; kz++) {
                for (var ky = 0u; ky < 3u; ky++) {
                    let r = ((ci * 3u + kz) * 10u + ty + ky) * 18u + 4u * tx;
                    let w = (ci * 27u + kz * 9u + ky * 3u) * 4u + 2u * tc;
                    row_s1(sx[r], sx[r + 1u], sx[r + 2u], sx[r + 3u], sx[r + 4u], sx[r + 5u],
                           sw[w], sw[w + 1u], sw[w + 4u], sw[w + 5u], sw[w + 8u], sw[w + 9u]);
                }
            }
        }
        workgroupBarrier();
    }
}

fn out_index(dl: u32, co: u32, y: u32, x: u32) -> u32 {
    return ((dl * P.out_c + co) * P.out_h + y) * P.out_w + x;
}

fn epilogue(v: f32) -> f32 {
    if (P.relu != 0u) {
        return max(v, 0.0);
    }
    return v;
}

// Writes the invocation's 4 pixels x 8 channels.
fn store8(t: Tile) {
    if (t.oy >= P.out_h) {
        return;
    }
    for (var p = 0u; p < 4u; p++) {
        let x = t.ox + p;
        for (var j = 0u; j < 8u; j++) {
            let co = t.co + j;
            if (x < P.out_w && co < P.out_c) {
                let v = acc[2u * p + j / 4u][j % 4u] + bias[co];
                dst[P.out_base + out_index(t.dl, co, t.oy, x)] = epilogue(v);
            }
        }
    }
}

fn store8_res(t: Tile) {
    if (t.oy >= P.out_h) {
        return;
    }
    for (var p = 0u; p < 4u; p++) {
        let x = t.ox + p;
        for (var j = 0u; j < 8u; j++) {
            let co = t.co + j;
            if (x < P.out_w && co < P.out_c) {
                let i = out_index(t.dl, co, t.oy, x);
                let v = acc[2u * p + j / 4u][j % 4u] + bias[co] + aux[P.aux_base + i];
                dst[P.out_base + i] = epilogue(v);
            }
        }
    }
}

@compute @workgroup_size(64)
fn conv_s1(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = tile_of(wid, lid, 8u, 16u, 16u, 8u, 4u);
    clear_acc();
    mac_volume_s1(t, t.blk * P.w_cin * 108u, lid);
    store8(t);
}

@compute @workgroup_size(64)
fn conv_s1_res(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = tile_of(wid, lid, 8u, 16u, 16u, 8u, 4u);
    clear_acc();
    mac_volume_s1(t, t.blk * P.w_cin * 108u, lid);
    store8_res(t);
}

// ---- stride 2, 32 output channels per workgroup -------------------------------------------------

fn mac_s2(t: Tile, lid: u32) {
    let tx = lid % 4u;
    let ty = (lid / 4u) % 4u;
    let tc = lid / 16u;
    let wbase = t.blk * P.w_cin * 216u;
    for (var c0 = 0u; c0 < P.in_c; c0 += 2u) {
        load_patch(c0, 2u, 3u, 9u, 33u, 2 * i32(t.d) - 1, 2 * i32(t.ty0) - 1, 2 * i32(t.tx0) - 1, lid);
        load_weights(wbase + c0 * 216u, 432u, lid);
        workgroupBarrier();
        for (var ci = 0u; ci < 2u; ci++) {
            for (var kz = 0u; kz < 3u; kz++) {
                for (var ky = 0u; ky < 3u; ky++) {
                    let r = ((ci * 3u + kz) * 9u + 2u * ty + ky) * 33u + 8u * tx;
                    let w = (ci * 27u + kz * 9u + ky * 3u) * 8u + 2u * tc;
                    row_s2(sx[r], sx[r + 1u], sx[r + 2u], sx[r + 3u], sx[r + 4u], sx[r + 5u], sx[r + 6u], sx[r + 7u], sx[r + 8u],
                           sw[w], sw[w + 1u], sw[w + 8u], sw[w + 9u], sw[w + 16u], sw[w + 17u]);
                }
            }
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(64)
fn conv_s2(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = tile_of(wid, lid, 4u, 16u, 32u, 4u, 4u);
    clear_acc();
    mac_s2(t, lid);
    store8(t);
}

@compute @workgroup_size(64)
fn conv_s2_res(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = tile_of(wid, lid, 4u, 16u, 32u, 4u, 4u);
    clear_acc();
    mac_s2(t, lid);
    store8_res(t);
}

// ---- stride 1, one output channel per workgroup -------------------------------------------------

// acc[0] holds the invocation's 4 pixels of channel t.co.
fn mac_co1(t: Tile, lid: u32) {
    let tx = lid % 4u;
    let ty = lid / 4u;
    let wbase = t.co * P.w_cin * 7u;
    for (var c0 = 0u; c0 < P.in_c; c0 += 2u) {
        load_patch(c0, 2u, 3u, 18u, 18u, i32(t.d) - 1, i32(t.ty0) - 1, i32(t.tx0) - 1, lid);
        load_weights(wbase + c0 * 7u, 14u, lid);
        workgroupBarrier();
        for (var ci = 0u; ci < 2u; ci++) {
            for (var kz = 0u; kz < 3u; kz++) {
                for (var ky = 0u; ky < 3u; ky++) {
                    let r = ((ci * 3u + kz) * 18u + ty + ky) * 18u + 4u * tx;
                    let x = vec4<f32>(sx[r], sx[r + 1u], sx[r + 2u], sx[r + 3u]);
                    let x1 = vec4<f32>(x.yzw, sx[r + 4u]);
                    let x2 = vec4<f32>(x1.yzw, sx[r + 5u]);
                    let k = kz * 9u + ky * 3u;
                    let w0 = sw[ci * 7u + k / 4u][k % 4u];
                    let w1 = sw[ci * 7u + (k + 1u) / 4u][(k + 1u) % 4u];
                    let w2 = sw[ci * 7u + (k + 2u) / 4u][(k + 2u) % 4u];
                    acc[0] += x * w0 + x1 * w1 + x2 * w2;
                }
            }
        }
        workgroupBarrier();
    }
}

fn tile_co1(wid: vec3<u32>, lid: u32) -> Tile {
    var t: Tile;
    t.dl = wid.z / P.cob;
    t.blk = wid.z - t.dl * P.cob;
    t.d = P.out_lvl0 + t.dl;
    t.ty0 = wid.y * 16u;
    t.tx0 = wid.x * 16u;
    t.oy = t.ty0 + lid / 4u;
    t.ox = t.tx0 + 4u * (lid % 4u);
    t.co = t.blk;
    return t;
}

@compute @workgroup_size(64)
fn conv_co1(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = tile_co1(wid, lid);
    clear_acc();
    mac_co1(t, lid);
    if (t.oy < P.out_h) {
        for (var p = 0u; p < 4u; p++) {
            if (t.ox + p < P.out_w) {
                dst[P.out_base + out_index(t.dl, t.co, t.oy, t.ox + p)] = epilogue(acc[0][p] + bias[t.co]);
            }
        }
    }
}

@compute @workgroup_size(64)
fn conv_co1_res(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = tile_co1(wid, lid);
    clear_acc();
    mac_co1(t, lid);
    if (t.oy < P.out_h) {
        for (var p = 0u; p < 4u; p++) {
            if (t.ox + p < P.out_w) {
                let i = out_index(t.dl, t.co, t.oy, t.ox + p);
                dst[P.out_base + i] = epilogue(acc[0][p] + bias[t.co] + aux[P.aux_base + i]);
            }
        }
    }
}

// ---- the first conv on the learnable cost volume ------------------------------------------------

@compute @workgroup_size(64)
fn conv_split(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = tile_of(wid, lid, 8u, 16u, 16u, 8u, 4u);
    let tx = lid % 4u;
    let ty = (lid / 4u) % 8u;
    let tc = lid / 32u;
    clear_acc();
    // Which depth taps of level d lie inside the volume picks the pre-summed top weights:
    // 0 all three, 1 no tap below level 0, 2 none above D-1, 3 only the centre (D = 1).
    let below = t.d == 0u;
    let above = t.d + 1u >= P.in_d;
    let case_ = select(select(0u, 2u, above), select(1u, 3u, above), below);
    let plane = P.in_h * P.in_w;
    let wtop = (case_ * P.cob + t.blk) * P.top_cpad * 36u;
    for (var c0 = 0u; c0 < P.top_c; c0 += 12u) {
        for (var i = lid; i < 2160u; i += 64u) {
            let ci = i / 180u;
            let r = i - ci * 180u;
            let row = r / 18u;
            let col = r - row * 18u;
            let c = c0 + ci;
            let y = i32(t.ty0) - 1 + i32(row);
            let x = i32(t.tx0) - 1 + i32(col);
            var v = 0.0;
            if (c < P.top_c && y >= 0 && y < i32(P.in_h) && x >= 0 && x < i32(P.in_w)) {
                v = aux[P.aux_base + c * plane + u32(y) * P.in_w + u32(x)];
            }
            sx[i] = v;
        }
        load_weights(wtop + c0 * 36u, 432u, lid);
        workgroupBarrier();
        for (var ci = 0u; ci < 12u; ci++) {
            for (var ky = 0u; ky < 3u; ky++) {
                let r = (ci * 10u + ty + ky) * 18u + 4u * tx;
                let w = (ci * 9u + ky * 3u) * 4u + 2u * tc;
                row_s1(sx[r], sx[r + 1u], sx[r + 2u], sx[r + 3u], sx[r + 4u], sx[r + 5u],
                       sw[w], sw[w + 1u], sw[w + 4u], sw[w + 5u], sw[w + 8u], sw[w + 9u]);
            }
        }
        workgroupBarrier();
    }
    mac_volume_s1(t, P.w_shift + t.blk * P.w_cin * 108u, lid);
    store8(t);
}
