//! Nearest-neighbour search over a fixed 3-D point set: a thin wrapper around `kiddo`'s immutable
//! k-d tree, so ICP, normal estimation and the CLI name one type.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::math::Point3;

/// A k-d tree over points (in whatever frame the caller built it in), answering with indices into
/// the slice it was built from.
pub struct KdTree3 {
    tree: Option<ImmutableKdTree<f64, 3>>,
    len: usize,
}

impl std::fmt::Debug for KdTree3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KdTree3").field("len", &self.len).finish()
    }
}

/// One neighbour: its index in the tree's point slice and its squared distance, m².
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    pub index: usize,
    pub distance_sq_m2: f64,
}

impl KdTree3 {
    /// Builds the tree. Non-finite points must be removed first (they would poison the splits);
    /// an empty slice gives a tree that finds nothing.
    pub fn new(points: &[Point3<f64>]) -> Self {
        let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = if coords.is_empty() {
            None
        } else {
            ImmutableKdTree::new_from_slice(&coords).ok()
        };
        Self {
            tree,
            len: points.len(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The nearest point to `query`, or `None` for an empty tree.
    pub fn nearest(&self, query: &Point3<f64>) -> Option<Neighbour> {
        let tree = self.tree.as_ref()?;
        let r = tree
            .query(&[query.x, query.y, query.z])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        Some(Neighbour {
            index: r.item as usize,
            distance_sq_m2: r.distance,
        })
    }

    /// The `k` nearest points to `query`, nearest first (fewer when the tree is smaller).
    pub fn nearest_k(&self, query: &Point3<f64>, k: usize) -> Vec<Neighbour> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        tree.query(&[query.x, query.y, query.z])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|r| Neighbour {
                index: r.item as usize,
                distance_sq_m2: r.distance,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_nearest_points_like_brute_force() {
        let points: Vec<Point3<f64>> = (0..500)
            .map(|i| {
                let f = f64::from(i);
                Point3::new((f * 0.37).sin(), (f * 0.91).cos(), (f * 0.13).sin() * 2.0)
            })
            .collect();
        let tree = KdTree3::new(&points);
        assert_eq!(tree.len(), 500);
        for q in [
            Point3::new(0.1, 0.2, 0.3),
            Point3::new(-1.0, 1.0, 2.0),
            Point3::new(5.0, 5.0, 5.0),
        ] {
            let mut brute: Vec<(usize, f64)> = points
                .iter()
                .enumerate()
                .map(|(i, p)| (i, (p - q).norm_squared()))
                .collect();
            brute.sort_by(|a, b| a.1.total_cmp(&b.1));
            let one = tree.nearest(&q).expect("non-empty");
            assert_eq!(one.index, brute[0].0);
            assert!((one.distance_sq_m2 - brute[0].1).abs() < 1e-12);
            let k: Vec<usize> = tree.nearest_k(&q, 5).iter().map(|n| n.index).collect();
            assert_eq!(k, brute[..5].iter().map(|b| b.0).collect::<Vec<_>>());
        }
        assert!(KdTree3::new(&[]).nearest(&Point3::origin()).is_none());
        assert!(KdTree3::new(&[]).nearest_k(&Point3::origin(), 3).is_empty());
    }
}
