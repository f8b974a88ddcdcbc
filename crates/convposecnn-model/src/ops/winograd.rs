//! Winograd F(4×4, 3×3) for the stride-1, zero-padded 3×3 convolutions: forward, input gradient
//! and weight gradient, each a few element-wise transforms around 36 matrix products.
//!
//! The output is cut into 4×4 tiles; tile t of input channel c reads the 6×6 input patch `d`
//! around it (rows `4ty − 1 ..= 4ty + 4`, zero outside the image), and
//!
//! `y[k, t] = Aᵀ [Σ_c (G w[k, c] Gᵀ) ⊙ (Bᵀ d[c, t] B)] A`,
//!
//! with Lavin and Gray's matrices for the interpolation points 0, ±1, ±2, ±½ (Lavin & Gray,
//! "Fast Algorithms for Convolutional Neural Networks", CVPR 2016, §4.3). For each of the 36
//! positions ξ of the 6×6 transformed tile the sum over c is one matrix product
//! `M[ξ] = U[ξ] · V[ξ]` of `U[ξ] = (G w Gᵀ)[ξ]`, `[C_out × C_in]`, and `V[ξ] = (Bᵀ d B)[ξ]`,
//! `[C_in × tiles]`: 36·C_out·C_in multiplications per tile of 16 outputs where the direct
//! convolution (and im2col) needs 144·C_out·C_in, four times as many.
//!
//! The map from w and d to y is bilinear, so both gradients are its adjoints with the same
//! transposed matrices: with `Ŷ = A dY Aᵀ` (6×6 from each 4×4 output-gradient tile),
//! `dV[ξ] = U[ξ]ᵀ · Ŷ[ξ]` and `dx = Σ_t B dV Bᵀ` (overlapping patches added),
//! `dU[ξ] = Σ_t Ŷ[ξ] · V[ξ]ᵀ` and `dw = Gᵀ dU G`. They compute the exact gradients of the
//! forward, in exact arithmetic the same numbers as im2col; [`gradients`] computes both from one
//! `Ŷ` per band.
//!
//! In f32 the transforms' coefficients (up to 8 in Aᵀ, 5 in Bᵀ, 1/24 in G) make the rounding error
//! larger than the direct sum's; `tests::matches_direct_convolution` and the model crate's
//! `tests/conv_op.rs` bound it (the crate's README gives the measured excess).
//!
//! The work goes in bands of tile rows so that the transformed tiles of one band stay within
//! [`BAND_FLOATS`]; the element-wise transforms take [`LANES`] neighbouring tiles at a time, one
//! per SIMD lane, and the 36 products of a band run in parallel, each single-threaded.

use candle_core::{Result, bail};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Upper bound on the floats of one band's transformed tiles (16 MiB per buffer).
const BAND_FLOATS: usize = 4 << 20;
/// Output tile side m of F(m×m, 3×3).
const TILE: usize = 4;
/// Input patch side m + r − 1.
const PATCH: usize = 6;
/// Positions of a transformed tile.
const XI: usize = PATCH * PATCH;

/// `Bᵀ d` for one column of a 6×6 input patch.
#[inline(always)]
fn bt(d: [f32; 6]) -> [f32; 6] {
    [
        4.0 * d[0] - 5.0 * d[2] + d[4],
        -4.0 * (d[1] + d[2]) + d[3] + d[4],
        4.0 * (d[1] - d[2]) - d[3] + d[4],
        2.0 * (d[3] - d[1]) - d[2] + d[4],
        2.0 * (d[1] - d[3]) - d[2] + d[4],
        4.0 * d[1] - 5.0 * d[3] + d[5],
    ]
}

/// `B x`, the adjoint of [`bt`].
#[inline(always)]
fn b(x: [f32; 6]) -> [f32; 6] {
    [
        4.0 * x[0],
        4.0 * (x[2] - x[1]) + 2.0 * (x[4] - x[3]) + 4.0 * x[5],
        -5.0 * x[0] - 4.0 * (x[1] + x[2]) - x[3] - x[4],
        x[1] - x[2] + 2.0 * (x[3] - x[4]) - 5.0 * x[5],
        x[0] + x[1] + x[2] + x[3] + x[4],
        x[5],
    ]
}

/// `G g` for one column of a 3×3 kernel.
#[inline(always)]
fn g(w: [f32; 3]) -> [f32; 6] {
    let even = w[0] + w[2];
    [
        w[0] / 4.0,
        -(even + w[1]) / 6.0,
        -(even - w[1]) / 6.0,
        w[0] / 24.0 + w[1] / 12.0 + w[2] / 6.0,
        w[0] / 24.0 - w[1] / 12.0 + w[2] / 6.0,
        w[2],
    ]
}

/// `Gᵀ u`, the adjoint of [`g`].
#[inline(always)]
fn gt(u: [f32; 6]) -> [f32; 3] {
    [
        u[0] / 4.0 - (u[1] + u[2]) / 6.0 + (u[3] + u[4]) / 24.0,
        (u[2] - u[1]) / 6.0 + (u[3] - u[4]) / 12.0,
        (u[3] + u[4] - u[1] - u[2]) / 6.0 + u[5],
    ]
}

/// `Aᵀ m` for one column of a 6×6 product tile.
#[inline(always)]
fn at(m: [f32; 6]) -> [f32; 4] {
    let (s12, d12) = (m[1] + m[2], m[1] - m[2]);
    let (s34, d34) = (m[3] + m[4], m[3] - m[4]);
    [
        m[0] + s12 + s34,
        d12 + 2.0 * d34,
        s12 + 4.0 * s34,
        d12 + 8.0 * d34 + m[5],
    ]
}

