//! Prior maps p_i over the cells (paper §III-D): uniform, Gaussian mixture, Gaussian–uniform
//! mixture, or a raster read from a grayscale PNG or a CSV file. Every prior is normalised to
//! Σ p_i = 1 and checked: a NaN, a negative value, an all-zero map or a wrong size is refused.

use mission::grid::Grid;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a prior could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PriorError {
    /// A value is not a finite non-negative number.
    #[error("{source_name}: value {value} at {location} is not a finite non-negative number")]
    BadValue {
        /// Where the map came from (a file path or a constructor name).
        source_name: String,
        /// Human-readable position: a cell, or a line and column of a file.
        location: String,
        /// The offending value.
        value: f64,
    },
    /// The map holds no mass at all.
    #[error("{source_name}: every value is zero, so the map cannot be normalised")]
    AllZero {
        /// Where the map came from.
        source_name: String,
    },
    /// The number of values does not match the grid.
    #[error("{source_name}: {found} values given for a grid of {expected} cells")]
    WrongSize {
        /// Where the map came from.
        source_name: String,
        /// Cells in the grid.
        expected: usize,
        /// Values supplied.
        found: usize,
    },
    /// A file could not be read or decoded.
    #[error("cannot read prior raster {path}: {reason}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A mixture parameter is out of range.
    #[error("invalid mixture: {0}")]
    BadMixture(String),
    /// A new prior from the ground is out of range.
    #[error(transparent)]
    Update(#[from] messages::CommandError),
}

/// One bivariate Gaussian component in local metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gaussian2 {
    /// Mean x, metres.
    pub mean_x: f64,
    /// Mean y, metres.
    pub mean_y: f64,
    /// Standard deviation along x, metres.
    pub sigma_x: f64,
    /// Standard deviation along y, metres.
    pub sigma_y: f64,
    /// Correlation coefficient in (−1, 1).
    pub rho: f64,
    /// Mixture weight (relative; weights are normalised together).
    pub weight: f64,
}

impl Gaussian2 {
    /// Density of the component at `(x, y)` (not multiplied by the weight).
    pub fn density(&self, x: f64, y: f64) -> f64 {
        let zx = (x - self.mean_x) / self.sigma_x;
        let zy = (y - self.mean_y) / self.sigma_y;
        let one_minus_rho2 = 1.0 - self.rho * self.rho;
        let q = (zx * zx - 2.0 * self.rho * zx * zy + zy * zy) / one_minus_rho2;
        (-0.5 * q).exp()
            / (2.0 * std::f64::consts::PI * self.sigma_x * self.sigma_y * one_minus_rho2.sqrt())
    }
}

/// A Gaussian mixture plus an optional uniform share of the mass (the paper's
/// "Gaussian–uniform mixture"): `p = (1−u)·Σ_k w_k N_k + u·Uniform`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MixtureSpec {
    /// The Gaussian components.
    pub components: Vec<Gaussian2>,
    /// Share u of the mass spread uniformly over the area, in [0, 1].
    pub uniform_weight: f64,
}

/// How random mixtures of a scenario are drawn, one per mission.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MixtureDraw {
    /// Number of Gaussian components.
    pub components: usize,
    /// Smallest standard deviation of a component, metres.
    pub sigma_min_m: f64,
    /// Largest standard deviation of a component, metres.
    pub sigma_max_m: f64,
    /// Share of the mass that is uniform (0 for a pure Gaussian mixture).
    pub uniform_weight: f64,
}

impl MixtureDraw {
    /// Draws a mixture: means uniform over the area (kept one σ_min from the edges), σ_x and
    /// σ_y independently uniform in `[σ_min, σ_max]`, correlation uniform in (−0.5, 0.5),
    /// weights uniform in [0.5, 1.5] before normalisation.
    pub fn draw<R: Rng + ?Sized>(&self, grid: &Grid, rng: &mut R) -> MixtureSpec {
        let width = grid.cols as f64 * grid.cell_w;
        let height = grid.rows as f64 * grid.cell_h;
        let margin_x = self.sigma_min_m.min(width / 4.0);
        let margin_y = self.sigma_min_m.min(height / 4.0);
        let components = (0..self.components)
            .map(|_| Gaussian2 {
                mean_x: rng.gen_range(margin_x..=width - margin_x),
                mean_y: rng.gen_range(margin_y..=height - margin_y),
                sigma_x: rng.gen_range(self.sigma_min_m..=self.sigma_max_m),
                sigma_y: rng.gen_range(self.sigma_min_m..=self.sigma_max_m),
                rho: rng.gen_range(-0.5..0.5),
                weight: rng.gen_range(0.5..1.5),
            })
            .collect();
        MixtureSpec {
            components,
            uniform_weight: self.uniform_weight,
        }
    }
}

