//! Confusion matrix, the paper's per-class table, and the planner's e_d / e_f.

use serde::Serialize;
use std::fmt::Write as _;

/// Precision, recall, F1 and support of one class.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassMetrics {
    /// TP / (TP + FP); 0 when the class was never predicted.
    pub precision: f64,
    /// TP / (TP + FN); 0 when the class has no images.
    pub recall: f64,
    /// Harmonic mean of precision and recall; 0 when both are 0.
    pub f1: f64,
    /// Number of images of the class.
    pub support: u64,
}

/// A confusion matrix: `counts[true][predicted]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConfusionMatrix {
    /// Class names (row and column order).
    pub classes: Vec<String>,
    /// `counts[i][j]` = images of class `i` predicted as class `j`.
    pub counts: Vec<Vec<u64>>,
}

impl ConfusionMatrix {
    /// An empty matrix for `classes`.
    pub fn new(classes: &[String]) -> Self {
        let k = classes.len();
        Self {
            classes: classes.to_vec(),
            counts: vec![vec![0; k]; k],
        }
    }

    /// Counts one image of class `truth` predicted as `predicted` (indices must be in range).
    pub fn add(&mut self, truth: usize, predicted: usize) {
        self.counts[truth][predicted] += 1;
    }

    /// Number of images counted.
    pub fn total(&self) -> u64 {
        self.counts.iter().flatten().sum()
    }

    /// Share of images on the diagonal (0 when empty).
    pub fn accuracy(&self) -> f64 {
        let t = self.total();
        if t == 0 {
            return 0.0;
        }
        (0..self.classes.len())
            .map(|i| self.counts[i][i])
            .sum::<u64>() as f64
            / t as f64
    }

    /// Precision, recall, F1, support of every class.
    pub fn per_class(&self) -> Vec<ClassMetrics> {
        let k = self.classes.len();
        (0..k)
            .map(|i| {
                let tp = self.counts[i][i] as f64;
                let row: u64 = self.counts[i].iter().sum();
                let col: u64 = (0..k).map(|r| self.counts[r][i]).sum();
                let precision = if col > 0 { tp / col as f64 } else { 0.0 };
                let recall = if row > 0 { tp / row as f64 } else { 0.0 };
                let f1 = if precision + recall > 0.0 {
                    2.0 * precision * recall / (precision + recall)
                } else {
                    0.0
                };
                ClassMetrics {
                    precision,
                    recall,
                    f1,
                    support: row,
                }
            })
            .collect()
    }

    /// e_d: share of target images (rows in `targets`) predicted as `spare` (1 − target recall,
    /// where any target class counts as found).
    pub fn e_d(&self, targets: &[usize], spare: usize) -> f64 {
        let rows: u64 = targets
            .iter()
            .map(|&t| self.counts[t].iter().sum::<u64>())
            .sum();
        let missed: u64 = targets.iter().map(|&t| self.counts[t][spare]).sum();
        if rows == 0 {
            0.0
        } else {
            missed as f64 / rows as f64
        }
    }

    /// e_f: share of `spare` images predicted as any target class.
    pub fn e_f(&self, targets: &[usize], spare: usize) -> f64 {
        let row: u64 = self.counts[spare].iter().sum();
        let fa: u64 = targets.iter().map(|&t| self.counts[spare][t]).sum();
        if row == 0 {
            0.0
        } else {
            fa as f64 / row as f64
        }
    }

    /// The paper's tables as text: per-class precision/recall/F1/support, then the matrix.
    pub fn report(&self) -> String {
        let w = self
            .classes
            .iter()
            .map(|c| c.len())
            .max()
            .unwrap_or(5)
            .max(9);
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:>w$}  {:>9}  {:>6}  {:>6}  {:>7}",
            "class", "precision", "recall", "F1", "support"
        );
        for (c, m) in self.classes.iter().zip(self.per_class()) {
            let _ = writeln!(
                s,
                "{c:>w$}  {:>9.3}  {:>6.3}  {:>6.3}  {:>7}",
                m.precision, m.recall, m.f1, m.support
            );
        }
        let _ = writeln!(
            s,
            "{:>w$}  {:>25.3}  {:>7}",
            "accuracy",
            self.accuracy(),
            self.total()
        );
        let _ = writeln!(
            s,
            "\nconfusion matrix (rows: true class, columns: predicted)"
        );
        let _ = write!(s, "{:>w$}", "");
        for c in &self.classes {
            let _ = write!(s, "  {c:>w$}");
        }
        let _ = writeln!(s);
        for (c, row) in self.classes.iter().zip(&self.counts) {
            let _ = write!(s, "{c:>w$}");
            for v in row {
                let _ = write!(s, "  {v:>w$}");
            }
            let _ = writeln!(s);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cm() -> ConfusionMatrix {
        // The paper's validation figures (support 120 each) are close to this matrix.
        let classes: Vec<String> = ["fire", "smoke", "spare"].map(String::from).to_vec();
        let mut m = ConfusionMatrix::new(&classes);
        m.counts = vec![vec![89, 10, 21], vec![1, 114, 5], vec![0, 1, 119]];
        m
    }

    #[test]
    fn per_class_figures() {
        let m = cm();
        let p = m.per_class();
        assert!((p[0].precision - 89.0 / 90.0).abs() < 1e-12);
        assert!((p[0].recall - 89.0 / 120.0).abs() < 1e-12);
        let f1 = 2.0 * (89.0 / 90.0) * (89.0 / 120.0) / (89.0 / 90.0 + 89.0 / 120.0);
        assert!((p[0].f1 - f1).abs() < 1e-12);
        assert_eq!(p[0].support, 120);
        assert!((p[1].precision - 114.0 / 125.0).abs() < 1e-12);
        assert!((p[2].precision - 119.0 / 145.0).abs() < 1e-12);
        assert!((m.accuracy() - 322.0 / 360.0).abs() < 1e-12);
        assert_eq!(m.total(), 360);
    }

    #[test]
    fn planner_rates() {
        let m = cm();
        // Targets fire+smoke: 21 + 5 of 240 classified spare; 1 of 120 spare called smoke.
        assert!((m.e_d(&[0, 1], 2) - 26.0 / 240.0).abs() < 1e-12);
        assert!((m.e_f(&[0, 1], 2) - 1.0 / 120.0).abs() < 1e-12);
    }

    #[test]
    fn empty_matrix_is_zero_not_nan() {
        let m = ConfusionMatrix::new(&["a".to_string(), "spare".to_string()]);
        assert_eq!(m.accuracy(), 0.0);
        assert!(
            m.per_class()
                .iter()
                .all(|c| c.f1 == 0.0 && c.precision == 0.0)
        );
        assert_eq!(m.e_d(&[0], 1), 0.0);
    }

    #[test]
    fn report_lists_classes_and_counts() {
        let r = cm().report();
        assert!(
            r.contains("smoke") && r.contains("114") && r.contains("0.894"),
            "{r}"
        );
    }
}