/// `A y`, the adjoint of [`at`].
#[inline(always)]
fn a(y: [f32; 4]) -> [f32; 6] {
    let (s02, s13) = (y[0] + y[2], y[1] + y[3]);
    let (q02, q13) = (y[0] + 4.0 * y[2], 2.0 * y[1] + 8.0 * y[3]);
    [y[0], s02 + s13, s02 - s13, q02 + q13, q02 - q13, y[3]]
}

/// `M X Mᵀ` for the 1-D map `f(v) = M v`: `f` on every row, then on every column.
#[inline(always)]
fn both_sides<const I: usize, const O: usize>(
    x: &[[f32; I]; I],
    f: impl Fn([f32; I]) -> [f32; O],
) -> [[f32; O]; O] {
    let rows: [[f32; O]; I] = std::array::from_fn(|i| f(x[i]));
    let mut out = [[0f32; O]; O];
    for j in 0..O {
        let column = f(std::array::from_fn(|i| rows[i][j]));
        for i in 0..O {
            out[i][j] = column[i];
        }
    }
    out
}

/// The tiles of one `height × width` image.
#[derive(Debug, Clone, Copy)]
struct Tiling {
    height: usize,
    width: usize,
    tiles_y: usize,
    tiles_x: usize,
}

impl Tiling {
    fn new(height: usize, width: usize) -> Self {
        Self {
            height,
            width,
            tiles_y: height.div_ceil(TILE),
            tiles_x: width.div_ceil(TILE),
        }
    }

    fn pixels(&self) -> usize {
        self.height * self.width
    }

    /// Bands `(ty0, ty1)` of tile rows whose transformed tiles of `channels` channels fit
    /// [`BAND_FLOATS`] (at least one tile row each).
    fn bands(&self, channels: usize, band_floats: usize) -> impl Iterator<Item = (usize, usize)> {
        let per_row = XI * channels * self.tiles_x;
        let step = (band_floats / per_row.max(1)).clamp(1, self.tiles_y.max(1));
        let rows = self.tiles_y;
        (0..rows)
            .step_by(step)
            .map(move |ty0| (ty0, (ty0 + step).min(rows)))
    }
}

/// The top-left input pixel of tile `(ty, tx)`'s patch (the padding makes it −1 at the border).
fn patch_origin(ty: usize, tx: usize) -> (isize, isize) {
    ((ty * TILE) as isize - 1, (tx * TILE) as isize - 1)
}

/// Tiles transformed together, one per SIMD lane: [`LANES`] neighbours in a tile row.
const LANES: usize = 8;
type Lanes = [f32; LANES];
/// Input columns under the patches of one group of lanes.
const GROUP_SPAN: usize = TILE * LANES + PATCH - TILE;

/// The 1-D map `f` applied to each lane: `out[o][l] = f(x[·][l])[o]`; a loop over lanes that the
/// compiler vectorises. Results go through `&mut` (not returned) so that no tile is copied.
#[inline(always)]
fn per_lane<const I: usize, const O: usize>(
    x: &[Lanes; I],
    out: &mut [Lanes; O],
    f: impl Fn([f32; I]) -> [f32; O],
) {
    for l in 0..LANES {
        let y = f(std::array::from_fn(|i| x[i][l]));
        for o in 0..O {
            out[o][l] = y[o];
        }
    }
}

/// Every lane's tile transformed from both sides at once, into `out`; `rows` is scratch.
#[inline(always)]
fn both_sides_lanes<const I: usize, const O: usize>(
    x: &[[Lanes; I]; I],
    rows: &mut [[Lanes; O]; I],
    out: &mut [[Lanes; O]; O],
    f: impl Fn([f32; I]) -> [f32; O] + Copy,
) {
    for (x, row) in x.iter().zip(rows.iter_mut()) {
        per_lane(x, row, f);
    }
    for j in 0..O {
        for l in 0..LANES {
            let y = f(std::array::from_fn(|i| rows[i][j][l]));
            for i in 0..O {
                out[i][j][l] = y[i];
            }
        }
    }
}

/// One group of a tile row: tiles `tx0 .. tx0 + lanes`, of which the first `done` were already
/// in the previous group.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Group {
    tx0: usize,
    lanes: usize,
    done: usize,
}

/// The groups of one tile row, [`LANES`] tiles each. Where the row has at least [`LANES`] tiles
/// the last group is moved back to end at the row's end, overlapping the one before, so that
/// every group is full (no variable-length copies); shorter rows have one partial group.
fn groups(t: Tiling) -> impl Iterator<Item = Group> {
    let n = t.tiles_x;
    (0..n).step_by(LANES).map(move |tx0| {
        if tx0 + LANES <= n {
            Group {
                tx0,
                lanes: LANES,
                done: 0,
            }
        } else if n >= LANES {
            Group {
                tx0: n - LANES,
                lanes: LANES,
                done: tx0 + LANES - n,
            }
        } else {
            Group {
                tx0,
                lanes: n - tx0,
                done: 0,
            }
        }
    })
}