/// A normalised prior over the cells of one grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Prior {
    probabilities: Vec<f64>,
}

impl Prior {
    /// Normalises non-negative weights, one per cell; `source_name` names them in errors.
    pub fn from_weights(
        grid: &Grid,
        weights: Vec<f64>,
        source_name: &str,
    ) -> Result<Prior, PriorError> {
        if weights.len() != grid.len() {
            return Err(PriorError::WrongSize {
                source_name: source_name.to_owned(),
                expected: grid.len(),
                found: weights.len(),
            });
        }
        if let Some((cell, &value)) = weights
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
        {
            let (c, r) = grid.col_row(cell);
            return Err(PriorError::BadValue {
                source_name: source_name.to_owned(),
                location: format!("cell {cell} (column {c}, row {r})"),
                value,
            });
        }
        let total: f64 = weights.iter().sum();
        if total <= 0.0 {
            return Err(PriorError::AllZero {
                source_name: source_name.to_owned(),
            });
        }
        if !total.is_finite() {
            return Err(PriorError::BadValue {
                source_name: source_name.to_owned(),
                location: "the sum of all cells".to_owned(),
                value: total,
            });
        }
        Ok(Prior {
            probabilities: weights.into_iter().map(|w| w / total).collect(),
        })
    }

    /// The uniform prior p_i = 1/M, the paper's choice when nothing is known.
    pub fn uniform(grid: &Grid) -> Prior {
        Prior {
            probabilities: vec![1.0 / grid.len() as f64; grid.len()],
        }
    }

    /// A (Gaussian–uniform) mixture evaluated at the cell centres.
    pub fn mixture(grid: &Grid, spec: &MixtureSpec) -> Result<Prior, PriorError> {
        if !(0.0..=1.0).contains(&spec.uniform_weight) {
            return Err(PriorError::BadMixture(format!(
                "uniform weight {} is not in [0, 1]",
                spec.uniform_weight
            )));
        }
        if spec.components.is_empty() && spec.uniform_weight < 1.0 {
            return Err(PriorError::BadMixture(
                "no Gaussian component and uniform weight below 1".into(),
            ));
        }
        for (k, g) in spec.components.iter().enumerate() {
            let ok = g.sigma_x > 0.0 && g.sigma_y > 0.0 && g.rho.abs() < 1.0 && g.weight > 0.0;
            if !ok
                || ![g.mean_x, g.mean_y, g.sigma_x, g.sigma_y, g.rho, g.weight]
                    .iter()
                    .all(|v| v.is_finite())
            {
                return Err(PriorError::BadMixture(format!(
                    "component {k} needs finite mean, σ > 0, |ρ| < 1 and weight > 0: {g:?}"
                )));
            }
        }
        let weight_sum: f64 = spec.components.iter().map(|g| g.weight).sum();
        let cell_area = grid.cell_w * grid.cell_h;
        let gaussian: Vec<f64> = (0..grid.len())
            .map(|cell| {
                let (x, y) = grid.centre(cell);
                spec.components
                    .iter()
                    .map(|g| g.weight / weight_sum * g.density(x, y))
                    .sum::<f64>()
                    * cell_area
            })
            .collect();
        let gaussian_total: f64 = gaussian.iter().sum();
        let u = spec.uniform_weight;
        let uniform_share = u / grid.len() as f64;
        let weights = if gaussian_total > 0.0 {
            gaussian
                .iter()
                .map(|g| (1.0 - u) * g / gaussian_total + uniform_share)
                .collect()
        } else {
            gaussian
        };
        Prior::from_weights(grid, weights, "mixture")
    }

    /// Reads a raster prior: a PNG (grayscale, or colour taken as luma) or a CSV of numbers
    /// (one image row per line, the first line the northern edge), resampled to the grid:
    /// each cell averages the raster pixels whose centres fall in it, and a cell that no pixel
    /// centre falls in (a raster coarser than the grid) takes the bilinear value at its centre.
    pub fn from_raster_file(grid: &Grid, path: &Path) -> Result<Prior, PriorError> {
        let source_name = path.display().to_string();
        let unreadable = |reason: String| PriorError::Unreadable {
            path: path.to_owned(),
            reason,
        };
        let is_csv = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
        let raster = if is_csv {
            let text = std::fs::read_to_string(path).map_err(|e| unreadable(e.to_string()))?;
            Raster::parse_csv(&text, &source_name)?
        } else {
            let img = image::open(path).map_err(|e| unreadable(e.to_string()))?;
            let gray = img.to_luma16();
            let (w, h) = gray.dimensions();
            Raster {
                width: w as usize,
                height: h as usize,
                values: gray.pixels().map(|p| p.0[0] as f64).collect(),
            }
        };
        raster.resample(grid, &source_name)
    }

