//! The paper's Naive algorithm (§III-A, Fig. "naive"): visit cells in decreasing prior
//! probability, never update, and start over when every cell has been seen.

use super::{Planner, SearchState};
use crate::belief::Belief;
use mission::grid::CellId;

/// Cells in decreasing prior probability (ties by index), visited in rounds.
pub struct Naive {
    order: Vec<CellId>,
    next: usize,
}

impl Naive {
    /// Orders the cells by the prior held in `belief` at mission start.
    pub fn new(belief: &Belief) -> Naive {
        let mut order: Vec<CellId> = (0..belief.len()).collect();
        order.sort_by(|&a, &b| belief.p(b).total_cmp(&belief.p(a)).then(a.cmp(&b)));
        Naive { order, next: 0 }
    }
}

impl Planner for Naive {
    fn name(&self) -> &str {
        "naive"
    }

    fn next_cell(&mut self, _state: &SearchState<'_>) -> CellId {
        let cell = self.order[self.next];
        self.next = (self.next + 1) % self.order.len();
        cell
    }
}
