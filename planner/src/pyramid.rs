//! A mip-map over the grid: level 0 holds the cell weights, level k the sum and the maximum of
//! each 2^k × 2^k block. The belief keeps it up to date on every update (one addition and one
//! max over four children per level: O(log M)), so a planner can ask "how much mass is in this
//! block?" or "what is the best cell below it?" in O(1) and search the map best-first from the
//! top without a pass over all cells.

use mission::grid::{CellId, Grid};

/// Sums and maxima of weights over 2^k × 2^k blocks, for every k up to one block covering
/// the grid.
#[derive(Clone, Debug)]
pub struct Pyramid {
    /// `levels[k]` is a `cols_k × rows_k` row-major array of block sums.
    levels: Vec<Vec<f64>>,
    /// `maxima[k]`: the largest cell weight in each block, same layout.
    maxima: Vec<Vec<f64>>,
    dims: Vec<(usize, usize)>,
}

/// A block of the pyramid: level and block column/row at that level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block {
    /// Level k: the block spans 2^k × 2^k cells.
    pub level: usize,
    /// Block column at that level.
    pub col: usize,
    /// Block row at that level.
    pub row: usize,
}

impl Pyramid {
    /// Builds the pyramid over `weights` laid out on `grid`.
    pub fn new(grid: &Grid, weights: &[f64]) -> Pyramid {
        let mut dims = vec![(grid.cols, grid.rows)];
        while dims.last().is_some_and(|&(c, r)| c > 1 || r > 1) {
            let (c, r) = dims[dims.len() - 1];
            dims.push((c.div_ceil(2), r.div_ceil(2)));
        }
        let levels: Vec<Vec<f64>> = dims.iter().map(|&(c, r)| vec![0.0; c * r]).collect();
        let maxima = levels.clone();
        let mut pyramid = Pyramid {
            levels,
            maxima,
            dims,
        };
        pyramid.rebuild(weights);
        pyramid
    }

    /// Recomputes every level from the cell weights (O(M)).
    pub fn rebuild(&mut self, weights: &[f64]) {
        self.levels[0].copy_from_slice(weights);
        self.maxima[0].copy_from_slice(weights);
        for k in 1..self.levels.len() {
            let (pc, pr) = self.dims[k - 1];
            let (c, _) = self.dims[k];
            let (lower, upper) = self.levels.split_at_mut(k);
            let (lower_max, upper_max) = self.maxima.split_at_mut(k);
            let (below, here) = (&lower[k - 1], &mut upper[0]);
            let (below_max, here_max) = (&lower_max[k - 1], &mut upper_max[0]);
            here.fill(0.0);
            here_max.fill(f64::NEG_INFINITY);
            for r in 0..pr {
                for col in 0..pc {
                    let (i, j) = ((r / 2) * c + col / 2, r * pc + col);
                    here[i] += below[j];
                    here_max[i] = here_max[i].max(below_max[j]);
                }
            }
        }
    }

    /// Sets the weight of `cell` from `old` to `new`: adds the difference to every block sum
    /// above it and recomputes the maxima on the way up.
    #[inline]
    pub fn set(&mut self, cell: CellId, old: f64, new: f64) {
        let delta = new - old;
        let (mut c, mut r) = (cell % self.dims[0].0, cell / self.dims[0].0);
        self.levels[0][cell] = new;
        self.maxima[0][cell] = new;
        for k in 1..self.levels.len() {
            let (pc, pr) = self.dims[k - 1];
            let (bc, br) = (c / 2 * 2, r / 2 * 2);
            let below = &self.maxima[k - 1];
            let mut m = below[br * pc + bc];
            if bc + 1 < pc {
                m = m.max(below[br * pc + bc + 1]);
            }
            if br + 1 < pr {
                m = m.max(below[(br + 1) * pc + bc]);
                if bc + 1 < pc {
                    m = m.max(below[(br + 1) * pc + bc + 1]);
                }
            }
            c /= 2;
            r /= 2;
            let cols = self.dims[k].0;
            self.levels[k][r * cols + c] += delta;
            self.maxima[k][r * cols + c] = m;
        }
    }

