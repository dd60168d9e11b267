//! Terminal-position distributions on a grid, and their total variation
//! distance: how close flow sampling is to "proportional to reward".
//!
//! The reward-proportional target used by `macfn eval` is "uniform action
//! sequences weighted by R": terminal positions of episodes run with uniformly
//! random actions, each weighted by its reward (an importance-sampling
//! estimate of the distribution a perfect sampler over action sequences would
//! produce). ALGORITHM.md explains why this is one of two possible measures on
//! the point robot, and why it is close to the uniform policy's own terminal
//! distribution there; the eval report therefore prints both distances.

/// Mass on a square grid over `[lo, hi]^2` (cells of `cell` units).
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    pub lo: f64,
    pub hi: f64,
    pub cell: f64,
    /// `mass[row][col]`, row along y.
    pub mass: Vec<Vec<f64>>,
    /// Mass that fell outside the grid.
    pub outside: f64,
}

impl Histogram {
    pub fn new(lo: f64, hi: f64, cell: f64) -> Self {
        let n = (((hi - lo) / cell).ceil() as usize).max(1);
        Self { lo, hi, cell, mass: vec![vec![0.0; n]; n], outside: 0.0 }
    }

    /// Adds weight `w` at `(x, y)`.
    pub fn add(&mut self, x: f64, y: f64, w: f64) {
        let n = self.mass.len();
        let idx = |v: f64| ((v - self.lo) / self.cell).floor();
        let (c, r) = (idx(x), idx(y));
        if x.is_finite() && y.is_finite() && c >= 0.0 && r >= 0.0 && (c as usize) < n && (r as usize) < n {
            self.mass[r as usize][c as usize] += w;
        } else {
            self.outside += w;
        }
    }

    pub fn total(&self) -> f64 {
        self.mass.iter().flatten().sum::<f64>() + self.outside
    }

    /// The same grid scaled to total mass 1 (outside mass included in the total).
    pub fn normalized(&self) -> Histogram {
        let t = self.total();
        let mut h = self.clone();
        if t > 0.0 {
            h.mass.iter_mut().flatten().for_each(|m| *m /= t);
            h.outside /= t;
        }
        h
    }

    /// Total variation distance between the normalised grids (outside counts as one cell).
    pub fn tv(&self, other: &Histogram) -> f64 {
        let (a, b) = (self.normalized(), other.normalized());
        let cells: f64 = a.mass.iter().flatten().zip(b.mass.iter().flatten()).map(|(p, q)| (p - q).abs()).sum();
        0.5 * (cells + (a.outside - b.outside).abs())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn total_variation_of_known_grids() {
        let mut a = Histogram::new(0.0, 2.0, 1.0);
        let mut b = Histogram::new(0.0, 2.0, 1.0);
        a.add(0.5, 0.5, 1.0);
        b.add(0.5, 0.5, 1.0);
        assert_eq!(a.tv(&b), 0.0);
        b.add(1.5, 1.5, 1.0); // b: half in another cell
        assert!((a.tv(&b) - 0.5).abs() < 1e-12);
        a.add(9.0, 9.0, 1.0); // outside
        assert!((a.outside - 1.0).abs() < 1e-12);
        assert!((a.tv(&b) - 0.5).abs() < 1e-12, "outside vs another cell: still half the mass differs");
        assert_eq!(a.normalized().mass[0][0], 0.5);
    }
}
