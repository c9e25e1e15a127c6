//! The warp of `hier`: hierarchical sample warping over a MIP pyramid of the weights (Clarberg et
//! al. 2005).
//! See the module documentation of [`crate::tabular`] for the trade-offs and the boundary rules.

use super::{Placed, Warp, LANES};
use glam::Vec2;

/// One level of the pyramid: `w x h` cells, row-major sums of the weights below them.
#[derive(Clone, Debug)]
struct Level {
    w: usize,
    h: usize,
    data: Vec<f64>,
}

impl Level {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f64 {
        self.data[y * self.w + x]
    }
}

/// The (up to) four children of a cell one level down, and which axes are split there.
struct Children {
    x0: usize,
    y0: usize,
    split_x: bool,
    split_y: bool,
    /// `v[dy][dx]`, zero for a child that does not exist.
    v: [[f64; 2]; 2],
}

/// Hierarchical warping, coarse to fine.
///
/// At each level the sample's `y` chooses the top or bottom row of children by their sums and is
/// rescaled to `[0, 1]`; then `x` chooses the left or right child in that row and is rescaled. At
/// the finest level what is left of the sample is the offset inside the pixel. The pyramid is
/// built over the map padded with zero weight to powers of two on each side.
#[derive(Clone, Debug)]
pub struct HierWarp {
    /// `levels[0]` is the padded map, the last level is 1x1.
    levels: Vec<Level>,
}

impl HierWarp {
    /// Number of pyramid levels, the padded map and the 1x1 root included.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// The children in level `l` of cell `(x, y)` of level `l + 1`.
    #[inline]
    fn children(&self, l: usize, x: usize, y: usize) -> Children {
        let (fine, coarse) = (&self.levels[l], &self.levels[l + 1]);
        let split_x = fine.w > coarse.w;
        let split_y = fine.h > coarse.h;
        let (x0, y0) = (
            if split_x { 2 * x } else { x },
            if split_y { 2 * y } else { y },
        );
        let mut v = [[0.0; 2]; 2];
        for (dy, row) in v.iter_mut().enumerate() {
            for (dx, val) in row.iter_mut().enumerate() {
                if (dx == 0 || split_x) && (dy == 0 || split_y) {
                    *val = fine.at(x0 + dx, y0 + dy);
                }
            }
        }
        Children {
            x0,
            y0,
            split_x,
            split_y,
            v,
        }
    }

    #[inline]
    fn sample_one(&self, ux: f32, uy: f32) -> (usize, usize, f64, f64) {
        let (mut sx, mut sy) = (ux as f64, uy as f64);
        let (mut x, mut y) = (0usize, 0usize);
        for l in (0..self.levels.len() - 1).rev() {
            let c = self.children(l, x, y);
            // Row first (by the sums of the two rows of children), then the column in that row.
            let top = c.v[0][0] + c.v[0][1];
            let bottom = c.v[1][0] + c.v[1][1];
            let s = top + bottom;
            let dy = if bottom > 0.0 && (top <= 0.0 || sy * s >= top) {
                sy = ((sy * s - top) / bottom).clamp(0.0, 1.0);
                1
            } else {
                sy = (sy * s / top).clamp(0.0, 1.0);
                0
            };
            let (left, right) = (c.v[dy][0], c.v[dy][1]);
            let s = left + right;
            let dx = if right > 0.0 && (left <= 0.0 || sx * s >= left) {
                sx = ((sx * s - left) / right).clamp(0.0, 1.0);
                1
            } else {
                sx = (sx * s / left).clamp(0.0, 1.0);
                0
            };
            x = c.x0 + dx;
            y = c.y0 + dy;
        }
        (y, x, sx, sy)
    }
}

impl Warp for HierWarp {
    const NAME: &'static str = "hier";
    const INVERTIBLE: bool = true;

    fn build(width: usize, height: usize, weights: &[f64]) -> Self {
        let (pw, ph) = (width.next_power_of_two(), height.next_power_of_two());
        let mut base = vec![0.0; pw * ph];
        for (dst, src) in base.chunks_exact_mut(pw).zip(weights.chunks_exact(width)) {
            dst[..width].copy_from_slice(src);
        }
        let mut levels = vec![Level {
            w: pw,
            h: ph,
            data: base,
        }];
        loop {
            let fine = levels.last().expect("at least one level");
            if fine.w == 1 && fine.h == 1 {
                break;
            }
            let (sx, sy) = (usize::from(fine.w > 1) + 1, usize::from(fine.h > 1) + 1);
            let (w, h) = (fine.w / sx, fine.h / sy);
            let mut data = Vec::with_capacity(w * h);
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0.0;
                    for dy in 0..sy {
                        for dx in 0..sx {
                            s += fine.at(x * sx + dx, y * sy + dy);
                        }
                    }
                    data.push(s);
                }
            }
            levels.push(Level { w, h, data });
        }
        HierWarp { levels }
    }

    fn warp(&self, ux: &[f32; LANES], uy: &[f32; LANES], out: &mut Placed) {
        // Level by level, one lane at a time: the pyramid walk depends on the data.
        for i in 0..LANES {
            let (row, col, tx, ty) = self.sample_one(ux[i], uy[i]);
            out.row[i] = row as u32;
            out.col[i] = col as u32;
            out.tx[i] = tx;
            out.ty[i] = ty;
        }
    }

    fn invert(&self, row: usize, col: usize, tx: f64, ty: f64) -> Option<Vec2> {
        let (mut sx, mut sy) = (tx, ty);
        let (mut x, mut y) = (col, row);
        for l in 0..self.levels.len() - 1 {
            let (px, py) = (
                if self.levels[l].w > self.levels[l + 1].w {
                    x / 2
                } else {
                    x
                },
                if self.levels[l].h > self.levels[l + 1].h {
                    y / 2
                } else {
                    y
                },
            );
            let c = self.children(l, px, py);
            let (dx, dy) = (x - c.x0, y - c.y0);
            debug_assert!((dx == 0 || c.split_x) && (dy == 0 || c.split_y));
            // Undo the column choice inside row dy, then the row choice.
            let (left, right) = (c.v[dy][0], c.v[dy][1]);
            let s = left + right;
            if s > 0.0 {
                sx = if dx == 0 {
                    sx * left / s
                } else {
                    (left + sx * right) / s
                };
            }
            let top = c.v[0][0] + c.v[0][1];
            let bottom = c.v[1][0] + c.v[1][1];
            let s = top + bottom;
            if s > 0.0 {
                sy = if dy == 0 {
                    sy * top / s
                } else {
                    (top + sy * bottom) / s
                };
            }
            x = px;
            y = py;
        }
        Some(Vec2::new(
            sx.clamp(0.0, 1.0) as f32,
            sy.clamp(0.0, 1.0) as f32,
        ))
    }

    fn memory_bytes(&self) -> usize {
        self.levels
            .iter()
            .map(|l| l.data.capacity() * std::mem::size_of::<f64>())
            .sum::<usize>()
            + self.levels.capacity() * std::mem::size_of::<Level>()
    }
}

impl super::Tabular<HierWarp> {
    /// Number of pyramid levels, the padded map and the 1x1 root included (0 for the fallback).
    pub fn levels(&self) -> usize {
        self.warp().map_or(0, HierWarp::levels)
    }
}