/// Copies row `y` of `plane` from column `x0` on into `row`, zero outside the image.
fn read_row(row: &mut [f32], plane: &[f32], t: Tiling, y: isize, x0: isize) {
    if y < 0 || y >= t.height as isize {
        row.fill(0.0);
        return;
    }
    let start = y as usize * t.width;
    for (k, value) in row.iter_mut().enumerate() {
        let x = x0 + k as isize;
        *value = if x >= 0 && x < t.width as isize {
            plane[start + x as usize]
        } else {
            0.0
        };
    }
}

/// Adds `row` onto row `y` of `plane` from column `x0` on, skipping what lies outside the image.
#[inline(always)]
fn add_row(row: &[f32; GROUP_SPAN], plane: &mut [f32], t: Tiling, y: isize, x0: isize) {
    if y < 0 || y >= t.height as isize {
        return;
    }
    if x0 >= 0 && x0 as usize + GROUP_SPAN <= t.width {
        let start = y as usize * t.width + x0 as usize;
        for (d, s) in plane[start..start + GROUP_SPAN].iter_mut().zip(row) {
            *d += s;
        }
        return;
    }
    let start = y as usize * t.width;
    for (k, value) in row.iter().enumerate() {
        let x = x0 + k as isize;
        if x >= 0 && x < t.width as isize {
            plane[start + x as usize] += value;
        }
    }
}

/// Lanes of the 36 transformed-tile rows of one group: `buf[ξ·tiles + index ..][..lanes]`, zero
/// beyond `lanes`.
#[inline(always)]
fn load_group(
    x: &mut [[Lanes; PATCH]; PATCH],
    buf: &[f32],
    tiles: usize,
    index: usize,
    lanes: usize,
) {
    if lanes != LANES {
        return load_partial_group(x, buf, tiles, index, lanes);
    }
    for (xi, lane) in x.iter_mut().flatten().enumerate() {
        let start = xi * tiles + index;
        // A fixed-size copy, so that it compiles to one vector move (not a memcpy call).
        let src: &Lanes = buf[start..start + LANES].try_into().expect("LANES floats");
        *lane = *src;
    }
}

/// [`load_group`] of a group with fewer than [`LANES`] tiles (rows shorter than one group).
#[cold]
#[inline(never)]
fn load_partial_group(
    x: &mut [[Lanes; PATCH]; PATCH],
    buf: &[f32],
    tiles: usize,
    index: usize,
    lanes: usize,
) {
    for (xi, lane) in x.iter_mut().flatten().enumerate() {
        lane[..lanes].copy_from_slice(&buf[xi * tiles + index..][..lanes]);
        lane[lanes..].fill(0.0);
    }
}

/// Stores the first `lanes` lanes of a group's 36 transformed-tile rows.
#[inline(always)]
fn store_group(
    x: &[[Lanes; PATCH]; PATCH],
    buf: &mut [f32],
    tiles: usize,
    index: usize,
    lanes: usize,
) {
    if lanes != LANES {
        return store_partial_group(x, buf, tiles, index, lanes);
    }
    for (xi, lane) in x.iter().flatten().enumerate() {
        let start = xi * tiles + index;
        let dst: &mut Lanes = (&mut buf[start..start + LANES])
            .try_into()
            .expect("LANES floats");
        *dst = *lane;
    }
}

/// [`store_group`] of a group with fewer than [`LANES`] tiles.
#[cold]
#[inline(never)]
fn store_partial_group(
    x: &[[Lanes; PATCH]; PATCH],
    buf: &mut [f32],
    tiles: usize,
    index: usize,
    lanes: usize,
) {
    for (xi, lane) in x.iter().flatten().enumerate() {
        buf[xi * tiles + index..][..lanes].copy_from_slice(&lane[..lanes]);
    }
}

/// One row of a group's patches: `out[j][l] = plane[y, x0 + TILE·l + j]`, zero outside the image;
/// `scratch` holds the row when the group crosses the image's border.
#[inline(always)]
fn gather_row<const J: usize>(
    out: &mut [Lanes; J],
    scratch: &mut [f32; GROUP_SPAN],
    plane: &[f32],
    t: Tiling,
    y: isize,
    x0: isize,
) {
    let span = TILE * (LANES - 1) + J;
    let inside = y >= 0 && y < t.height as isize && x0 >= 0 && x0 as usize + span <= t.width;
    let src: &[f32] = if inside {
        &plane[y as usize * t.width + x0 as usize..][..span]
    } else {
        read_row(&mut scratch[..span], plane, t, y, x0);
        &scratch[..span]
    };
    for (j, lane) in out.iter_mut().enumerate() {
        for (l, value) in lane.iter_mut().enumerate() {
            *value = src[TILE * l + j];
        }
    }
}

/// `V = Bᵀ d B` of one channel's tiles of rows `ty0..ty1`; `v` is `[36][tiles]`.
#[inline(always)]
fn transform_input_lanes(plane: &[f32], v: &mut [f32], t: Tiling, ty0: usize, ty1: usize) {
    let tiles = (ty1 - ty0) * t.tiles_x;
    let mut row = [0f32; GROUP_SPAN];
    let mut d = [[[0f32; LANES]; PATCH]; PATCH];
    let mut scratch = [[[0f32; LANES]; PATCH]; PATCH];
    let mut u = [[[0f32; LANES]; PATCH]; PATCH];
    for ty in ty0..ty1 {
        for Group { tx0, lanes, .. } in groups(t) {
            let (y0, x0) = patch_origin(ty, tx0);
            for (i, patch_row) in d.iter_mut().enumerate() {
                gather_row(patch_row, &mut row, plane, t, y0 + i as isize, x0);
            }
            let index = (ty - ty0) * t.tiles_x + tx0;
            both_sides_lanes(&d, &mut scratch, &mut u, bt);
            store_group(&u, v, tiles, index, lanes);
        }
    }
}