    /// The cell of largest weight (ties to the lower-left child), by descending the maxima.
    pub fn argmax(&self) -> CellId {
        let mut b = self.root();
        while b.level > 0 {
            let m = self.max(b);
            b = self
                .children(b)
                .find(|&k| self.max(k) == m)
                .expect("a block's maximum comes from a child");
        }
        b.row * self.dims[0].0 + b.col
    }

    /// Largest cell weight inside a block.
    #[inline]
    pub fn max(&self, b: Block) -> f64 {
        self.maxima[b.level][b.row * self.dims[b.level].0 + b.col]
    }

    /// Number of levels (the top level is one block).
    pub fn depth(&self) -> usize {
        self.levels.len()
    }

    /// The single block covering the whole grid.
    pub fn root(&self) -> Block {
        Block {
            level: self.levels.len() - 1,
            col: 0,
            row: 0,
        }
    }

    /// Weight sum inside a block.
    #[inline]
    pub fn sum(&self, b: Block) -> f64 {
        self.levels[b.level][b.row * self.dims[b.level].0 + b.col]
    }

    /// The (up to four) children of a block one level down.
    pub fn children(&self, b: Block) -> impl Iterator<Item = Block> + '_ {
        let level = b.level.saturating_sub(1);
        let (cols, rows) = self.dims[level];
        let base = (b.col * 2, b.row * 2);
        (0..4).filter_map(move |i| {
            let (col, row) = (base.0 + i % 2, base.1 + i / 2);
            (b.level > 0 && col < cols && row < rows).then_some(Block { level, col, row })
        })
    }

    /// Cell column and row ranges `[start, end)` covered by a block, clipped to the grid.
    pub fn cell_bounds(&self, b: Block) -> ((usize, usize), (usize, usize)) {
        let size = 1usize << b.level;
        let (cols, rows) = self.dims[0];
        (
            (b.col * size, ((b.col + 1) * size).min(cols)),
            (b.row * size, ((b.row + 1) * size).min(rows)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_match_brute_force_after_updates() {
        let grid = Grid::new(7, 5, 1.0, 1.0);
        let mut weights: Vec<f64> = (0..grid.len()).map(|i| i as f64 + 1.0).collect();
        let mut pyramid = Pyramid::new(&grid, &weights);
        for (cell, delta) in [(3, -2.0), (34, 5.5), (0, -1.0), (34, -40.0)] {
            pyramid.set(cell, weights[cell], weights[cell] + delta);
            weights[cell] += delta;
        }
        assert_eq!(pyramid.depth(), 4);
        let best = (0..grid.len())
            .max_by(|&a, &b| weights[a].total_cmp(&weights[b]))
            .unwrap();
        assert_eq!(pyramid.argmax(), best);
        let total: f64 = weights.iter().sum();
        assert!((pyramid.sum(pyramid.root()) - total).abs() < 1e-9);
        // Every block equals the brute-force sum over its cells, and children partition parents.
        let mut stack = vec![pyramid.root()];
        while let Some(b) = stack.pop() {
            let ((c0, c1), (r0, r1)) = pyramid.cell_bounds(b);
            let brute: f64 = (r0..r1)
                .flat_map(|r| (c0..c1).map(move |c| (c, r)))
                .map(|(c, r)| weights[grid.id(c, r)])
                .sum();
            assert!((pyramid.sum(b) - brute).abs() < 1e-9, "{b:?}");
            let brute_max = (r0..r1)
                .flat_map(|r| (c0..c1).map(move |c| (c, r)))
                .map(|(c, r)| weights[grid.id(c, r)])
                .fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(pyramid.max(b), brute_max, "{b:?}");
            let kids: Vec<Block> = pyramid.children(b).collect();
            if b.level > 0 {
                let kid_sum: f64 = kids.iter().map(|&k| pyramid.sum(k)).sum();
                assert!((kid_sum - pyramid.sum(b)).abs() < 1e-9);
            }
            stack.extend(kids);
        }
    }
}
