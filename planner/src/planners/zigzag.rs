//! Zigzag: boustrophedon coverage (Choset 2001). Rows are swept along x from the start
//! corner, alternating direction; when the last row is done the same path is flown back in
//! reverse, so a repeated pass never needs a long transit.

use super::{Planner, SearchState};
use mission::grid::{CellId, Grid};

/// Boustrophedon sweep from the grid corner nearest to the start cell.
pub struct Zigzag {
    cols: usize,
    rows: usize,
    mirror_x: bool,
    mirror_y: bool,
    step: usize,
}

impl Zigzag {
    /// A sweep starting at the corner nearest to `start`.
    pub fn new(grid: &Grid, start: CellId) -> Zigzag {
        let (c, r) = grid.col_row(start);
        Zigzag {
            cols: grid.cols,
            rows: grid.rows,
            mirror_x: 2 * c >= grid.cols,
            mirror_y: 2 * r >= grid.rows,
            step: 0,
        }
    }

    /// The k-th cell of the forward sweep.
    fn forward(&self, k: usize) -> (usize, usize) {
        let row = k / self.cols;
        let along = k % self.cols;
        let col = if row % 2 == 0 {
            along
        } else {
            self.cols - 1 - along
        };
        (col, row)
    }
}

impl Planner for Zigzag {
    fn name(&self) -> &str {
        "zigzag"
    }

    fn next_cell(&mut self, state: &SearchState<'_>) -> CellId {
        let m = self.cols * self.rows;
        let pass = self.step / m;
        let pos = self.step % m;
        let k = if pass % 2 == 0 { pos } else { m - 1 - pos };
        self.step += 1;
        let (mut col, mut row) = self.forward(k);
        if self.mirror_x {
            col = self.cols - 1 - col;
        }
        if self.mirror_y {
            row = self.rows - 1 - row;
        }
        state.grid.id(col, row)
    }
}