/// Adds `B dV Bᵀ` of one channel's tiles of rows `ty0..ty1` onto its input-gradient plane.
#[inline(always)]
fn add_input_grad_lanes(dv: &[f32], plane: &mut [f32], t: Tiling, ty0: usize, ty1: usize) {
    let tiles = (ty1 - ty0) * t.tiles_x;
    let mut row = [0f32; GROUP_SPAN];
    let mut x = [[[0f32; LANES]; PATCH]; PATCH];
    let mut scratch = [[[0f32; LANES]; PATCH]; PATCH];
    let mut d = [[[0f32; LANES]; PATCH]; PATCH];
    for ty in ty0..ty1 {
        for Group { tx0, lanes, done } in groups(t) {
            let index = (ty - ty0) * t.tiles_x + tx0;
            // Lanes beyond `lanes`, and the `done` ones the previous group added, are zero, so
            // adding them changes nothing.
            load_group(&mut x, dv, tiles, index, lanes);
            if done > 0 {
                for lane in x.iter_mut().flatten() {
                    lane[..done].fill(0.0);
                }
            }
            both_sides_lanes(&x, &mut scratch, &mut d, b);
            let (y0, x0) = patch_origin(ty, tx0);
            for (i, patch_row) in d.iter().enumerate() {
                row.fill(0.0);
                // Neighbouring patches overlap by two columns: the first four columns of every
                // lane are disjoint, then the last two are added onto the next lane's first two.
                for (j, lane) in patch_row.iter().enumerate() {
                    for (l, value) in lane.iter().enumerate() {
                        row[TILE * l + j] += value;
                    }
                }
                add_row(&row, plane, t, y0 + i as isize, x0);
            }
        }
    }
}

/// `y = act(Aᵀ M A + bias)` of one output channel's tiles of rows `ty0..ty1`; `m` is
/// `[36][tiles]`.
#[inline(always)]
fn transform_output_lanes(
    m: &[f32],
    plane: &mut [MaybeUninit<f32>],
    t: Tiling,
    (ty0, ty1): (usize, usize),
    bias: f32,
    relu: bool,
) {
    let tiles = (ty1 - ty0) * t.tiles_x;
    let mut x = [[[0f32; LANES]; PATCH]; PATCH];
    let mut scratch = [[[0f32; LANES]; TILE]; PATCH];
    let mut y = [[[0f32; LANES]; TILE]; TILE];
    for ty in ty0..ty1 {
        let rows = TILE.min(t.height - ty * TILE);
        for Group { tx0, lanes, .. } in groups(t) {
            let index = (ty - ty0) * t.tiles_x + tx0;
            load_group(&mut x, m, tiles, index, lanes);
            both_sides_lanes(&x, &mut scratch, &mut y, at);
            let cols = (TILE * lanes).min(t.width - tx0 * TILE);
            for (i, tile_row) in y.iter().enumerate().take(rows) {
                let start = (ty * TILE + i) * t.width + tx0 * TILE;
                if cols == TILE * LANES {
                    // Written in place through a fixed-size view: no copy of a row buffer.
                    let dst: &mut [MaybeUninit<f32>; TILE * LANES] = (&mut plane
                        [start..start + TILE * LANES])
                        .try_into()
                        .expect("a group's columns");
                    write_output_row(tile_row, dst, bias, relu);
                } else {
                    write_partial_output_row(tile_row, &mut plane[start..start + cols], bias, relu);
                }
            }
        }
    }
}

/// One output row of a full group: `dst[TILE·l + j] = act(row[j][l] + bias)`, every element
/// written.
#[inline(always)]
fn write_output_row(
    row: &[Lanes; TILE],
    dst: &mut [MaybeUninit<f32>; TILE * LANES],
    bias: f32,
    relu: bool,
) {
    for (j, lane) in row.iter().enumerate() {
        for (l, value) in lane.iter().enumerate() {
            let v = value + bias;
            dst[TILE * l + j].write(if relu { v.max(0.0) } else { v });
        }
    }
}

/// [`write_output_row`] of the columns of a group cut by the image's right edge.
#[cold]
#[inline(never)]
fn write_partial_output_row(
    row: &[Lanes; TILE],
    dst: &mut [MaybeUninit<f32>],
    bias: f32,
    relu: bool,
) {
    let mut full = [MaybeUninit::uninit(); TILE * LANES];
    write_output_row(row, &mut full, bias, relu);
    for (d, s) in dst.iter_mut().zip(full) {
        *d = s;
    }
}

/// `Ŷ = A dY Aᵀ` of one output channel's gradient tiles of rows `ty0..ty1` (zero beyond the
/// image); `yhat` is `[36][tiles]`.
#[inline(always)]
fn transform_output_grad_lanes(plane: &[f32], yhat: &mut [f32], t: Tiling, ty0: usize, ty1: usize) {
    let tiles = (ty1 - ty0) * t.tiles_x;
    let mut row = [0f32; GROUP_SPAN];
    let mut dy = [[[0f32; LANES]; TILE]; TILE];
    let mut scratch = [[[0f32; LANES]; PATCH]; TILE];
    let mut u = [[[0f32; LANES]; PATCH]; PATCH];
    for ty in ty0..ty1 {
        for Group { tx0, lanes, .. } in groups(t) {
            for (i, tile_row) in dy.iter_mut().enumerate() {
                let y = (ty * TILE + i) as isize;
                gather_row(tile_row, &mut row, plane, t, y, (tx0 * TILE) as isize);
            }
            let index = (ty - ty0) * t.tiles_x + tx0;
            both_sides_lanes(&dy, &mut scratch, &mut u, a);
            store_group(&u, yhat, tiles, index, lanes);
        }
    }
}