    /// The probability of each cell, indexed by [`mission::grid::CellId`].
    pub fn probabilities(&self) -> &[f64] {
        &self.probabilities
    }

    /// Draws a cell with probability p_i (the target's position in a simulated mission).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> usize {
        let u: f64 = rng.r#gen();
        let mut acc = 0.0;
        for (cell, p) in self.probabilities.iter().enumerate() {
            acc += p;
            if u < acc {
                return cell;
            }
        }
        self.probabilities
            .iter()
            .rposition(|&p| p > 0.0)
            .unwrap_or(0)
    }
}

/// A raster of values, row 0 at the top (north), as images are stored.
struct Raster {
    width: usize,
    height: usize,
    values: Vec<f64>,
}

impl Raster {
    fn parse_csv(text: &str, source_name: &str) -> Result<Raster, PriorError> {
        let mut values = Vec::new();
        let mut width = None;
        let mut height = 0;
        for (line_no, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let row: Vec<&str> = line.split(',').collect();
            if *width.get_or_insert(row.len()) != row.len() {
                return Err(PriorError::Unreadable {
                    path: source_name.into(),
                    reason: format!(
                        "line {} has {} values, the first line has {}",
                        line_no + 1,
                        row.len(),
                        width.unwrap_or(0)
                    ),
                });
            }
            for (col, field) in row.iter().enumerate() {
                let value: f64 = field.trim().parse().map_err(|_| PriorError::Unreadable {
                    path: source_name.into(),
                    reason: format!(
                        "line {}, column {}: `{}` is not a number",
                        line_no + 1,
                        col + 1,
                        field.trim()
                    ),
                })?;
                if !(value.is_finite() && value >= 0.0) {
                    return Err(PriorError::BadValue {
                        source_name: source_name.to_owned(),
                        location: format!("line {}, column {}", line_no + 1, col + 1),
                        value,
                    });
                }
                values.push(value);
            }
            height += 1;
        }
        let width = width.ok_or_else(|| PriorError::Unreadable {
            path: source_name.into(),
            reason: "the file holds no values".into(),
        })?;
        Ok(Raster {
            width,
            height,
            values,
        })
    }

    fn at(&self, x: usize, y: usize) -> f64 {
        self.values[y * self.width + x]
    }

    /// Bilinear sample at continuous pixel coordinates (pixel centres at integer + 0.5).
    fn bilinear(&self, px: f64, py: f64) -> f64 {
        let fx = (px - 0.5).clamp(0.0, (self.width - 1) as f64);
        let fy = (py - 0.5).clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
        let top = self.at(x0, y0) * (1.0 - tx) + self.at(x1, y0) * tx;
        let bottom = self.at(x0, y1) * (1.0 - tx) + self.at(x1, y1) * tx;
        top * (1.0 - ty) + bottom * ty
    }