/// Defines `$name`, which runs `$body` (an `#[inline(always)]` function) compiled for AVX2
/// where the CPU has it (detected at run time), and as compiled for the baseline otherwise: the
/// lane loops then run 8 floats wide instead of SSE's 4.
macro_rules! simd_dispatch {
    ($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $body:ident) => {
        $(#[$doc])*
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2, the only feature `avx2` is compiled for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}

simd_dispatch! {
    /// `V = Bᵀ d B` of one channel's tiles of rows `ty0..ty1`; `v` is `[36][tiles]`.
    fn transform_input(plane: &[f32], v: &mut [f32], t: Tiling, ty0: usize, ty1: usize)
        => transform_input_lanes
}

simd_dispatch! {
    /// Adds `B dV Bᵀ` of one channel's tiles of rows `ty0..ty1` onto its input-gradient plane.
    fn add_input_grad(dv: &[f32], plane: &mut [f32], t: Tiling, ty0: usize, ty1: usize)
        => add_input_grad_lanes
}

simd_dispatch! {
    /// `y = act(Aᵀ M A + bias)` of one output channel's tiles of rows `ty0..ty1`.
    fn transform_output(
        m: &[f32],
        plane: &mut [MaybeUninit<f32>],
        t: Tiling,
        rows: (usize, usize),
        bias: f32,
        relu: bool,
    ) => transform_output_lanes
}

simd_dispatch! {
    /// `Ŷ = A dY Aᵀ` of one output channel's gradient tiles of rows `ty0..ty1`.
    fn transform_output_grad(plane: &[f32], yhat: &mut [f32], t: Tiling, ty0: usize, ty1: usize)
        => transform_output_grad_lanes
}

/// `U = G w Gᵀ` of `[C_out, C_in, 3, 3]` weights, laid out `[C_out][36][C_in]`, or with
/// `transposed` `[C_in][36][C_out]`: `U[ξ]ᵀ` row-major, for the input gradient (packing the
/// transpose of the first layout would read one cache line per element).
fn transform_filters(weight: &[f32], c_out: usize, c_in: usize, transposed: bool) -> Vec<f32> {
    let (rows, cols) = if transposed {
        (c_in, c_out)
    } else {
        (c_out, c_in)
    };
    let mut u = vec![0f32; rows * XI * cols];
    u.par_chunks_mut(XI * cols).enumerate().for_each(|(r, u)| {
        for col in 0..cols {
            let (k, c) = if transposed { (col, r) } else { (r, col) };
            let w = &weight[(k * c_in + c) * 9..][..9];
            let kernel: [[f32; 3]; 3] =
                std::array::from_fn(|i| [w[3 * i], w[3 * i + 1], w[3 * i + 2]]);
            for (xi, value) in both_sides(&kernel, g).iter().flatten().enumerate() {
                u[xi * cols + col] = *value;
            }
        }
    });
    u
}

/// `dw = Gᵀ dU G` from `dU` laid out `[C_out][36][C_in]`, as `[C_out, C_in, 3, 3]`.
fn filter_grad(du: &[f32], c_out: usize, c_in: usize) -> Vec<f32> {
    let mut dw = vec![0f32; c_out * c_in * 9];
    dw.par_chunks_mut(c_in * 9)
        .zip(du.par_chunks(XI * c_in))
        .for_each(|(dw, du)| {
            for (c, dw) in dw.chunks_exact_mut(9).enumerate() {
                let x: [[f32; PATCH]; PATCH] = std::array::from_fn(|i| {
                    std::array::from_fn(|j| du[(i * PATCH + j) * c_in + c])
                });
                for (out, value) in dw.iter_mut().zip(both_sides(&x, gt).iter().flatten()) {
                    *out = *value;
                }
            }
        });
    dw
}

/// Where the 36 matrices of one product operand lie in their buffer: element (r, c) of matrix ξ
/// at `ξ·offset + r·row_stride + c·col_stride`.
#[derive(Debug, Clone, Copy)]
struct Stack {
    row_stride: usize,
    col_stride: usize,
    offset: usize,
}

impl Stack {
    fn rows(row_stride: usize, offset: usize) -> Self {
        Self {
            row_stride,
            col_stride: 1,
            offset,
        }
    }

    /// The transposes of the 36 matrices.
    fn t(self) -> Self {
        Self {
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            offset: self.offset,
        }
    }

    /// The index one past the last element of matrix ξ = 35 of `rows × cols`.
    fn end(&self, rows: usize, cols: usize) -> usize {
        (XI - 1) * self.offset
            + (rows.max(1) - 1) * self.row_stride
            + (cols.max(1) - 1) * self.col_stride
            + 1
    }
}

/// The 36 products `dst[ξ] (+)= lhs[ξ] · rhs[ξ]`, `m × k` times `k × n`, in parallel over ξ,
/// each single-threaded.
#[allow(clippy::too_many_arguments)]
fn batched_products(
    (m, k, n): (usize, usize, usize),
    lhs: &[f32],
    lhs_at: Stack,
    rhs: &[f32],
    rhs_at: Stack,
    dst: &mut [f32],
    dst_at: Stack,
    accumulate: bool,
) -> Result<()> {
    if m == 0 || n == 0 || k == 0 {
        bail!("winograd: empty {m}×{k} · {k}×{n} products")
    }
    let fits = lhs_at.end(m, k) <= lhs.len()
        && rhs_at.end(k, n) <= rhs.len()
        && dst_at.end(m, n) <= dst.len()
        && dst_at.col_stride == 1;
    // Matrix ξ of dst covers columns [ξ·offset, ξ·offset + n) of rows `row_stride` apart: the 36
    // do not overlap when they sit side by side within each row.
    let disjoint = n <= dst_at.offset && XI * dst_at.offset <= dst_at.row_stride;
    if !fits || !disjoint {
        bail!("winograd: {m}×{k} · {k}×{n} products do not fit their buffers")
    }
    // Addresses as integers, so that the parallel closure is Send.
    let (lhs_ptr, rhs_ptr) = (lhs.as_ptr() as usize, rhs.as_ptr() as usize);
    let dst_ptr = dst.as_mut_ptr() as usize;
    (0..XI).into_par_iter().for_each(|xi| {
        let lhs = (lhs_ptr as *const f32).wrapping_add(xi * lhs_at.offset);
        let rhs = (rhs_ptr as *const f32).wrapping_add(xi * rhs_at.offset);
        let dst = (dst_ptr as *mut f32).wrapping_add(xi * dst_at.offset);
        // SAFETY: `fits` proves every element read or written lies inside its buffer, and
        // `disjoint` that no two ξ write the same element of `dst`, which is borrowed mutably
        // for the whole call (so it aliases neither operand).
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                dst,
                1,
                dst_at.row_stride as isize,
                accumulate,
                lhs,
                lhs_at.col_stride as isize,
                lhs_at.row_stride as isize,
                rhs,
                rhs_at.col_stride as isize,
                rhs_at.row_stride as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    });
    Ok(())
}

/// Buffers of one band's transformed tiles.
type BandBuffers = [Vec<f32>; 3];

thread_local! {
    /// The band buffers of the last convolution on this thread, kept so that the next one
    /// neither allocates nor zero-fills them again (every band overwrites what it uses).
    static BAND_BUFFERS: std::cell::RefCell<BandBuffers> = const {
        std::cell::RefCell::new([Vec::new(), Vec::new(), Vec::new()])
    };
}

/// Runs `f` with this thread's band buffers (fresh ones if a caller up the stack holds them).
fn with_band_buffers<R>(f: impl FnOnce(&mut BandBuffers) -> R) -> R {
    let mut buffers = BAND_BUFFERS.with(|b| std::mem::take(&mut *b.borrow_mut()));
    let result = f(&mut buffers);
    BAND_BUFFERS.with(|b| *b.borrow_mut() = buffers);
    result
}

/// The dimensions of one convolution.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dims {
    pub batch: usize,
    pub c_in: usize,
    pub c_out: usize,
    pub height: usize,
    pub width: usize,
    /// The most floats of one band's transformed tiles ([`BAND_FLOATS`]).
    pub band_floats: usize,
}

impl Dims {
    pub(crate) fn new(
        batch: usize,
        c_in: usize,
        c_out: usize,
        height: usize,
        width: usize,
    ) -> Self {
        Self {
            batch,
            c_in,
            c_out,
            height,
            width,
            band_floats: BAND_FLOATS,
        }
    }

    fn check(&self, x_len: usize, w_len: usize, y_len: usize) -> Result<()> {
        let pixels = self.height * self.width;
        if x_len != self.batch * self.c_in * pixels
            || w_len != self.c_out * self.c_in * 9
            || y_len != self.batch * self.c_out * pixels
        {
            bail!("winograd: buffers do not match {self:?}")
        }
        Ok(())
    }
}

/// `y = act(conv3×3(x, w) + bias)`: x `[B, C_in, H, W]`, w `[C_out, C_in, 3, 3]`, result
/// `[B, C_out, H, W]`.
pub(crate) fn forward(
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    relu: bool,
    d: Dims,
) -> Result<Vec<f32>> {
    let len = d.batch * d.c_out * d.height * d.width;
    d.check(x.len(), weight.len(), len)?;
    if bias.len() != d.c_out {
        bail!("winograd: bias of {} for {} channels", bias.len(), d.c_out)
    }
    let u = transform_filters(weight, d.c_out, d.c_in, false);
    // Not zero-filled: every element is written once below.
    let mut y = Vec::with_capacity(len);
    let out = &mut y.spare_capacity_mut()[..len];
    with_band_buffers(|[v, m, _]| forward_bands(x, &u, bias, relu, d, out, v, m))?;
    // SAFETY: the bands cover every tile row of every image, the groups every tile of a row, and
    // `transform_output` writes each pixel of each tile that lies inside the image: so all `len`
    // elements of `out` were written.
    unsafe { y.set_len(len) };
    Ok(y)
}

/// [`forward`]'s bands, with `v` and `m` as the band buffers.
#[allow(clippy::too_many_arguments)]
fn forward_bands(
    x: &[f32],
    u: &[f32],
    bias: &[f32],
    relu: bool,
    d: Dims,
    y: &mut [MaybeUninit<f32>],
    v: &mut Vec<f32>,
    m: &mut Vec<f32>,
) -> Result<()> {
    let t = Tiling::new(d.height, d.width);
    let n = t.pixels();
    for (image, out) in x.chunks(d.c_in * n).zip(y.chunks_mut(d.c_out * n)) {
        for (ty0, ty1) in t.bands(d.c_in.max(d.c_out), d.band_floats) {
            let tiles = (ty1 - ty0) * t.tiles_x;
            v.resize(d.c_in * XI * tiles, 0.0);
            m.resize(d.c_out * XI * tiles, 0.0);
            v.par_chunks_mut(XI * tiles)
                .zip(image.par_chunks(n))
                .for_each(|(v, plane)| transform_input(plane, v, t, ty0, ty1));
            // M[ξ] (C_out × tiles) = U[ξ] (C_out × C_in) · V[ξ] (C_in × tiles).
            batched_products(
                (d.c_out, d.c_in, tiles),
                u,
                Stack::rows(XI * d.c_in, d.c_in),
                v,
                Stack::rows(XI * tiles, tiles),
                m,
                Stack::rows(XI * tiles, tiles),
                false,
            )?;
            out.par_chunks_mut(n)
                .zip(m.par_chunks(XI * tiles))
                .zip(bias)
                .for_each(|((plane, m), &b)| transform_output(m, plane, t, (ty0, ty1), b, relu));
        }
    }
    Ok(())
}

/// Both gradients of the 3×3 convolution from the output gradient `[B, C_out, H, W]`, the input
/// and the weights, in one buffer: `dx` (`[B, C_in, H, W]`, when `with_dx`) followed by `dw`
/// (`[C_out, C_in, 3, 3]`). Each band's `Ŷ` serves both.
pub(crate) fn gradients(
    grad: &[f32],
    x: &[f32],
    weight: &[f32],
    d: Dims,
    with_dx: bool,
) -> Result<Vec<f32>> {
    d.check(x.len(), weight.len(), grad.len())?;
    let dx_len = if with_dx { x.len() } else { 0 };
    let mut out = vec![0f32; dx_len + weight.len()];
    let (dx, dw) = out.split_at_mut(dx_len);
    let u_t = with_dx.then(|| transform_filters(weight, d.c_out, d.c_in, true));
    let mut du = vec![0f32; d.c_out * XI * d.c_in];
    with_band_buffers(|[yhat, v, dv]| {
        gradient_bands(grad, x, u_t.as_deref(), d, (dx, &mut du), (yhat, v, dv))
    })?;
    dw.copy_from_slice(&filter_grad(&du, d.c_out, d.c_in));
    Ok(out)
}

/// [`gradients`]' bands: adds into `dx` (when `u_t` is given) and sums `dU` into `du`.
fn gradient_bands(
    grad: &[f32],
    x: &[f32],
    u_t: Option<&[f32]>,
    d: Dims,
    (dx, du): (&mut [f32], &mut [f32]),
    (yhat, v, dv): (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
) -> Result<()> {
    let t = Tiling::new(d.height, d.width);
    let n = t.pixels();
    let mut first = true;
    for b in 0..d.batch {
        let image = &x[b * d.c_in * n..][..d.c_in * n];
        let grad = &grad[b * d.c_out * n..][..d.c_out * n];
        for (ty0, ty1) in t.bands(d.c_in.max(d.c_out), d.band_floats) {
            let tiles = (ty1 - ty0) * t.tiles_x;
            yhat.resize(d.c_out * XI * tiles, 0.0);
            v.resize(d.c_in * XI * tiles, 0.0);
            yhat.par_chunks_mut(XI * tiles)
                .zip(grad.par_chunks(n))
                .for_each(|(yhat, plane)| transform_output_grad(plane, yhat, t, ty0, ty1));
            v.par_chunks_mut(XI * tiles)
                .zip(image.par_chunks(n))
                .for_each(|(v, plane)| transform_input(plane, v, t, ty0, ty1));
            // dU[ξ] (C_out × C_in) += Ŷ[ξ] (C_out × tiles) · V[ξ]ᵀ (tiles × C_in).
            batched_products(
                (d.c_out, tiles, d.c_in),
                yhat,
                Stack::rows(XI * tiles, tiles),
                v,
                Stack::rows(XI * tiles, tiles).t(),
                du,
                Stack::rows(XI * d.c_in, d.c_in),
                !first,
            )?;
            first = false;
            let Some(u_t) = u_t else { continue };
            dv.resize(d.c_in * XI * tiles, 0.0);
            // dV[ξ] (C_in × tiles) = U[ξ]ᵀ (C_in × C_out) · Ŷ[ξ] (C_out × tiles).
            batched_products(
                (d.c_in, d.c_out, tiles),
                u_t,
                Stack::rows(XI * d.c_out, d.c_out),
                yhat,
                Stack::rows(XI * tiles, tiles),
                dv,
                Stack::rows(XI * tiles, tiles),
                false,
            )?;
            dx[b * d.c_in * n..][..d.c_in * n]
                .par_chunks_mut(n)
                .zip(dv.par_chunks(XI * tiles))
                .for_each(|(plane, dv)| add_input_grad(dv, plane, t, ty0, ty1));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random vector in [−1, 1).
    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        (0..len)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    /// The direct convolution in f64, and the same on absolute values (Σ|products|).
    fn direct(x: &[f32], w: &[f32], d: Dims) -> (Vec<f64>, Vec<f64>) {
        let (h, wd) = (d.height as isize, d.width as isize);
        let mut y = vec![0f64; d.batch * d.c_out * d.height * d.width];
        let mut mag = y.clone();
        for bi in 0..d.batch {
            for k in 0..d.c_out {
                for oy in 0..h {
                    for ox in 0..wd {
                        let (mut s, mut m) = (0f64, 0f64);
                        for c in 0..d.c_in {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let (iy, ix) = (oy + ky - 1, ox + kx - 1);
                                    if iy < 0 || ix < 0 || iy >= h || ix >= wd {
                                        continue;
                                    }
                                    let xv = f64::from(
                                        x[((bi * d.c_in + c) * d.height + iy as usize) * d.width
                                            + ix as usize],
                                    );
                                    let wv =
                                        f64::from(w[(k * d.c_in + c) * 9 + (ky * 3 + kx) as usize]);
                                    s += xv * wv;
                                    m += (xv * wv).abs();
                                }
                            }
                        }
                        let i =
                            ((bi * d.c_out + k) * d.height + oy as usize) * d.width + ox as usize;
                        y[i] = s;
                        mag[i] = m;
                    }
                }
            }
        }
        (y, mag)
    }

    #[test]
    fn groups_cover_each_tile_once() {
        for n in [1, 3, 7, 8, 9, 10, 16, 21] {
            let t = Tiling::new(4, 4 * n);
            let mut seen = vec![0; n];
            for g in groups(t) {
                assert!(g.tx0 + g.lanes <= n && g.done < g.lanes, "{n}: {g:?}");
                for s in &mut seen[g.tx0 + g.done..g.tx0 + g.lanes] {
                    *s += 1;
                }
                assert!(n < LANES || g.lanes == LANES, "{n}: {g:?}");
            }
            assert!(seen.iter().all(|&s| s == 1), "{n}: {seen:?}");
        }
    }

    /// Bands of one tile row give the same forward bit for bit (each tile's arithmetic is the
    /// same) and the same gradients up to the order of their sums.
    #[test]
    fn bands_change_nothing_but_summation_order() {
        let whole = Dims::new(2, 8, 5, 21, 37);
        let banded = Dims {
            band_floats: XI * 8 * 10,
            ..whole
        };
        assert!(Tiling::new(21, 37).bands(8, banded.band_floats).count() == 6);
        let x = values(2 * 8 * 21 * 37, 7);
        let w = values(5 * 8 * 9, 8);
        let g = values(2 * 5 * 21 * 37, 9);
        let bias = values(5, 10);
        assert_eq!(
            forward(&x, &w, &bias, true, whole).unwrap(),
            forward(&x, &w, &bias, true, banded).unwrap()
        );
        let close = |p: &[f32], q: &[f32]| {
            let scale = p.iter().fold(0f32, |m, v| m.max(v.abs()));
            p.iter().zip(q).all(|(a, b)| (a - b).abs() <= 1e-5 * scale)
        };
        let both = gradients(&g, &x, &w, whole, true).unwrap();
        assert!(close(&both, &gradients(&g, &x, &w, banded, true).unwrap()));
        // Without dx, dw alone, the same numbers.
        let dw = gradients(&g, &x, &w, whole, false).unwrap();
        assert_eq!(dw, both[x.len()..]);
    }

    #[test]
    fn one_dimensional_maps_are_adjoint() {
        // ⟨M u, v⟩ = ⟨u, Mᵀ v⟩ for each pair of transforms.
        let u6 = values(6, 1);
        let v6 = values(6, 2);
        let v4 = values(4, 3);
        let v3 = values(3, 4);
        let dot = |p: &[f32], q: &[f32]| p.iter().zip(q).map(|(a, b)| a * b).sum::<f32>();
        let arr6 = |v: &[f32]| -> [f32; 6] { v.try_into().unwrap() };
        let close = |p: f32, q: f32| (p - q).abs() < 1e-5 * (1.0 + p.abs());
        assert!(close(dot(&bt(arr6(&u6)), &v6), dot(&u6, &b(arr6(&v6)))));
        assert!(close(
            dot(&at(arr6(&u6)), &v4),
            dot(&u6, &a(v4.clone().try_into().unwrap()))
        ));
        assert!(close(
            dot(&g(v3.clone().try_into().unwrap()), &u6),
            dot(&v3, &gt(arr6(&u6)))
        ));
    }

    #[test]
    fn matches_direct_convolution() {
        for (c_in, c_out, h, w, batch) in [
            (3, 4, 9, 11, 2),
            (5, 2, 4, 4, 1),
            (2, 3, 1, 7, 1),
            (8, 8, 13, 6, 1),
            (4, 3, 5, 41, 1),
        ] {
            let d = Dims::new(batch, c_in, c_out, h, w);
            let x = values(batch * c_in * h * w, 5);
            let wt = values(c_out * c_in * 9, 6);
            let bias = vec![0f32; c_out];
            let y = forward(&x, &wt, &bias, false, d).unwrap();
            let (exact, mag) = direct(&x, &wt, d);
            let u = f64::from(f32::EPSILON) / 2.0;
            for (i, ((got, e), m)) in y.iter().zip(&exact).zip(&mag).enumerate() {
                let bound = 64.0 * (c_in as f64 * 9.0 + 2.0) * u * m + 1e-9;
                assert!(
                    (f64::from(*got) - e).abs() <= bound,
                    "{d:?} y[{i}] = {got}, exact {e}, bound {bound:e}"
                );
            }
        }
    }
}