    fn resample(&self, grid: &Grid, source_name: &str) -> Result<Prior, PriorError> {
        let mut sum = vec![0.0; grid.len()];
        let mut count = vec![0u32; grid.len()];
        for y in 0..self.height {
            // Raster row 0 is the northern edge, grid row 0 the southern one.
            let row = ((self.height - 1 - y) * grid.rows) / self.height;
            for x in 0..self.width {
                let col = (x * grid.cols) / self.width;
                let cell = grid.id(col, row);
                sum[cell] += self.at(x, y);
                count[cell] += 1;
            }
        }
        let weights = (0..grid.len())
            .map(|cell| {
                if count[cell] > 0 {
                    sum[cell] / count[cell] as f64
                } else {
                    let (c, r) = grid.col_row(cell);
                    let px = (c as f64 + 0.5) / grid.cols as f64 * self.width as f64;
                    let py = (grid.rows as f64 - (r as f64 + 0.5)) / grid.rows as f64
                        * self.height as f64;
                    self.bilinear(px, py)
                }
            })
            .collect();
        Prior::from_weights(grid, weights, source_name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn grid() -> Grid {
        Grid::new(4, 3, 10.0, 10.0)
    }

    #[test]
    fn weights_are_normalised_and_checked() {
        let g = grid();
        let p = Prior::from_weights(&g, (1..=12).map(f64::from).collect(), "test").unwrap();
        assert!((p.probabilities().iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((p.probabilities()[11] - 12.0 / 78.0).abs() < 1e-12);

        let mut w = vec![1.0; 12];
        w[5] = f64::NAN;
        let e = Prior::from_weights(&g, w, "test").unwrap_err().to_string();
        assert!(e.contains("cell 5 (column 1, row 1)"), "{e}");
        let mut w = vec![1.0; 12];
        w[0] = -1.0;
        assert!(matches!(
            Prior::from_weights(&g, w, "t"),
            Err(PriorError::BadValue { .. })
        ));
        assert!(matches!(
            Prior::from_weights(&g, vec![0.0; 12], "t"),
            Err(PriorError::AllZero { .. })
        ));
        assert!(matches!(
            Prior::from_weights(&g, vec![1.0; 11], "t"),
            Err(PriorError::WrongSize {
                expected: 12,
                found: 11,
                ..
            })
        ));
    }

    #[test]
    fn mixture_peaks_at_its_mean_and_uniform_share_is_kept() {
        let g = Grid::new(20, 20, 10.0, 10.0);
        let spec = MixtureSpec {
            components: vec![Gaussian2 {
                mean_x: 55.0,
                mean_y: 145.0,
                sigma_x: 20.0,
                sigma_y: 20.0,
                rho: 0.0,
                weight: 1.0,
            }],
            uniform_weight: 0.5,
        };
        let p = Prior::mixture(&g, &spec).unwrap();
        let probs = p.probabilities();
        let best = (0..g.len())
            .max_by(|&a, &b| probs[a].total_cmp(&probs[b]))
            .unwrap();
        assert_eq!(g.col_row(best), (5, 14));
        let min = probs.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!((min - 0.5 / 400.0).abs() < 1e-6, "uniform floor {min}");
        assert!((probs.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_mixture_is_refused() {
        let g = grid();
        let spec = MixtureSpec {
            components: vec![Gaussian2 {
                mean_x: 0.0,
                mean_y: 0.0,
                sigma_x: 0.0,
                sigma_y: 1.0,
                rho: 0.0,
                weight: 1.0,
            }],
            uniform_weight: 0.0,
        };
        assert!(matches!(
            Prior::mixture(&g, &spec),
            Err(PriorError::BadMixture(_))
        ));
    }

    #[test]
    fn sampling_follows_the_prior() {
        let g = grid();
        let mut w = vec![0.0; 12];
        w[3] = 3.0;
        w[7] = 1.0;
        let p = Prior::from_weights(&g, w, "t").unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let hits3 = (0..4000).filter(|_| p.sample(&mut rng) == 3).count();
        assert!((2800..3200).contains(&hits3), "{hits3}");
    }

    #[test]
    fn csv_raster_is_read_north_up_and_resampled() {
        let dir = std::env::temp_dir().join(format!("prior-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("map.csv");
        // 2 × 2 raster: north-west corner hot.
        std::fs::write(&path, "9,1\n1,1\n").unwrap();
        let g = Grid::new(4, 4, 1.0, 1.0);
        let p = Prior::from_raster_file(&g, &path).unwrap();
        let probs = p.probabilities();
        let nw = probs[g.id(0, 3)];
        let se = probs[g.id(3, 0)];
        assert!(nw > 5.0 * se, "nw {nw} se {se}");

        std::fs::write(&path, "1,2\n3\n").unwrap();
        let e = Prior::from_raster_file(&g, &path).unwrap_err().to_string();
        assert!(e.contains("line 2 has 1 values"), "{e}");
        std::fs::write(&path, "1,x\n").unwrap();
        let e = Prior::from_raster_file(&g, &path).unwrap_err().to_string();
        assert!(e.contains("line 1, column 2") && e.contains("`x`"), "{e}");
        std::fs::write(&path, "0,0\n0,0\n").unwrap();
        assert!(matches!(
            Prior::from_raster_file(&g, &path),
            Err(PriorError::AllZero { .. })
        ));
        std::fs::write(&path, "1,-2\n").unwrap();
        assert!(
            Prior::from_raster_file(&g, &path)
                .unwrap_err()
                .to_string()
                .contains("line 1, column 2")
        );
        let e = Prior::from_raster_file(&g, &dir.join("missing.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.png"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn png_raster_is_averaged_down_to_the_grid() {
        let dir = std::env::temp_dir().join(format!("prior-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("map.png");
        // 8 × 8 image, bright bottom-right quadrant (south-east).
        let img = image::GrayImage::from_fn(8, 8, |x, y| {
            image::Luma([if x >= 4 && y >= 4 { 200 } else { 0 }])
        });
        img.save(&path).unwrap();
        let g = Grid::new(2, 2, 1.0, 1.0);
        let p = Prior::from_raster_file(&g, &path).unwrap();
        assert!(
            (p.probabilities()[g.id(1, 0)] - 1.0).abs() < 1e-12,
            "{:?}",
            p.probabilities()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
